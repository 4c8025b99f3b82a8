//! Configuration overrides shared by the tests that train: the presets shrunk to models that
//! train in seconds.
#![allow(dead_code)]

use std::path::Path;

/// The U-Net of every tiny test model (image or low-dim).
pub const TINY_UNET: [&str; 2] = ["model.down_dims=[16, 32]", "model.step_embed_dim=16"];

/// The edge preset's image encoder and state decoder at a test's size (28-pixel crops, 16-pixel
/// reconstructions); with [`TINY_UNET`], the tiny image model.
pub const TINY_IMAGE: [&str; 8] = [
    "model.trunk_widths=[16, 16]",
    "model.trunk_strides=[2, 2]",
    "model.crop_size=28",
    "model.keypoints=8",
    "model.feature_dim=16",
    "decoder.channels=[16, 8]",
    "decoder.image_size=16",
    "decoder.pos_emb=8",
];

/// [`TINY_UNET`] then [`TINY_IMAGE`], as owned overrides.
pub fn tiny_image_model() -> Vec<String> {
    TINY_UNET
        .iter()
        .chain(&TINY_IMAGE)
        .map(|s| s.to_string())
        .collect()
}

/// Frame size of [`write_dataset`]'s images.
pub const FRAME: usize = 32;

/// Episodes of a coloured square moving towards a goal: the action is the next position, the
/// state the current one, the frame shows the square.
pub fn write_dataset(dir: &Path, episodes: usize, len: usize, seed: u64) {
    let mut rng = crossway_host_common::rng::SplitRng::new(seed);
    let (mut img, mut state, mut action, mut ends) = (vec![], vec![], vec![], vec![]);
    for e in 0..episodes {
        let (mut x, mut y) = (rng.below(400) as f32 + 50.0, rng.below(400) as f32 + 50.0);
        let (gx, gy) = (256.0f32, 256.0f32);
        for _ in 0..len {
            let (nx, ny) = (x + (gx - x) * 0.15, y + (gy - y) * 0.15);
            let (px, py) = (
                (x / 512.0 * FRAME as f32) as usize,
                (y / 512.0 * FRAME as f32) as usize,
            );
            for r in 0..FRAME {
                for c in 0..FRAME {
                    let inside = r.abs_diff(py) <= 3 && c.abs_diff(px) <= 3;
                    let rgb = if inside {
                        [230.0, 60.0, 40.0]
                    } else {
                        [240.0, 240.0, 240.0]
                    };
                    img.extend_from_slice(&rgb);
                }
            }
            state.extend_from_slice(&[x, y, 0.0, 0.0, 0.0]);
            action.extend_from_slice(&[nx, ny]);
            x = nx;
            y = ny;
        }
        ends.push(((e + 1) * len) as i64);
    }
    let w = crossway_datasets::ReplayWriter::create(dir).unwrap();
    w.write_f32("img", &[FRAME, FRAME, 3], &img, 64).unwrap();
    w.write_f32("state", &[5], &state, 256).unwrap();
    w.write_f32("action", &[2], &action, 256).unwrap();
    w.write_episode_ends(&ends).unwrap();
}
