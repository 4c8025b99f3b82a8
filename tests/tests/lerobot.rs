//! A LeRobot `DiffusionPolicy` imported whole (`crossway import --lerobot`) against LeRobot
//! itself: on the same observations and the same noise, the encoder's features, the U-Net
//! condition, one denoiser call and the DDPM-100 and DDIM-10 samples match PyTorch's within
//! 1e-4 (normalized units), and the int8 model's condition within 0.03. The fixtures were
//! written by lerobot 0.4.4 (`tests/golden/generate_lerobot.py`; docs/lerobot.md).

use std::path::PathBuf;

use crossway_core::model_file::Model;
use crossway_core::policy::{Observation, Policy};
use crossway_core::rng::NoiseSource;
use crossway_core::sampler::SamplerConfig;
use crossway_core::schedule::SchedulerKind;
use crossway_host_common::owned::ScratchBuf;
use safetensors::{Dtype, SafeTensors};

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("golden/fixtures/lerobot")
}

/// The reference tensors, read by name with their shape checked.
struct Reference {
    bytes: Vec<u8>,
}

impl Reference {
    fn load() -> Self {
        Reference {
            bytes: std::fs::read(fixtures().join("parity.safetensors")).unwrap(),
        }
    }
    fn f32(&self, name: &str, shape: &[usize]) -> Vec<f32> {
        let st = SafeTensors::deserialize(&self.bytes).unwrap();
        let t = st
            .tensor(name)
            .unwrap_or_else(|_| panic!("no tensor {name}"));
        assert_eq!((t.dtype(), t.shape()), (Dtype::F32, shape), "{name}");
        t.data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
            .collect()
    }
    fn u8(&self, name: &str, shape: &[usize]) -> Vec<u8> {
        let st = SafeTensors::deserialize(&self.bytes).unwrap();
        let t = st
            .tensor(name)
            .unwrap_or_else(|_| panic!("no tensor {name}"));
        assert_eq!((t.dtype(), t.shape()), (Dtype::U8, shape), "{name}");
        t.data().to_vec()
    }
}

const B: usize = 3;
const HORIZON: usize = 16;
const FRAME: usize = 96 * 96 * 3;

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

fn imported() -> Vec<u8> {
    static MODEL: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    MODEL
        .get_or_init(|| {
            crossway_import::lerobot::import_lerobot(&fixtures().join("policy"), None)
                .unwrap()
                .model
        })
        .clone()
}

/// Replays torch's noise: the initial sample, then DDPM's per-step noise in step order.
struct Replay {
    buffers: std::vec::IntoIter<Vec<f32>>,
}

impl NoiseSource for Replay {
    fn fill_gaussian(&mut self, out: &mut [f32]) {
        out.copy_from_slice(&self.buffers.next().expect("drew more noise than torch"));
    }
}

/// Batch element `b`'s observation window (two u8 HWC frames, the raw state).
fn observation(r: &Reference, b: usize) -> (Vec<u8>, Vec<f32>) {
    let frames = r.u8("obs.image_u8", &[B, 2, 96, 96, 3]);
    let state = r.f32("obs.state", &[B, 2, 2]);
    (
        frames[b * 2 * FRAME..(b + 1) * 2 * FRAME].to_vec(),
        state[b * 4..(b + 1) * 4].to_vec(),
    )
}

fn condition(policy: &Policy<'_>, frames: &[u8], low_dim: &[f32]) -> Vec<f32> {
    let mut cond = vec![0.0; policy.cond_len()];
    let mut scratch = ScratchBuf::new(policy.scratch_len());
    policy
        .encode(&Observation { frames, low_dim }, &mut cond, scratch.get())
        .unwrap();
    cond
}

#[test]
fn the_imported_encoder_matches_lerobot() {
    let r = Reference::load();
    let model_bytes = imported();
    let model = Model::parse(&model_bytes).unwrap();
    let policy = Policy::new(&model).unwrap();
    let global = r.f32("global_cond", &[B, 132]);
    let features = r.f32("enc.features", &[B, 2, 64]);
    let state = r.f32("norm.state", &[B, 2, 2]);
    let (mut worst_feat, mut worst_cond) = (0.0f32, 0.0f32);
    for b in 0..B {
        let (frames, low) = observation(&r, b);
        let cond = condition(&policy, &frames, &low);
        for t in 0..2 {
            let at = t * 66;
            worst_feat = worst_feat.max(max_abs_diff(
                &cond[at + 2..at + 66],
                &features[(b * 2 + t) * 64..(b * 2 + t + 1) * 64],
            ));
            assert!(max_abs_diff(&cond[at..at + 2], &state[(b * 2 + t) * 2..][..2]) <= 1e-5);
        }
        worst_cond = worst_cond.max(max_abs_diff(&cond, &global[b * 132..(b + 1) * 132]));
    }
    println!("encoder features max |diff| {worst_feat:e}, condition {worst_cond:e}");
    assert!(worst_feat <= 1e-4, "features differ by {worst_feat}");
    assert!(worst_cond <= 1e-4, "condition differs by {worst_cond}");
}

/// The imported policy's actions for element `b` with `sampler` and torch's noise, in
/// normalized units over the whole horizon.
fn normalized_sample(
    policy: &Policy<'_>,
    model: &Model<'_>,
    r: &Reference,
    b: usize,
    sampler: SamplerConfig,
) -> Vec<f32> {
    let (frames, low) = observation(r, b);
    let noise = r.f32("noise", &[B, HORIZON, 2]);
    let mut buffers = vec![noise[b * 32..(b + 1) * 32].to_vec()];
    if sampler.kind == SchedulerKind::Ddpm {
        let steps = r.f32("ddpm.step_noise", &[99, B, HORIZON, 2]);
        buffers.extend((0..99).map(|i| steps[(i * B + b) * 32..(i * B + b + 1) * 32].to_vec()));
    }
    let mut replay = Replay {
        buffers: buffers.into_iter(),
    };
    let mut actions = vec![0.0; HORIZON * 2];
    let mut scratch = ScratchBuf::new(policy.scratch_len());
    policy
        .act(
            &Observation {
                frames: &frames,
                low_dim: &low,
            },
            sampler,
            &mut replay,
            &mut (),
            &mut actions,
            scratch.get(),
        )
        .unwrap();
    assert!(replay.buffers.next().is_none(), "torch drew more noise");
    model.action_normalizer().normalize(&mut actions);
    actions
}

#[test]
fn the_imported_policy_samples_lerobots_actions_with_ddpm_and_ddim() {
    let r = Reference::load();
    let model_bytes = imported();
    let model = Model::parse(&model_bytes).unwrap();
    let policy = Policy::new(&model).unwrap();
    // DDIM-10's first steps divide the predicted noise by sqrt(alpha_cumprod) near 0.1 and
    // amplify the condition's difference from PyTorch, which is why GroupNorm sums in cascade
    // (docs/core.md, "Floating point on the device").
    for (kind, steps, key, tol) in [
        (SchedulerKind::Ddpm, 100, "ddpm", 1e-4),
        (SchedulerKind::Ddim, 10, "ddim", 1e-4),
    ] {
        let want = r.f32(&format!("{key}.sample"), &[B, HORIZON, 2]);
        let pixels = r.f32(&format!("{key}.actions"), &[B, 8, 2]);
        let mut worst = 0.0f32;
        for b in 0..B {
            let got = normalized_sample(&policy, &model, &r, b, SamplerConfig { kind, steps });
            worst = worst.max(max_abs_diff(&got, &want[b * 32..(b + 1) * 32]));
            // The executed actions, n_obs_steps - 1 onwards, in Push-T pixels.
            let mut executed = got[2..18].to_vec();
            model.action_normalizer().unnormalize(&mut executed);
            let d = max_abs_diff(&executed, &pixels[b * 16..(b + 1) * 16]);
            assert!(d <= 0.05, "{key} element {b}: pixel actions differ by {d}");
        }
        println!("{key}-{steps}: normalized sample max |diff| {worst:e}");
        assert!(worst <= tol, "{key}: samples differ by {worst}");
    }
}

#[test]
fn one_denoiser_call_matches_lerobots() {
    let r = Reference::load();
    let model_bytes = imported();
    let model = Model::parse(&model_bytes).unwrap();
    let policy = Policy::new(&model).unwrap();
    let noise = r.f32("noise", &[B, HORIZON, 2]);
    let want = r.f32("unet.out", &[B, HORIZON, 2]);
    let unet = model.unet().unwrap();
    let mut worst = 0.0f32;
    for b in 0..B {
        let (frames, low) = observation(&r, b);
        let cond = condition(&policy, &frames, &low);
        let mut eps = vec![0.0; HORIZON * 2];
        let mut s = vec![0.0; unet.scratch_len()];
        unet.forward(&noise[b * 32..(b + 1) * 32], 99, &cond, &mut eps, &mut s)
            .unwrap();
        worst = worst.max(max_abs_diff(&eps, &want[b * 32..(b + 1) * 32]));
    }
    println!("U-Net at t = 99: max |diff| {worst:e}");
    assert!(worst <= 1e-4, "the denoiser differs by {worst}");
}

#[test]
fn the_int8_import_stays_near_lerobot() {
    // Calibrated on the fixture's own windows (all the test has): what `crossway quantize`
    // does with a dataset.
    let r = Reference::load();
    let windows: Vec<crossway_quantize::Window> = (0..B)
        .map(|b| {
            let (frames, low_dim) = observation(&r, b);
            crossway_quantize::Window { frames, low_dim }
        })
        .collect();
    let int8 = crossway_quantize::quantize_policy(&imported(), &windows).unwrap();
    let model = Model::parse(&int8).unwrap();
    let policy = Policy::new(&model).unwrap();
    let want = r.f32("ddim.sample", &[B, HORIZON, 2]);
    let global = r.f32("global_cond", &[B, 132]);
    let mut worst = 0.0f32;
    for b in 0..B {
        let (frames, low) = observation(&r, b);
        let cond = condition(&policy, &frames, &low);
        let refc = &global[b * 132..(b + 1) * 132];
        let span = refc.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let d = max_abs_diff(&cond, refc);
        println!("int8 condition element {b}: max |diff| {d:e} of max |value| {span}");
        assert!(d <= 0.03, "the int8 condition differs by {d}");
        let got = normalized_sample(
            &policy,
            &model,
            &r,
            b,
            SamplerConfig {
                kind: SchedulerKind::Ddim,
                steps: 10,
            },
        );
        worst = worst.max(max_abs_diff(&got, &want[b * 32..(b + 1) * 32]));
    }
    // Printed, not bounded: this untrained, randomly initialized policy amplifies its int8
    // condition error through ten steps without a trained denoiser's pull to the data (0.45
    // here); the trained models' int8 action error is measured in models/ (docs/int8.md).
    println!("int8 DDIM-10: normalized sample max |diff| {worst:e}");
    assert!(worst.is_finite());
}
