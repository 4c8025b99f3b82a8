//! The int8 image encoder's pixel map: per-channel pixel tensors stay f32 beside the int8
//! blob and set each channel's input codes.

use crossway_core::config::{
    EncoderConfig, ImageEncoderConfig, PixelMap, PolicyConfig, ScheduleConfig, Trunk, UnetConfig,
};
use crossway_core::model_file::{self, Configs, Model, TensorData};
use crossway_core::observation::LowDimLayout;
use crossway_core::params::{for_each_model_tensor, Layer, Param};
use crossway_quantize::{quantize_policy, Window};

const FRAME: usize = 24;

/// An f32 model with a plain-trunk encoder; with `pixels`, a per-channel pixel map of these
/// scales and offsets. Every other tensor holds the same values either way.
fn f32_model(pixels: Option<([f32; 3], [f32; 3])>) -> Vec<u8> {
    let unet = UnetConfig {
        action_dim: 2,
        horizon: 8,
        down_dims: heapless::Vec::from_slice(&[8, 16]).unwrap(),
        kernel_size: 3,
        n_groups: 4,
        step_embed_dim: 8,
        global_cond_dim: 16,
        film_scale: true,
    };
    let enc = EncoderConfig {
        low_dim: 2,
        image: Some(ImageEncoderConfig {
            frame_size: FRAME as u32,
            crop_size: 20,
            trunk: Trunk::Plain {
                widths: heapless::Vec::from_slice(&[16, 32]).unwrap(),
                strides: heapless::Vec::from_slice(&[2, 2]).unwrap(),
                kernel_size: 3,
            },
            keypoints: 4,
            feature_dim: 6,
            pixels: if pixels.is_some() {
                PixelMap::PerChannel
            } else {
                PixelMap::Symmetric
            },
        }),
    };
    let (mut names, mut shapes, mut data) = (vec![], vec![], vec![]);
    let mut state = 1u32;
    for_each_model_tensor(&unet, Some(&enc), &mut |n, s| {
        names.push(n.to_string());
        shapes.push(s.dims().to_vec());
        let len = s.numel() as usize;
        data.push(match (n.layer, n.param, pixels) {
            (Layer::PixelNormalizer, Param::Weight, Some((scale, _))) => scale.to_vec(),
            (Layer::PixelNormalizer, Param::Bias, Some((_, offset))) => offset.to_vec(),
            (Layer::TrunkConv { norm: true, .. }, Param::Weight, _) => vec![1.0; len],
            _ => (0..len)
                .map(|_| {
                    state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                    ((state >> 8) as f32 / 16_777_216.0 - 0.5) * 0.4
                })
                .collect(),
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
        low_dim_layout: &LowDimLayout::Unrecorded,
    };
    let mut out = vec![0; model_file::encoded_len_of(&c, &views).unwrap()];
    model_file::write_configs(&c, &views, &mut out).unwrap();
    out
}

fn frame(seed: usize) -> Vec<u8> {
    (0..FRAME * FRAME * 3)
        .map(|i| ((i * 7 + seed * 31) % 256) as u8)
        .collect()
}

fn windows() -> Vec<Window> {
    (0..6)
        .map(|s| Window {
            frames: [frame(s), frame(s + 1)].concat(),
            low_dim: vec![0.5, -0.5, 0.25, 0.0],
        })
        .collect()
}

/// The image features of the int8 model `file` for one frame (centre crop).
fn int8_features(file: &[u8], frame: &[u8]) -> Vec<f32> {
    let model = Model::parse(file).unwrap();
    let enc = model.int8_encoder().unwrap().unwrap();
    let need = enc.scratch_len();
    let (mut f, mut i8s, mut i32s) = (vec![0.0; need.f32], vec![0; need.i8], vec![0; need.i32]);
    let mut out = vec![0.0; enc.config().frame_features()];
    let s = crossway_core::scratch::Scratch {
        f32: &mut f,
        i8: &mut i8s,
        i32: &mut i32s,
    };
    enc.encode_frame(frame, &[0.5, -0.5], None, &mut out, s)
        .unwrap();
    out
}

fn tensor<'m>(model: &Model<'m>, name: &str) -> Option<Vec<f32>> {
    model.tensor(name).map(|t| t.iter().collect())
}

#[test]
fn per_channel_pixel_tensors_set_each_channels_int8_codes() {
    let symmetric = quantize_policy(&f32_model(None), &windows()).unwrap();
    let same = quantize_policy(&f32_model(Some(([2.0; 3], [-1.0; 3]))), &windows()).unwrap();
    let (ms, m2) = (
        Model::parse(&symmetric).unwrap(),
        Model::parse(&same).unwrap(),
    );
    // The pixel tensors stay f32 ahead of the blob; the blob is the symmetric model's.
    assert_eq!(tensor(&m2, "normalizer.pixels.scale"), Some(vec![2.0; 3]));
    assert_eq!(tensor(&m2, "normalizer.pixels.offset"), Some(vec![-1.0; 3]));
    assert_eq!(tensor(&ms, "normalizer.pixels.scale"), None);
    let blob = |file: &[u8]| {
        let m = Model::parse(file).unwrap();
        let t = m
            .tensors()
            .find(|t| t.name == model_file::INT8_ENCODER_TENSOR)
            .unwrap();
        let data = u32::from_le_bytes(file[12..16].try_into().unwrap()) as usize;
        let at = data + t.offset as usize;
        file[at..at + t.len as usize].to_vec()
    };
    assert!(blob(&symmetric) == blob(&same));
    let f = frame(40);
    assert_eq!(int8_features(&same, &f), int8_features(&symmetric, &f));

    // Channel 1 upside down: the symmetric model on a frame with channel 1 inverted, to
    // within the int8 encoder's rounding, and far from the unflipped features.
    let flipped = quantize_policy(
        &f32_model(Some(([2.0, -2.0, 2.0], [-1.0, 1.0, -1.0]))),
        &windows()
            .into_iter()
            .map(|w| Window {
                frames: w
                    .frames
                    .iter()
                    .enumerate()
                    .map(|(i, &p)| if i % 3 == 1 { 255 - p } else { p })
                    .collect(),
                ..w
            })
            .collect::<Vec<_>>(),
    )
    .unwrap();
    let inverted: Vec<u8> = f
        .iter()
        .enumerate()
        .map(|(i, &p)| if i % 3 == 1 { 255 - p } else { p })
        .collect();
    let a = int8_features(&flipped, &inverted);
    let b = int8_features(&symmetric, &f);
    let far = int8_features(&symmetric, &inverted);
    let dist = |x: &[f32], y: &[f32]| {
        x.iter()
            .zip(y)
            .map(|(p, q)| (p - q).abs())
            .fold(0.0, f32::max)
    };
    assert!(
        dist(&a, &b) * 10.0 < dist(&far, &b),
        "flipped {} vs unflipped {}",
        dist(&a, &b),
        dist(&far, &b)
    );
}
