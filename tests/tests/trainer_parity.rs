//! The burn model (host float) against the core's f32 path on an exported model: the same
//! weights, observations and noise through two independent implementations.

use burn::tensor::{Device, Tensor, TensorData};
use crossway_core::config::{
    EncoderConfig, ImageEncoderConfig, PixelMap, PolicyConfig, Trunk, UnetConfig,
};
use crossway_core::model_file::Model;
use crossway_core::observation::LowDimLayout;
use crossway_core::policy::{Observation, Policy, Scratch};
use crossway_core::rng::NoiseSource;
use crossway_core::sampler::{SamplerConfig, Step};
use crossway_core::schedule::SchedulerKind;
use crossway_datasets::{push_chw, Limits, Normalizers};
use crossway_host_common::rng::SplitRng;
use crossway_train::export::export_model;
use crossway_train::model::decoder::{DecoderConfig, Design};
use crossway_train::model::{Crossway, Inputs, ModelShape};
use crossway_train::train::{alphas_cumprod, CoreConfigs};

fn configs(trunk: Trunk, crop: u32, frame: u32) -> (UnetConfig, EncoderConfig) {
    let encoder = EncoderConfig {
        low_dim: 2,
        image: Some(ImageEncoderConfig {
            frame_size: frame,
            crop_size: crop,
            trunk,
            keypoints: 8,
            feature_dim: 12,
            pixels: PixelMap::Symmetric,
        }),
    };
    let unet = UnetConfig {
        action_dim: 2,
        horizon: 16,
        down_dims: heapless::Vec::from_slice(&[16, 32, 64]).unwrap(),
        kernel_size: 5,
        n_groups: 8,
        step_embed_dim: 16,
        global_cond_dim: 2 * 14,
        film_scale: true,
    };
    (unet, encoder)
}

fn tensor_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.try_into_vec_as::<f32>().unwrap()
}

struct Replay(Vec<f32>);
impl NoiseSource for Replay {
    fn fill_gaussian(&mut self, out: &mut [f32]) {
        out.copy_from_slice(&self.0[..out.len()]);
    }
}

fn max_abs(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// Builds a random model, exports it, and compares encoder + U-Net and a DDIM-10 trajectory.
fn parity(trunk: Trunk, crop: u32, frame: u32, seed: u64) -> (f32, f32, f32) {
    let device = Device::flex();
    device.seed(seed);
    let (unet, encoder) = configs(trunk, crop, frame);
    let shape = ModelShape {
        unet: unet.clone(),
        encoder: encoder.clone(),
        n_obs: 2,
        decoder: DecoderConfig {
            design: Design::Baseline,
            ..DecoderConfig::default()
        },
    };
    let model = Crossway::new(shape.clone(), &device);
    let mut rng = SplitRng::new(seed);
    let norms = Normalizers {
        action: Limits {
            scale: vec![0.01, 0.02],
            offset: vec![-1.0, -0.5],
        },
        low_dim: Limits {
            scale: vec![0.004, 0.005],
            offset: vec![-1.0, -1.2],
        },
    };
    let policy = PolicyConfig::default();
    let bytes = export_model(
        &CoreConfigs {
            unet: unet.clone(),
            encoder: encoder.clone(),
            low_dim_layout: LowDimLayout::AgentPos,
        },
        &policy,
        &norms,
        model.core.values(),
    )
    .unwrap();
    let file = Model::parse(&bytes).unwrap();
    let core = Policy::new(&file).unwrap();

    // One observation: two frames of structured pixels and raw agent positions.
    let fs = frame as usize;
    let frames: Vec<u8> = (0..2 * fs * fs * 3)
        .map(|i| ((i * 7 + (i / 97) * 13 + rng.below(40)) % 256) as u8)
        .collect();
    let low = [212.0f32, 301.5, 215.0, 298.0];

    // Host: the trainer's own input path (centre crop, normalization) and burn graphs.
    let off = (fs - crop as usize) / 2;
    let mut img = Vec::new();
    for f in 0..2 {
        push_chw(
            &mut img,
            &frames[f * fs * fs * 3..(f + 1) * fs * fs * 3],
            fs,
            off,
            off,
            crop as usize,
        );
    }
    let mut low_n = low.to_vec();
    norms.low_dim.apply(&mut low_n);
    let c = crop as usize;
    let inputs = Inputs {
        images: Some(Tensor::from_data(
            TensorData::new(img, [2, 3, c, c]),
            &device,
        )),
        low_dim: Some(Tensor::from_data(TensorData::new(low_n, [2, 2]), &device)),
    };
    let host_cond = model.encode(&inputs, 1);

    let mut core_cond = vec![0.0; core.cond_len()];
    let mut scratch = vec![0.0; core.scratch_len().f32];
    let obs = Observation {
        frames: &frames,
        low_dim: &low,
    };
    core.encode(&obs, &mut core_cond, Scratch::f32_only(&mut scratch))
        .unwrap();
    let cond_err = max_abs(&tensor_vec(host_cond.clone()), &core_cond);

    // One U-Net evaluation at t = 37 on the same (core) condition.
    let n = unet.action_len();
    let sample: Vec<f32> = (0..n).map(|_| rng.gaussian()).collect();
    let x = Tensor::<3>::from_data(TensorData::new(sample.clone(), [1, 16, 2]), &device);
    let cond_t = Tensor::<2>::from_data(
        TensorData::new(core_cond.clone(), [1, core_cond.len()]),
        &device,
    );
    let t = Tensor::<1>::from_data(TensorData::new(vec![37.0f32], [1]), &device);
    let host_eps = tensor_vec(model.denoise(x, t, cond_t.clone()).eps);
    let mut core_eps = vec![0.0; n];
    file.unet()
        .unwrap()
        .forward(&sample, 37, &core_cond, &mut core_eps, &mut scratch)
        .unwrap();
    let eps_err = max_abs(&host_eps, &core_eps);

    // DDIM-10 from the same noise: the host loop in f32 over diffusers' alphas_cumprod.
    let acp = alphas_cumprod(100);
    let mut x_host = sample.clone();
    let mut host_steps = Vec::new();
    for k in (0..10).rev() {
        let t = k * 10;
        let xt = Tensor::<3>::from_data(TensorData::new(x_host.clone(), [1, 16, 2]), &device);
        let tt = Tensor::<1>::from_data(TensorData::new(vec![t as f32], [1]), &device);
        let eps = tensor_vec(model.denoise(xt, tt, cond_t.clone()).eps);
        let a_t = acp[t];
        let a_prev = if t >= 10 { acp[t - 10] } else { 1.0 };
        for (xv, e) in x_host.iter_mut().zip(&eps) {
            let x0 = ((*xv - (1.0 - a_t).sqrt() * e) / a_t.sqrt()).clamp(-1.0, 1.0);
            *xv = a_prev.sqrt() * x0 + (1.0 - a_prev).sqrt() * e;
        }
        host_steps.push(x_host.clone());
    }
    let mut core_steps = Vec::new();
    let mut actions = vec![0.0; n];
    core.act(
        &obs,
        SamplerConfig {
            kind: SchedulerKind::Ddim,
            steps: 10,
        },
        &mut Replay(sample),
        &mut |s: Step<'_>| core_steps.push(s.prev.to_vec()),
        &mut actions,
        Scratch::f32_only(&mut scratch),
    )
    .unwrap();
    let traj_err = host_steps
        .iter()
        .zip(&core_steps)
        .map(|(h, c)| max_abs(h, c))
        .fold(0.0, f32::max);
    // The core returns unnormalized actions: undo the normalizer on the host's last step.
    let mut last = host_steps.last().unwrap().clone();
    for r in last.chunks_exact_mut(2) {
        for (i, v) in r.iter_mut().enumerate() {
            *v = (*v - norms.action.offset[i]) / norms.action.scale[i];
        }
    }
    assert!(
        max_abs(&last, &actions) < 0.1,
        "unnormalized actions differ"
    );
    (cond_err, eps_err, traj_err)
}

#[test]
fn edge_encoder_and_unet_match_the_burn_model() {
    let trunk = Trunk::Plain {
        widths: heapless::Vec::from_slice(&[16, 32]).unwrap(),
        strides: heapless::Vec::from_slice(&[2, 2]).unwrap(),
        kernel_size: 3,
    };
    let (cond, eps, traj) = parity(trunk, 28, 32, 1);
    println!("plain trunk: condition {cond:.2e}, eps {eps:.2e}, DDIM-10 trajectory {traj:.2e}");
    assert!(cond < 1e-4, "encoder output differs by {cond}");
    assert!(eps < 1e-4, "U-Net output differs by {eps}");
    assert!(traj < 1e-3, "DDIM-10 trajectory differs by {traj}");
}

#[test]
fn resnet18_encoder_matches_the_burn_model() {
    let (cond, eps, traj) = parity(Trunk::ResNet18, 44, 48, 2);
    println!("ResNet-18 trunk: condition {cond:.2e}, eps {eps:.2e}, DDIM-10 trajectory {traj:.2e}");
    assert!(cond < 1e-4, "encoder output differs by {cond}");
    assert!(eps < 1e-4, "U-Net output differs by {eps}");
    assert!(traj < 1e-3, "DDIM-10 trajectory differs by {traj}");
}
