//! Edits to a valid model file with the CRC recomputed, so the fuzzer reaches the header,
//! configuration and tensor-table checks behind the checksum. Input: (offset u16, byte) triples.
#![no_main]

use std::sync::OnceLock;

use crossway_core::config::{PolicyConfig, ScheduleConfig, UnetConfig};
use crossway_core::crc::Crc32;
use crossway_core::model_file::{self, Model, TensorData};
use crossway_core::params::for_each_tensor;
use libfuzzer_sys::fuzz_target;

fn seed_model() -> Vec<u8> {
    let cfg = UnetConfig {
        action_dim: 2,
        horizon: 4,
        down_dims: heapless::Vec::from_slice(&[4, 8]).unwrap(),
        kernel_size: 3,
        n_groups: 2,
        step_embed_dim: 4,
        global_cond_dim: 2,
        film_scale: true,
    };
    let mut names = Vec::new();
    let mut shapes = Vec::new();
    let mut data = Vec::new();
    for_each_tensor(&cfg, &mut |name, shape| {
        names.push(name.to_string());
        shapes.push(shape.dims().to_vec());
        data.push(vec![0.1f32; shape.numel() as usize]);
        Ok::<(), ()>(())
    })
    .unwrap();
    let t: Vec<TensorData> = (0..names.len())
        .map(|i| TensorData { name: &names[i], shape: &shapes[i], data: &data[i] })
        .collect();
    let (s, p) = (ScheduleConfig::default(), PolicyConfig::default());
    let mut out = vec![0; model_file::encoded_len(&cfg, &s, &p, &t).unwrap()];
    model_file::write(&cfg, &s, &p, &t, &mut out).unwrap();
    out
}

static SEED: OnceLock<Vec<u8>> = OnceLock::new();

fuzz_target!(|edits: &[u8]| {
    let mut f = SEED.get_or_init(seed_model).clone();
    for e in edits.chunks_exact(3) {
        let at = u16::from_le_bytes([e[0], e[1]]) as usize % f.len();
        f[at] = e[2];
    }
    let end = (u32::from_le_bytes(f[16..20].try_into().unwrap()) as usize).min(f.len());
    let mut c = Crc32::default();
    c.update(&f[..20]);
    if end > 24 {
        c.update(&f[24..end]);
    }
    f[20..24].copy_from_slice(&c.finish().to_le_bytes());
    if let Ok(m) = Model::parse(&f) {
        let _ = m.tensors().count();
        let unet = m.unet().expect("a parsed model has a U-Net");
        let cfg = m.header().unet.clone();
        if cfg.scratch_len() < 1 << 16 && cfg.macs() < 1 << 22 {
            let mut scratch = vec![0.0; unet.scratch_len()];
            let mut eps = vec![0.0; cfg.action_len()];
            let x = vec![0.5; cfg.action_len()];
            let cond = vec![0.25; cfg.global_cond_dim as usize];
            unet.forward(&x, 0, &cond, &mut eps, &mut scratch).expect("forward on a parsed model");
        }
    }
});
