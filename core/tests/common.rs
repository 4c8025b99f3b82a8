//! Shared helpers: a small valid model file built through the public writer.
#![allow(dead_code)]

use crossway_core::config::{PolicyConfig, ScheduleConfig, UnetConfig};
use crossway_core::model_file::{self, TensorData};
use crossway_core::params::for_each_tensor;

pub fn small_config() -> UnetConfig {
    UnetConfig {
        action_dim: 2,
        horizon: 8,
        down_dims: heapless::Vec::from_slice(&[8, 16]).unwrap(),
        kernel_size: 3,
        n_groups: 4,
        step_embed_dim: 8,
        global_cond_dim: 4,
        film_scale: true,
    }
}

pub struct Owned {
    pub names: Vec<String>,
    pub shapes: Vec<Vec<u32>>,
    pub data: Vec<Vec<f32>>,
}

impl Owned {
    pub fn of(cfg: &UnetConfig) -> Owned {
        let mut o = Owned {
            names: vec![],
            shapes: vec![],
            data: vec![],
        };
        for_each_tensor(cfg, &mut |name, shape| {
            let n = shape.numel() as usize;
            let i = o.names.len();
            o.names.push(name.to_string());
            o.shapes.push(shape.dims().to_vec());
            o.data.push(
                (0..n)
                    .map(|j| (((i * 31 + j * 7) % 17) as f32 - 8.0) * 0.02)
                    .collect(),
            );
            Ok::<(), ()>(())
        })
        .unwrap();
        o
    }
    pub fn views(&self) -> Vec<TensorData<'_>> {
        (0..self.names.len())
            .map(|i| TensorData {
                name: &self.names[i],
                shape: &self.shapes[i],
                data: &self.data[i],
            })
            .collect()
    }
}

pub fn write(
    cfg: &UnetConfig,
    tensors: &[TensorData<'_>],
) -> Result<Vec<u8>, model_file::WriteError> {
    let (s, p) = (ScheduleConfig::default(), PolicyConfig::default());
    let n = model_file::encoded_len(cfg, &s, &p, tensors)?;
    let mut out = vec![0u8; n];
    model_file::write(cfg, &s, &p, tensors, &mut out)?;
    Ok(out)
}

pub fn small_model() -> Vec<u8> {
    let cfg = small_config();
    write(&cfg, &Owned::of(&cfg).views()).unwrap()
}

/// Recomputes the CRC after an edit, so the parser's deeper checks are reached.
pub fn reseal(file: &mut [u8]) {
    let len = u32::from_le_bytes(file[16..20].try_into().unwrap()) as usize;
    let len = len.min(file.len());
    let mut c = crossway_core::crc::Crc32::default();
    c.update(&file[..20]);
    c.update(&file[24..len]);
    file[20..24].copy_from_slice(&c.finish().to_le_bytes());
}
