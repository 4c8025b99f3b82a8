//! The observation encoder (docs/model.md §2) in burn, batched over frames: the steps of
//! [`crossway_core::config::trunk_steps`], reading the parameters in the order of
//! [`crossway_core::params::for_each_encoder_tensor`].

use burn::tensor::activation::{relu, softmax};
use burn::tensor::module::max_pool2d;
use burn::tensor::ops::MaxPoolOptions;
use burn::tensor::Tensor;
use crossway_core::config::{trunk_steps, ImageEncoderConfig, TrunkStep, TRUNK_GROUP_CHANNELS};
use crossway_core::nn::Conv2dGeom;
use crossway_core::params::Layer;

use super::ops::{conv2d_at, linear, linspace};
use super::params::{CoreParams, Cursor};
use crossway_burn_ops::{group_norm, Activation};

/// Conv2d -> GroupNorm (16 channels a group) -> `act`.
fn conv_norm(
    x: Tensor<4>,
    c: &mut Cursor<'_>,
    geom: Conv2dGeom,
    bias: bool,
    act: Activation,
) -> Tensor<4> {
    let y = conv2d_at(x, c, geom.stride, geom.padding, bias);
    let ch = y.dims()[1];
    let (gamma, beta) = c.norm(ch);
    group_norm(y, ch / TRUNK_GROUP_CHANNELS as usize, gamma, beta, act)
}

/// Image features `(N, feature_dim)` of cropped frames `(N, 3, crop, crop)` already mapped to
/// `[-1, 1]`.
pub fn encode_images(img: &ImageEncoderConfig, params: &CoreParams, x: Tensor<4>) -> Tensor<2> {
    let mut c = params.cursor_at(|l| matches!(l, Layer::TrunkConv { .. }));
    let mut x = x;
    for step in trunk_steps(img) {
        x = match step {
            TrunkStep::ConvNorm { geom, bias, .. } => {
                conv_norm(x, &mut c, geom, bias, Activation::Relu)
            }
            TrunkStep::MaxPool { .. } => max_pool2d(
                x,
                MaxPoolOptions::new([3, 3])
                    .with_stride([2, 2])
                    .with_padding([1, 1]),
            ),
            TrunkStep::BasicBlock {
                conv1,
                conv2,
                shortcut,
                ..
            } => {
                let h = conv_norm(x.clone(), &mut c, conv1, false, Activation::Relu);
                let h = conv_norm(h, &mut c, conv2, false, Activation::Identity);
                let shortcut = match shortcut {
                    Some(g) => conv_norm(x, &mut c, g, false, Activation::Identity),
                    None => x,
                };
                relu(h + shortcut)
            }
        };
    }
    // Spatial softmax: keypoint maps, softmax over positions, expected (x, y).
    let maps = conv2d_at(x, &mut c, 1, 0, true);
    let [n, k, h, w] = maps.dims();
    let att = softmax(maps.reshape([n, k, h * w]), 2);
    let device = att.device();
    let xs = linspace(w, &device)
        .unsqueeze_dim::<2>(0)
        .repeat_dim(0, h)
        .reshape([1, 1, h * w]);
    let ys = linspace(h, &device)
        .unsqueeze_dim::<2>(1)
        .repeat_dim(1, w)
        .reshape([1, 1, h * w]);
    let ex = (att.clone() * xs).sum_dim(2);
    let ey = (att * ys).sum_dim(2);
    let coords = Tensor::cat(vec![ex, ey], 2).reshape([n, 2 * k]);
    relu(linear(coords, &mut c))
}
