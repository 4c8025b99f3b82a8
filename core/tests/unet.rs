//! U-Net, sampler and schedule error paths, kernels against direct definitions.

mod common;

use common::*;
use crossway_core::config::ScheduleConfig;
use crossway_core::error::{ConfigError, Error, StepsError};
use crossway_core::model_file::Model;
use crossway_core::nn::{conv1d, conv_transpose1d, group_norm_mish, mish, Conv1dSpec, F32Slice};
use crossway_core::params::unet_param_count;
use crossway_core::rng::{GaussianRng, NoiseSource};
use crossway_core::sampler::{sample, sampler_scratch_len, SamplerConfig, Sampling};
use crossway_core::schedule::{Schedule, SchedulerKind};

fn bytes_of(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

#[test]
fn config_validation_names_the_problem() {
    let good = small_config();
    good.validate().unwrap();
    let mut c = good.clone();
    c.down_dims.clear();
    assert_eq!(c.validate(), Err(ConfigError::NoLevels));
    let mut c = good.clone();
    c.horizon = 6;
    c.down_dims = heapless::Vec::from_slice(&[8, 8, 8]).unwrap();
    assert_eq!(
        c.validate(),
        Err(ConfigError::HorizonNotDivisible {
            horizon: 6,
            divisor: 4
        })
    );
    let mut c = good.clone();
    c.down_dims[1] = 18;
    assert_eq!(
        c.validate(),
        Err(ConfigError::ChannelsNotDivisible {
            channels: 18,
            n_groups: 4
        })
    );
    let mut c = good.clone();
    c.kernel_size = 4;
    assert_eq!(
        c.validate(),
        Err(ConfigError::EvenKernel { kernel_size: 4 })
    );
    let mut c = good.clone();
    c.step_embed_dim = 2;
    assert_eq!(c.validate(), Err(ConfigError::StepEmbedDim { dim: 2 }));
    let mut c = good.clone();
    c.action_dim = 0;
    assert_eq!(
        c.validate(),
        Err(ConfigError::Zero {
            field: "action_dim"
        })
    );
}

#[test]
fn parameter_count_of_the_reference_pusht_unet() {
    // docs/model.md §1: "about 252 M parameters" for 512, 1024, 2048 with cond_dim 260.
    let mut c = small_config();
    c.horizon = 16;
    c.down_dims = heapless::Vec::from_slice(&[512, 1024, 2048]).unwrap();
    c.kernel_size = 5;
    c.n_groups = 8;
    c.step_embed_dim = 128;
    c.global_cond_dim = 132;
    let n = unet_param_count(&c);
    assert!((250_000_000..255_000_000).contains(&n), "{n}");
    let macs = c.macs();
    assert!((1_100_000_000..1_300_000_000).contains(&macs), "{macs}");
}

#[test]
fn forward_checks_buffers_and_uses_every_parameter() {
    let file = small_model();
    let m = Model::parse(&file).unwrap();
    let unet = m.unet().unwrap();
    let cfg = m.header().unet.clone();
    let x = vec![0.3; cfg.action_len()];
    let cond = vec![0.1; 4];
    let mut eps = vec![0.0; cfg.action_len()];
    let mut scratch = vec![0.0; unet.scratch_len()];
    unet.forward(&x, 3, &cond, &mut eps, &mut scratch).unwrap();
    assert!(eps.iter().all(|v| v.is_finite()));
    let short = unet.scratch_len() - 1;
    assert_eq!(
        unet.forward(&x, 3, &cond, &mut eps, &mut scratch[..short]),
        Err(Error::ScratchTooSmall {
            needed: short + 1,
            got: short
        })
    );
    assert_eq!(
        unet.forward(&x, 3, &cond[..3], &mut eps, &mut scratch),
        Err(Error::BufferLength {
            what: "global_cond",
            expected: 4,
            got: 3
        })
    );
    assert!(matches!(
        unet.forward(&x[1..], 3, &cond, &mut eps, &mut scratch),
        Err(Error::BufferLength { what: "sample", .. })
    ));
    // The graph consumes exactly the parameters the format lists.
    let params = m
        .tensors()
        .skip(2)
        .map(|e| e.len as usize / 4)
        .sum::<usize>();
    assert_eq!(params as u64, unet_param_count(&cfg));
    let mut k = crossway_core::unet::F32Kernels::new(
        F32Slice::new(&file[file.len() - 4 * params..]).unwrap(),
    );
    let (act, c) = scratch.split_at_mut(cfg.activation_scratch_len());
    let scratch = crossway_core::unet::UnetScratch { act, cond: c };
    crossway_core::unet::forward(&cfg, &mut k, &x, 3.0, &cond, &mut eps, scratch).unwrap();
    assert_eq!(k.remaining(), 0);
}

#[test]
fn step_counts_that_cannot_work_are_errors() {
    let s = Schedule::new(&ScheduleConfig::default()).unwrap();
    assert_eq!(s.timesteps(0).unwrap_err(), StepsError::Zero);
    assert_eq!(
        s.timesteps(101).unwrap_err(),
        StepsError::MoreThanTrainSteps {
            steps: 101,
            train_steps: 100
        }
    );
    for n in 1..=100 {
        let ts: Vec<u32> = s.timesteps(n).unwrap().collect();
        assert_eq!(ts.len(), n as usize);
        assert_eq!(*ts.last().unwrap(), 0);
        assert!(ts.windows(2).all(|w| w[0] > w[1]));
    }
    let file = small_model();
    let m = Model::parse(&file).unwrap();
    let unet = m.unet().unwrap();
    let mut out = vec![0.0; 16];
    let mut scratch = vec![0.0; sampler_scratch_len(16)];
    let mut net = vec![0.0; unet.scratch_len()];
    let cfg = SamplerConfig {
        kind: SchedulerKind::Ddim,
        steps: 0,
    };
    let r = sample(
        &unet,
        Sampling {
            schedule: &s,
            config: cfg,
            noise: &mut GaussianRng::new(0),
            observer: &mut (),
        },
        &[0.0; 4],
        &mut out,
        &mut scratch,
        &mut net[..],
    );
    assert_eq!(r, Err(Error::Steps(StepsError::Zero)));
    let r = s.ddim_step(100, 10, &[0.0], &[0.0], &mut [0.0]);
    assert_eq!(
        r,
        Err(Error::Timestep {
            t: 100,
            train_steps: 100
        })
    );
}

#[test]
fn sampling_is_deterministic_per_seed() {
    let file = small_model();
    let m = Model::parse(&file).unwrap();
    let unet = m.unet().unwrap();
    let s = m.schedule().unwrap();
    let run = |seed, kind| {
        let mut out = vec![0.0; 16];
        let mut scratch = vec![0.0; sampler_scratch_len(16)];
        let mut net = vec![0.0; unet.scratch_len()];
        let cfg = SamplerConfig { kind, steps: 10 };
        sample(
            &unet,
            Sampling {
                schedule: &s,
                config: cfg,
                noise: &mut GaussianRng::new(seed),
                observer: &mut (),
            },
            &[0.5; 4],
            &mut out,
            &mut scratch,
            &mut net[..],
        )
        .unwrap();
        out
    };
    for kind in [SchedulerKind::Ddim, SchedulerKind::Ddpm] {
        assert_eq!(run(1, kind), run(1, kind));
        assert_ne!(run(1, kind), run(2, kind));
        // clip_sample keeps x0 in [-1, 1]; the final DDIM/DDPM step returns x0 itself.
        assert!(run(3, kind).iter().all(|v| v.abs() <= 1.0 + 1e-6));
    }
}

#[test]
fn gaussian_rng_statistics() {
    let mut r = GaussianRng::new(42);
    let mut v = vec![0.0f32; 200_000];
    r.fill_gaussian(&mut v);
    let n = v.len() as f64;
    let mean = v.iter().map(|&x| x as f64).sum::<f64>() / n;
    let var = v.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n;
    let kurt = v.iter().map(|&x| (x as f64 - mean).powi(4)).sum::<f64>() / n / (var * var);
    assert!(mean.abs() < 0.01, "mean {mean}");
    assert!((var - 1.0).abs() < 0.01, "var {var}");
    assert!((kurt - 3.0).abs() < 0.05, "kurtosis {kurt}");
    let within1 = v.iter().filter(|x| x.abs() < 1.0).count() as f64 / n;
    assert!((within1 - 0.6827).abs() < 0.005, "P(|x|<1) = {within1}");
}

#[test]
fn mish_matches_its_definition() {
    for i in -4000..4000 {
        let x = i as f32 * 0.01;
        let reference = (x as f64) * ((1.0 + (x as f64).exp()).ln()).tanh();
        assert!(
            (mish(x) as f64 - reference).abs() <= 1e-6 * (1.0 + reference.abs()),
            "{x}"
        );
    }
    assert_eq!(mish(50.0), 50.0);
    assert!(mish(-100.0).abs() < 1e-30);
}

/// The geometry of [`conv_ref`]'s 1-D convolution, kept apart from the kernels' `Conv1dSpec`
/// so that the reference shares nothing with them.
#[derive(Clone, Copy, Debug)]
struct RefConv {
    /// Input channels.
    c_in: usize,
    /// Input length.
    len: usize,
    /// Output channels.
    c_out: usize,
    /// Kernel taps.
    k: usize,
    stride: usize,
    /// Zeros on each side of the input.
    pad: usize,
}

/// Direct definitions, written independently of the kernels: `x` is `(c_in, len)`, `w`
/// `(c_out, c_in, k)`, `b` `(c_out)`.
fn conv_ref(g: RefConv, x: &[f32], w: &[f32], b: &[f32]) -> Vec<f32> {
    let RefConv {
        c_in,
        len,
        c_out,
        k,
        stride,
        pad,
    } = g;
    let out = (len + 2 * pad - k) / stride + 1;
    let mut y = vec![0.0; c_out * out];
    for o in 0..c_out {
        for t in 0..out {
            let mut acc = b[o] as f64;
            for i in 0..c_in {
                for kk in 0..k {
                    let s = (t * stride + kk) as isize - pad as isize;
                    if s >= 0 && (s as usize) < len {
                        acc += w[(o * c_in + i) * k + kk] as f64 * x[i * len + s as usize] as f64;
                    }
                }
            }
            y[o * out + t] = acc as f32;
        }
    }
    y
}

fn pseudo(n: usize, seed: u64) -> Vec<f32> {
    let mut r = GaussianRng::new(seed);
    let mut v = vec![0.0; n];
    r.fill_gaussian(&mut v);
    v
}

#[test]
fn conv_kernels_match_direct_definitions() {
    for &(c_in, c_out, len, k, stride, pad) in &[
        (3, 4, 9, 5, 1, 2),
        (4, 4, 8, 3, 2, 1),
        (2, 5, 1, 5, 1, 2),
        (6, 3, 7, 1, 1, 0),
    ] {
        let x = pseudo(c_in * len, 1);
        let w = pseudo(c_out * c_in * k, 2);
        let b = pseudo(c_out, 3);
        let spec = Conv1dSpec {
            c_in,
            c_out,
            kernel: k,
            stride,
            padding: pad,
        };
        let mut y = vec![0.0; c_out * spec.out_len(len)];
        let (wb, bb) = (bytes_of(&w), bytes_of(&b));
        conv1d(
            spec,
            &x,
            len,
            F32Slice::new(&wb).unwrap(),
            F32Slice::new(&bb).unwrap(),
            &mut y,
            false,
        );
        let g = RefConv {
            c_in,
            len,
            c_out,
            k,
            stride,
            pad,
        };
        let r = conv_ref(g, &x, &w, &b);
        for (a, e) in y.iter().zip(&r) {
            assert!((a - e).abs() < 1e-5);
        }
    }
    // Transposed conv: scatter definition y[o, s*stride + kk - pad] += w[i, o, kk] x[i, s].
    let (c_in, c_out, len, k) = (3, 2, 5, 4);
    let x = pseudo(c_in * len, 4);
    let w = pseudo(c_in * c_out * k, 5);
    let b = pseudo(c_out, 6);
    let spec = Conv1dSpec {
        c_in,
        c_out,
        kernel: k,
        stride: 2,
        padding: 1,
    };
    let out = spec.transposed_out_len(len);
    assert_eq!(out, 2 * len);
    let mut r = vec![0.0f64; c_out * out];
    for o in 0..c_out {
        for t in 0..out {
            r[o * out + t] = b[o] as f64;
        }
    }
    for i in 0..c_in {
        for o in 0..c_out {
            for s in 0..len {
                for kk in 0..k {
                    let t = (s * 2 + kk) as isize - 1;
                    if t >= 0 && (t as usize) < out {
                        r[o * out + t as usize] +=
                            w[(i * c_out + o) * k + kk] as f64 * x[i * len + s] as f64;
                    }
                }
            }
        }
    }
    let mut y = vec![0.0; c_out * out];
    let (wb, bb) = (bytes_of(&w), bytes_of(&b));
    conv_transpose1d(
        spec,
        &x,
        len,
        F32Slice::new(&wb).unwrap(),
        F32Slice::new(&bb).unwrap(),
        &mut y,
    );
    for (a, e) in y.iter().zip(&r) {
        assert!((*a as f64 - e).abs() < 1e-5);
    }
}

#[test]
fn group_norm_matches_definition() {
    let (c, len, groups) = (8, 6, 4);
    let x = pseudo(c * len, 7);
    let g: Vec<f32> = pseudo(c, 8).iter().map(|v| 1.0 + 0.3 * v).collect();
    let b = pseudo(c, 9);
    let mut y = x.clone();
    let (gb, bb) = (bytes_of(&g), bytes_of(&b));
    group_norm_mish(
        &mut y,
        c,
        len,
        groups,
        F32Slice::new(&gb).unwrap(),
        F32Slice::new(&bb).unwrap(),
    );
    let per = c / groups * len;
    for grp in 0..groups {
        let s = &x[grp * per..(grp + 1) * per];
        let mean = s.iter().map(|&v| v as f64).sum::<f64>() / per as f64;
        let var = s.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / per as f64;
        for j in 0..per {
            let ch = grp * (c / groups) + j / len;
            let n = (s[j] as f64 - mean) / (var + 1e-5).sqrt() * g[ch] as f64 + b[ch] as f64;
            let e = n * (1.0 + n.exp()).ln().tanh();
            assert!((y[grp * per + j] as f64 - e).abs() < 1e-5);
        }
    }
}
