//! The encoder kernels against direct definitions written here, the encoder configuration's
//! checks, model files with an encoder, their low-dim layout and pixel map, and version 1, 4
//! and 5 files.

mod common;

use crossway_core::config::{
    EncoderConfig, ImageEncoderConfig, PixelMap, PolicyConfig, ScheduleConfig, Trunk,
};
use crossway_core::crc::Crc32;
use crossway_core::error::{ConfigError, ModelFileError};
use crossway_core::model_file::WeightFormat;
use crossway_core::model_file::{self, Configs, DType, Model, TensorData, TensorEntry, WriteError};
use crossway_core::nn::{self, Conv2dGeom, F32Slice};
use crossway_core::observation::{BlockKeypoints, LowDimLayout};
use crossway_core::params::{for_each_model_tensor, Layer, Param};
use crossway_core::policy::Scratch;
use serde::Serialize;

fn lcg(seed: u32, n: usize) -> Vec<f32> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s = s.wrapping_mul(1664525).wrapping_add(1013904223);
            (s >> 8) as f32 / (1u32 << 24) as f32 * 2.0 - 1.0
        })
        .collect()
}

fn bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

#[test]
fn conv2d_matches_the_definition() {
    for (c_in, c_out, kernel, stride, padding, s) in [
        (3, 4, 3, 2, 1, 9),
        (2, 3, 5, 1, 2, 7),
        (4, 2, 1, 2, 0, 6),
        (1, 2, 7, 2, 3, 11),
    ] {
        let g = Conv2dGeom {
            c_in,
            c_out,
            kernel,
            stride,
            padding,
        };
        let x = lcg(1, c_in * s * s);
        let w = lcg(2, c_out * c_in * kernel * kernel);
        let b = lcg(3, c_out);
        let so = g.out_size(s);
        let mut y = vec![0.0; c_out * so * so];
        let (wb, bb) = (bytes(&w), bytes(&b));
        nn::conv2d(
            g,
            &x,
            s,
            F32Slice::new(&wb).unwrap(),
            Some(F32Slice::new(&bb).unwrap()),
            &mut y,
        );
        for o in 0..c_out {
            for oy in 0..so {
                for ox in 0..so {
                    let mut acc = b[o] as f64;
                    for i in 0..c_in {
                        for ky in 0..kernel {
                            for kx in 0..kernel {
                                let iy = (oy * stride + ky) as isize - padding as isize;
                                let ix = (ox * stride + kx) as isize - padding as isize;
                                if iy >= 0 && ix >= 0 && (iy as usize) < s && (ix as usize) < s {
                                    acc += w[((o * c_in + i) * kernel + ky) * kernel + kx] as f64
                                        * x[(i * s + iy as usize) * s + ix as usize] as f64;
                                }
                            }
                        }
                    }
                    let got = y[(o * so + oy) * so + ox] as f64;
                    assert!(
                        (got - acc).abs() < 1e-5,
                        "{g:?} at {o},{oy},{ox}: {got} vs {acc}"
                    );
                }
            }
        }
    }
}

#[test]
fn max_pool_and_spatial_softmax_match_their_definitions() {
    let (c, s) = (2, 7);
    let x = lcg(4, c * s * s);
    let so = (s + 2 - 3) / 2 + 1;
    let mut y = vec![0.0; c * so * so];
    nn::max_pool_3s2(&x, c, s, &mut y);
    for ch in 0..c {
        for oy in 0..so {
            for ox in 0..so {
                let mut m = f32::NEG_INFINITY;
                for iy in (2 * oy).saturating_sub(1)..(2 * oy + 2).min(s) {
                    for ix in (2 * ox).saturating_sub(1)..(2 * ox + 2).min(s) {
                        m = m.max(x[(ch * s + iy) * s + ix]);
                    }
                }
                assert_eq!(y[(ch * so + oy) * so + ox], m);
            }
        }
    }
    let (k, s) = (3, 5);
    let maps: Vec<f32> = lcg(5, k * s * s).iter().map(|v| v * 4.0).collect();
    let mut out = vec![0.0; 2 * k];
    nn::spatial_softmax(&maps, k, s, &mut out);
    for kk in 0..k {
        let m = &maps[kk * s * s..(kk + 1) * s * s];
        let z: f64 = m.iter().map(|&v| (v as f64).exp()).sum();
        let pos = |i: usize| -1.0 + 2.0 * i as f64 / (s - 1) as f64;
        let ex: f64 = m
            .iter()
            .enumerate()
            .map(|(i, &v)| (v as f64).exp() / z * pos(i % s))
            .sum();
        let ey: f64 = m
            .iter()
            .enumerate()
            .map(|(i, &v)| (v as f64).exp() / z * pos(i / s))
            .sum();
        assert!(
            (out[2 * kk] as f64 - ex).abs() < 1e-6 && (out[2 * kk + 1] as f64 - ey).abs() < 1e-6
        );
    }
}

fn plain(widths: &[u32], strides: &[u32]) -> Trunk {
    Trunk::Plain {
        widths: heapless::Vec::from_slice(widths).unwrap(),
        strides: heapless::Vec::from_slice(strides).unwrap(),
        kernel_size: 3,
    }
}

fn encoder(trunk: Trunk) -> EncoderConfig {
    EncoderConfig {
        low_dim: 2,
        image: Some(ImageEncoderConfig {
            frame_size: 24,
            crop_size: 20,
            trunk,
            keypoints: 4,
            feature_dim: 6,
            pixels: PixelMap::Symmetric,
        }),
    }
}

#[test]
fn encoder_configs_are_checked() {
    let mut unet = common::small_config();
    unet.global_cond_dim = 16; // 2 frames of (2 + 6)
    assert_eq!(
        encoder(plain(&[16, 32], &[2, 2])).validate(2, &unet),
        Ok(())
    );
    assert_eq!(
        encoder(plain(&[16, 32], &[2, 2])).validate(3, &unet),
        Err(ConfigError::CondMismatch {
            encoder: 24,
            unet: 16
        })
    );
    assert_eq!(
        encoder(plain(&[16, 32], &[2])).validate(2, &unet),
        Err(ConfigError::StageCount {
            widths: 2,
            strides: 1
        })
    );
    assert_eq!(
        encoder(plain(&[16, 24], &[2, 2])).validate(2, &unet),
        Err(ConfigError::ChannelsNotDivisible {
            channels: 24,
            n_groups: 16
        })
    );
    let mut e = encoder(plain(&[16], &[2]));
    e.image.as_mut().unwrap().crop_size = 30;
    assert!(matches!(
        e.validate(2, &unet),
        Err(ConfigError::TooLarge {
            field: "crop_size",
            ..
        })
    ));
}

/// A model file with a plain-trunk encoder, through the public writer.
fn model_with_encoder() -> (Vec<u8>, EncoderConfig) {
    model_with_layout(&LowDimLayout::Unrecorded).unwrap()
}

/// The same model, recording `layout`.
fn model_with_layout(layout: &LowDimLayout) -> Result<(Vec<u8>, EncoderConfig), WriteError> {
    model_with(layout, None)
}

/// The same model; with `pixels`, its image encoder maps pixels per channel by these scales
/// and offsets. Every other tensor holds the same values either way.
fn model_with(
    layout: &LowDimLayout,
    pixels: Option<([f32; 3], [f32; 3])>,
) -> Result<(Vec<u8>, EncoderConfig), WriteError> {
    let mut unet = common::small_config();
    unet.global_cond_dim = 16;
    let mut enc = encoder(plain(&[16, 32], &[2, 2]));
    if pixels.is_some() {
        enc.image.as_mut().unwrap().pixels = PixelMap::PerChannel;
    }
    let (mut names, mut shapes, mut data) = (vec![], vec![], vec![]);
    let mut seed = 0;
    for_each_model_tensor(&unet, Some(&enc), &mut |n, s| {
        names.push(n.to_string());
        shapes.push(s.dims().to_vec());
        data.push(match (n.layer, pixels) {
            (Layer::PixelNormalizer, Some((scale, offset))) => match n.param {
                Param::Weight => scale.to_vec(),
                Param::Bias => offset.to_vec(),
            },
            _ => {
                seed += 1;
                lcg(seed, s.numel() as usize)
                    .iter()
                    .map(|v| v * 0.1)
                    .collect::<Vec<f32>>()
            }
        });
        Ok::<(), ()>(())
    })
    .unwrap();
    let views: Vec<TensorData> = (0..names.len())
        .map(|i| TensorData {
            name: &names[i],
            shape: &shapes[i],
            data: &data[i],
        })
        .collect();
    let (s, p) = (ScheduleConfig::default(), PolicyConfig::default());
    let c = Configs {
        unet: &unet,
        schedule: &s,
        policy: &p,
        encoder: Some(&enc),
        low_dim_layout: layout,
    };
    let mut out = vec![0; model_file::encoded_len_of(&c, &views)?];
    model_file::write_configs(&c, &views, &mut out)?;
    Ok((out, enc))
}

#[test]
fn the_low_dim_layout_is_recorded_checked_and_absent_from_version_4() {
    let (file, _) = model_with_layout(&LowDimLayout::AgentPos).unwrap();
    let model = Model::parse(&file).unwrap();
    assert_eq!(model.header().low_dim_layout, LowDimLayout::AgentPos);

    // Nine keypoints and agent_pos are 20 values: not what this encoder's 2 are.
    let nine = LowDimLayout::KeypointsThenAgentPos(BlockKeypoints {
        local: heapless::Vec::from_slice(&[[1.0, 2.0]; 9]).unwrap(),
    });
    assert_eq!(
        model_with_layout(&nine).unwrap_err(),
        WriteError::Invalid(ModelFileError::Config(ConfigError::LowDimLayout {
            layout: 20,
            encoder: 2
        }))
    );

    // Version 5 is the same header without the image encoder's pixel map, version 4 also
    // without the layout.
    let h = model.header();
    let v5 = restamp(&file, &old_header(h, true), 5);
    let old = Model::parse(&v5).unwrap();
    assert_eq!(old.header(), h);
    assert!(old.tensors().zip(model.tensors()).all(|(a, b)| a == b));
    let v4 = restamp(&file, &old_header(h, false), 4);
    let old = Model::parse(&v4).unwrap();
    assert_eq!(old.header().low_dim_layout, LowDimLayout::Unrecorded);
    assert_eq!(old.header().encoder, model.header().encoder);
    assert!(old.tensors().zip(model.tensors()).all(|(a, b)| a == b));
}

/// Versions 2 to 5 of the image encoder: no pixel map.
#[derive(Serialize)]
struct ImageEncoderV5<'a> {
    frame_size: u32,
    crop_size: u32,
    trunk: &'a Trunk,
    keypoints: u32,
    feature_dim: u32,
}

#[derive(Serialize)]
struct EncoderV5<'a> {
    low_dim: u32,
    image: Option<ImageEncoderV5<'a>>,
}

#[derive(Serialize)]
struct HeaderV4<'a> {
    unet: &'a crossway_core::config::UnetConfig,
    schedule: &'a ScheduleConfig,
    policy: &'a PolicyConfig,
    encoder: Option<EncoderV5<'a>>,
    tensor_count: u32,
    unet_weights: WeightFormat,
    encoder_weights: WeightFormat,
}

/// `h` encoded as a version 5 header (`with_layout`) or a version 4 one.
fn old_header(h: &model_file::Header, with_layout: bool) -> Vec<u8> {
    let encoder = h.encoder.as_ref().map(|e| EncoderV5 {
        low_dim: e.low_dim,
        image: e.image.as_ref().map(|i| ImageEncoderV5 {
            frame_size: i.frame_size,
            crop_size: i.crop_size,
            trunk: &i.trunk,
            keypoints: i.keypoints,
            feature_dim: i.feature_dim,
        }),
    });
    let mut b = postcard::to_allocvec(&HeaderV4 {
        unet: &h.unet,
        schedule: &h.schedule,
        policy: &h.policy,
        encoder,
        tensor_count: h.tensor_count,
        unet_weights: h.unet_weights,
        encoder_weights: h.encoder_weights,
    })
    .unwrap();
    if with_layout {
        b.extend(postcard::to_allocvec(&h.low_dim_layout).unwrap());
    }
    b
}

/// `file` with its header replaced by `old` (shorter) and stamped `version`: the table and the
/// data stay where they were, the padding before the data grows, the CRC is resealed.
fn restamp(file: &[u8], old: &[u8], version: u16) -> Vec<u8> {
    let header = Model::parse(file).unwrap().header().clone();
    let new_len = postcard::to_allocvec(&header).unwrap().len();
    let diff = new_len - old.len();
    let data_offset = u32::from_le_bytes(file[12..16].try_into().unwrap()) as usize;
    let mut v = file[..24].to_vec();
    v.extend_from_slice(old);
    v.extend_from_slice(&file[24 + new_len..data_offset]);
    v.resize(data_offset, 0);
    v.extend_from_slice(&file[data_offset..]);
    v[4..6].copy_from_slice(&version.to_le_bytes());
    let h = u32::from_le_bytes(v[8..12].try_into().unwrap()) - diff as u32;
    v[8..12].copy_from_slice(&h.to_le_bytes());
    let mut crc = Crc32::default();
    crc.update(&v[..20]);
    crc.update(&v[24..]);
    v[20..24].copy_from_slice(&crc.finish().to_le_bytes());
    v
}

/// The image features of `file`'s f32 encoder for one frame (centre crop).
fn features(file: &[u8], frame: &[u8]) -> Vec<f32> {
    let model = Model::parse(file).unwrap();
    let enc = model.encoder().unwrap().unwrap();
    let mut out = vec![0.0; enc.config().frame_features()];
    let mut scratch = vec![0.0; enc.scratch_len()];
    enc.encode_frame(frame, &[0.5, -0.5], None, &mut out, &mut scratch)
        .unwrap();
    out
}

#[test]
fn a_per_channel_pixel_map_normalizes_each_channel_by_its_tensors() {
    let frame: Vec<u8> = (0..24 * 24 * 3).map(|i| (i * 7 % 256) as u8).collect();
    let (symmetric, _) = model_with(&LowDimLayout::Unrecorded, None).unwrap();
    // The symmetric map as per-channel tensors: the same bits.
    let (same, enc) = model_with(&LowDimLayout::Unrecorded, Some(([2.0; 3], [-1.0; 3]))).unwrap();
    let model = Model::parse(&same).unwrap();
    assert_eq!(model.header().encoder.as_ref(), Some(&enc));
    let names: Vec<&str> = model.tensors().map(|t| t.name).collect();
    assert_eq!(
        names[2..6],
        [
            "normalizer.obs.scale",
            "normalizer.obs.offset",
            "normalizer.pixels.scale",
            "normalizer.pixels.offset"
        ]
    );
    assert_eq!(features(&same, &frame), features(&symmetric, &frame));
    // Channel 1 mapped upside down: the symmetric model on a frame whose channel 1 is
    // inverted (255 - p), to rounding.
    let (flipped, _) = model_with(
        &LowDimLayout::Unrecorded,
        Some(([2.0, -2.0, 2.0], [-1.0, 1.0, -1.0])),
    )
    .unwrap();
    let inverted: Vec<u8> = frame
        .iter()
        .enumerate()
        .map(|(i, &p)| if i % 3 == 1 { 255 - p } else { p })
        .collect();
    let (a, b) = (features(&flipped, &frame), features(&symmetric, &inverted));
    assert_ne!(a, features(&symmetric, &frame));
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() <= 1e-5 * (1.0 + y.abs()), "{x} vs {y}");
    }
    // Version 5 had no pixel tensors: the same table stamped 5 is refused.
    let v5_style = restamp(&same, &old_header(model.header(), true), 5);
    assert!(Model::parse(&v5_style).is_err());
}

#[test]
fn a_model_with_an_encoder_runs_and_rejects_wrong_inputs() {
    let (file, enc) = model_with_encoder();
    let model = Model::parse(&file).unwrap();
    assert_eq!(model.header().encoder.as_ref(), Some(&enc));
    let policy = crossway_core::policy::Policy::new(&model).unwrap();
    let frames: Vec<u8> = (0..2 * 24 * 24 * 3).map(|i| (i % 251) as u8).collect();
    let low = [0.5, -0.5, 0.25, 0.0];
    let mut scratch = vec![0.0; policy.scratch_len().f32];
    let mut actions = vec![0.0; 16];
    let obs = crossway_core::policy::Observation {
        frames: &frames,
        low_dim: &low,
    };
    let sampler = crossway_core::sampler::SamplerConfig {
        kind: crossway_core::schedule::SchedulerKind::Ddim,
        steps: 4,
    };
    policy
        .act(
            &obs,
            sampler,
            &mut crossway_core::rng::GaussianRng::new(1),
            &mut (),
            &mut actions,
            Scratch::f32_only(&mut scratch),
        )
        .unwrap();
    assert!(actions.iter().all(|a| a.is_finite()));
    let short = crossway_core::policy::Observation {
        frames: &frames[1..],
        low_dim: &low,
    };
    let err = policy
        .act(
            &short,
            sampler,
            &mut crossway_core::rng::GaussianRng::new(1),
            &mut (),
            &mut actions,
            Scratch::f32_only(&mut scratch),
        )
        .unwrap_err();
    assert!(
        matches!(
            err,
            crossway_core::Error::BufferLength {
                what: "observation frames",
                ..
            }
        ),
        "{err}"
    );
    let err = policy
        .act(
            &obs,
            sampler,
            &mut crossway_core::rng::GaussianRng::new(1),
            &mut (),
            &mut actions,
            Scratch::f32_only(&mut scratch[..10]),
        )
        .unwrap_err();
    assert!(matches!(err, crossway_core::Error::ScratchTooSmall { .. }));
    // A model without an encoder has no policy over observations.
    let plain = common::small_model();
    assert_eq!(
        crossway_core::policy::Policy::new(&Model::parse(&plain).unwrap()).unwrap_err(),
        crossway_core::Error::NoEncoder
    );
}

#[derive(Serialize)]
struct HeaderV1<'a> {
    unet: &'a crossway_core::config::UnetConfig,
    schedule: ScheduleConfig,
    policy: PolicyConfig,
    tensor_count: u32,
}

#[test]
fn version_1_files_are_still_read() {
    // A version 1 file assembled here byte by byte, following the v1 layout.
    let cfg = common::small_config();
    let owned = common::Owned::of(&cfg);
    let mut header = postcard::to_allocvec(&HeaderV1 {
        unet: &cfg,
        schedule: ScheduleConfig::default(),
        policy: PolicyConfig::default(),
        tensor_count: owned.names.len() as u32,
    })
    .unwrap();
    let mut offset = 0u32;
    let mut data = Vec::new();
    for i in 0..owned.names.len() {
        let len = (owned.data[i].len() * 4) as u32;
        let e = TensorEntry {
            name: &owned.names[i],
            dtype: DType::F32,
            shape: heapless::Vec::from_slice(&owned.shapes[i]).unwrap(),
            offset,
            len,
        };
        header.extend(postcard::to_allocvec(&e).unwrap());
        data.extend(bytes(&owned.data[i]));
        offset += len;
    }
    let data_offset = (24 + header.len()).div_ceil(16) * 16;
    let file_len = data_offset + data.len();
    let mut f = vec![0u8; file_len];
    f[0..4].copy_from_slice(b"CRWY");
    f[4..6].copy_from_slice(&1u16.to_le_bytes());
    f[8..12].copy_from_slice(&(header.len() as u32).to_le_bytes());
    f[12..16].copy_from_slice(&(data_offset as u32).to_le_bytes());
    f[16..20].copy_from_slice(&(file_len as u32).to_le_bytes());
    f[24..24 + header.len()].copy_from_slice(&header);
    f[data_offset..].copy_from_slice(&data);
    let mut crc = Crc32::default();
    crc.update(&f[..20]);
    crc.update(&f[24..]);
    f[20..24].copy_from_slice(&crc.finish().to_le_bytes());
    let m = Model::parse(&f).unwrap();
    assert_eq!(m.header().encoder, None);
    let v2 = common::small_model();
    let m2 = Model::parse(&v2).unwrap();
    assert_eq!(m.header().unet, m2.header().unet);
    // Same weights, same outputs.
    let (u1, u2) = (m.unet().unwrap(), m2.unet().unwrap());
    let mut s = vec![0.0; u1.scratch_len()];
    let (mut e1, mut e2) = (vec![0.0; 16], vec![0.0; 16]);
    let x = lcg(9, 16);
    u1.forward(&x, 5, &[0.1, 0.2, 0.3, 0.4], &mut e1, &mut s)
        .unwrap();
    u2.forward(&x, 5, &[0.1, 0.2, 0.3, 0.4], &mut e2, &mut s)
        .unwrap();
    assert_eq!(e1, e2);
    // A version from the future is refused by name.
    f[4] = 7;
    assert_eq!(
        Model::parse(&f).unwrap_err(),
        ModelFileError::UnsupportedVersion {
            found: 7,
            supported: 6
        }
    );
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(1500))]
    /// Edits of a valid file with an encoder (CRC resealed, so the deeper checks run) give a
    /// model or an error, never a panic; accepted models run.
    #[test]
    fn edited_encoder_models_never_panic(edits in proptest::collection::vec((0usize..4096, proptest::prelude::any::<u8>()), 1..6)) {
        let (mut file, _) = model_with_encoder();
        for &(at, v) in &edits {
            // Most edits land in the header and table, where the structure lives.
            let i = at % 512.min(file.len());
            file[i] = v;
        }
        common::reseal(&mut file);
        if let Ok(model) = Model::parse(&file) {
            if let Ok(policy) = crossway_core::policy::Policy::new(&model) {
                if policy.scratch_len().f32 < 1 << 22 && policy.frame_len() < 1 << 20 {
                    let enc = policy.encoder().config().clone();
                    let frames = vec![128u8; policy.n_obs() * policy.frame_len()];
                    let low = vec![0.1f32; policy.n_obs() * enc.low_dim as usize];
                    let mut scratch = vec![0.0; policy.scratch_len().f32];
                    let mut actions = vec![0.0; model.header().unet.action_len()];
                    let obs = crossway_core::policy::Observation { frames: &frames, low_dim: &low };
                    let sampler = crossway_core::sampler::SamplerConfig { kind: crossway_core::schedule::SchedulerKind::Ddim, steps: 2 };
                    let _ = policy.act(&obs, sampler, &mut crossway_core::rng::GaussianRng::new(0), &mut (), &mut actions, Scratch::f32_only(&mut scratch));
                }
            }
        }
    }
}
