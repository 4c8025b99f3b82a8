//! Any byte string: a valid model or a typed error, never a panic or an out-of-bounds read.
//! Valid models are also run once, so a parser that accepts too much shows up as a crash.
#![no_main]

use crossway_core::model_file::Model;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(model) = Model::parse(data) {
        let _ = model.tensors().count();
        let unet = model.unet().expect("a parsed model has a U-Net");
        let cfg = model.header().unet.clone();
        // Keep the run cheap: only small networks are evaluated.
        if cfg.scratch_len() < 1 << 16 && cfg.macs() < 1 << 22 {
            let mut scratch = vec![0.0; unet.scratch_len()];
            let x = vec![0.5; cfg.action_len()];
            let cond = vec![0.25; cfg.global_cond_dim as usize];
            let mut eps = vec![0.0; cfg.action_len()];
            unet.forward(&x, 0, &cond, &mut eps, &mut scratch).expect("forward on a parsed model");
        }
    }
});
