//! Configuration overrides shared by the tests that train: the presets shrunk to models that
//! train in seconds.
#![allow(dead_code)]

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
