//! The int8 U-Net against the f32 U-Net of the same exported model: calibrated on conditions
//! from rendered Push-T observations, compared on held-out ones with identical noise.

use burn::tensor::Device;
use crossway_core::config::{
    EncoderConfig, ImageEncoderConfig, PixelMap, PolicyConfig, Trunk, UnetConfig,
};
use crossway_core::model_file::Model;
use crossway_core::observation::LowDimLayout;
use crossway_core::policy::{Observation, Policy};
use crossway_core::rng::GaussianRng;
use crossway_core::sampler::{sample, sampler_scratch_len, SamplerConfig, Sampling};
use crossway_core::schedule::SchedulerKind;
use crossway_core::scratch::Scratch;
use crossway_core::unet_int8::Int8Unet;
use crossway_datasets::{Limits, Normalizers};
use crossway_host_common::owned::ScratchBuf;
use crossway_pusht::pusht::PushT;
use crossway_pusht::render::render_observation_with_contacts;
use crossway_quantize::{calibrate, int8_blob};
use crossway_train::export::export_model;
use crossway_train::model::decoder::{DecoderConfig, Design};
use crossway_train::model::{Crossway, ModelShape};
use crossway_train::train::CoreConfigs;

/// The test model, built once: both tests use it, and burn's seeded initialization draws from
/// one device RNG that tests running in parallel would otherwise interleave.
fn model_bytes() -> Vec<u8> {
    static MODEL: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    MODEL.get_or_init(build_model).clone()
}

fn build_model() -> Vec<u8> {
    let device = Device::flex();
    device.seed(5);
    let encoder = EncoderConfig {
        low_dim: 2,
        image: Some(ImageEncoderConfig {
            frame_size: 96,
            crop_size: 84,
            trunk: Trunk::Plain {
                widths: heapless::Vec::from_slice(&[16, 32]).unwrap(),
                strides: heapless::Vec::from_slice(&[2, 2]).unwrap(),
                kernel_size: 3,
            },
            keypoints: 16,
            feature_dim: 32,
            pixels: PixelMap::Symmetric,
        }),
    };
    let unet = UnetConfig {
        action_dim: 2,
        horizon: 16,
        down_dims: heapless::Vec::from_slice(&[32, 64, 128]).unwrap(),
        kernel_size: 5,
        n_groups: 8,
        step_embed_dim: 32,
        global_cond_dim: 2 * 34,
        film_scale: true,
    };
    let shape = ModelShape {
        unet: unet.clone(),
        encoder: encoder.clone(),
        n_obs: 2,
        decoder: DecoderConfig {
            design: Design::Baseline,
            ..DecoderConfig::default()
        },
    };
    let model = Crossway::new(shape, &device);
    let norms = Normalizers {
        action: Limits {
            scale: vec![1.0 / 256.0, 1.0 / 256.0],
            offset: vec![-1.0, -1.0],
        },
        low_dim: Limits {
            scale: vec![1.0 / 256.0, 1.0 / 256.0],
            offset: vec![-1.0, -1.0],
        },
    };
    export_model(
        &CoreConfigs {
            unet,
            encoder,
            low_dim_layout: LowDimLayout::AgentPos,
        },
        &PolicyConfig::default(),
        &norms,
        model.core.values(),
    )
    .unwrap()
}

/// U-Net conditions of the starts of Push-T episodes `seeds` (both frames the first one).
fn conds(policy: &Policy<'_>, seeds: std::ops::Range<u32>) -> Vec<Vec<f32>> {
    seeds
        .map(|s| {
            let env = PushT::from_seed(s);
            let f = render_observation_with_contacts(env.agent(), &env.block(), &[], 96);
            let frames = [f.clone(), f].concat();
            let a = env.agent().map(|v| v as f32);
            let low = [a[0], a[1], a[0], a[1]];
            let mut c = vec![0.0; policy.cond_len()];
            let mut scratch = ScratchBuf::new(policy.scratch_len());
            policy
                .encode(
                    &Observation {
                        frames: &frames,
                        low_dim: &low,
                    },
                    &mut c,
                    scratch.get(),
                )
                .unwrap();
            c
        })
        .collect()
}

#[test]
fn int8_unet_tracks_f32_over_ddim_trajectories() {
    let bytes = model_bytes();
    let model = Model::parse(&bytes).unwrap();
    let policy = Policy::new(&model).unwrap();
    let unet = model.unet().unwrap();
    let schedule = model.schedule().unwrap();
    let cfg = unet.config().clone();
    let calib = conds(&policy, 0..24);
    let all_steps = SamplerConfig {
        kind: SchedulerKind::Ddim,
        steps: 100,
    };
    let cal = calibrate(&cfg, unet.params(), &schedule, &calib, all_steps, 1).unwrap();
    let blob = int8_blob(&cfg, unet.params(), &cal).unwrap();
    let q = Int8Unet::new(cfg.clone(), &blob).unwrap();
    println!(
        "int8 U-Net: {} bytes of parameters vs {} in f32; {} activation sites",
        blob.len(),
        4 * unet.params().len(),
        cal.ranges.len()
    );

    let held_out = conds(&policy, 100000..100016);
    let n = cfg.action_len();
    let need = q.scratch_len();
    let (mut f32s, mut i8s, mut i32s) = (
        vec![0f32; need.f32],
        vec![0i8; need.i8],
        vec![0i32; need.i32],
    );
    let mut net = vec![0.0; unet.scratch_len()];
    for steps in [4u32, 10, 16] {
        let sampler = SamplerConfig {
            kind: SchedulerKind::Ddim,
            steps,
        };
        let (mut worst, mut sum, mut count) = (0f32, 0f64, 0usize);
        for (i, c) in held_out.iter().enumerate() {
            let (mut a_f, mut a_q) = (vec![0.0; n], vec![0.0; n]);
            let mut s1 = vec![0.0; sampler_scratch_len(n)];
            let mut s2 = vec![0.0; sampler_scratch_len(n)];
            sample(
                &unet,
                Sampling {
                    schedule: &schedule,
                    config: sampler,
                    noise: &mut GaussianRng::new(i as u64),
                    observer: &mut (),
                },
                c,
                &mut a_f,
                &mut s1,
                &mut net[..],
            )
            .unwrap();
            let mut b = Scratch {
                f32: &mut f32s,
                i8: &mut i8s,
                i32: &mut i32s,
            };
            sample(
                &q.denoiser(),
                Sampling {
                    schedule: &schedule,
                    config: sampler,
                    noise: &mut GaussianRng::new(i as u64),
                    observer: &mut (),
                },
                c,
                &mut a_q,
                &mut s2,
                &mut b,
            )
            .unwrap();
            for (x, y) in a_f.iter().zip(&a_q) {
                let d = (x - y).abs();
                worst = worst.max(d);
                sum += d as f64;
                count += 1;
            }
        }
        let mean = sum / count as f64;
        println!("DDIM-{steps}: int8 vs f32 actions (normalized units), 16 held-out conditions: mean {mean:.4}, max {worst:.4}");
        assert!(mean < 0.02, "DDIM-{steps}: mean error {mean}");
        assert!(worst < 0.2, "DDIM-{steps}: max error {worst}");
    }
}

/// Observation windows of the starts of Push-T episodes `seeds` (both frames the first one).
fn windows(seeds: std::ops::Range<u32>) -> Vec<crossway_quantize::Window> {
    seeds
        .map(|s| {
            let env = PushT::from_seed(s);
            let f = render_observation_with_contacts(env.agent(), &env.block(), &[], 96);
            let a = env.agent().map(|v| v as f32);
            crossway_quantize::Window {
                frames: [f.clone(), f].concat(),
                low_dim: vec![a[0], a[1], a[0], a[1]],
            }
        })
        .collect()
}

#[test]
fn int8_policy_tracks_f32_from_pixels_to_actions() {
    use crossway_core::policy::PolicyEncoder;
    let bytes = model_bytes();
    let model = Model::parse(&bytes).unwrap();
    let policy = Policy::new(&model).unwrap();
    let q_bytes = crossway_quantize::quantize_policy(&bytes, &windows(0..24)).unwrap();
    let q_model = Model::parse(&q_bytes).unwrap();
    let q = Policy::new(&q_model).unwrap();
    assert!(matches!(q.encoder(), PolicyEncoder::Int8(_)));
    // The same file as version 3 wrote it is refused: its int8 U-Net would be read in the
    // layout before version 4.
    let v3 = crossway_test_support::restamped(&q_bytes, 3);
    let err = Model::parse(&v3).unwrap_err();
    assert_eq!(
        err,
        crossway_core::error::ModelFileError::OutdatedInt8Layout { found: 3 }
    );
    assert!(err.to_string().contains("export it again"), "{err}");
    let need = q.scratch_len();
    println!(
        "int8 policy: file {} bytes (f32 {}), scratch {} bytes (f32 policy {})",
        q_bytes.len(),
        bytes.len(),
        need.bytes(),
        policy.scratch_len().bytes()
    );
    let mut qs = ScratchBuf::new(need);
    let mut fs = ScratchBuf::new(policy.scratch_len());
    let held_out = windows(100000..100016);
    // The encoder alone: the U-Net condition features.
    let (mut c_worst, mut c_sum, mut c_n) = (0f32, 0f64, 0usize);
    for wdw in &held_out {
        let obs = Observation {
            frames: &wdw.frames,
            low_dim: &wdw.low_dim,
        };
        let (mut cf, mut cq) = (vec![0.0; policy.cond_len()], vec![0.0; policy.cond_len()]);
        policy.encode(&obs, &mut cf, fs.get()).unwrap();
        q.encode(&obs, &mut cq, qs.get()).unwrap();
        for (x, y) in cf.iter().zip(&cq) {
            c_worst = c_worst.max((x - y).abs());
            c_sum += (x - y).abs() as f64;
            c_n += 1;
        }
    }
    println!(
        "int8 vs f32 encoder features: mean {:.4}, max {:.4}",
        c_sum / c_n as f64,
        c_worst
    );
    // The whole policy, DDIM-10, identical noise; actions compared in normalized units.
    let sampler = SamplerConfig {
        kind: SchedulerKind::Ddim,
        steps: 10,
    };
    let norm = model.action_normalizer();
    let (mut worst, mut sum, mut n) = (0f32, 0f64, 0usize);
    for (i, wdw) in held_out.iter().enumerate() {
        let obs = Observation {
            frames: &wdw.frames,
            low_dim: &wdw.low_dim,
        };
        let len = model.header().unet.action_len();
        let (mut af, mut aq) = (vec![0.0; len], vec![0.0; len]);
        policy
            .act(
                &obs,
                sampler,
                &mut GaussianRng::new(i as u64),
                &mut (),
                &mut af,
                fs.get(),
            )
            .unwrap();
        q.act(
            &obs,
            sampler,
            &mut GaussianRng::new(i as u64),
            &mut (),
            &mut aq,
            qs.get(),
        )
        .unwrap();
        norm.normalize(&mut af);
        norm.normalize(&mut aq);
        for (x, y) in af.iter().zip(&aq) {
            worst = worst.max((x - y).abs());
            sum += (x - y).abs() as f64;
            n += 1;
        }
    }
    let mean = sum / n as f64;
    println!("int8 vs f32 policy, DDIM-10 actions (normalized units), 16 held-out observations: mean {mean:.4}, max {worst:.4}");
    assert!(mean < 0.03, "mean error {mean}");
    assert!(worst < 0.3, "max error {worst}");
}
