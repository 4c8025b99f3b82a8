//! Functional layers over PyTorch-layout weights, shared by the U-Net and encoder graphs.

use burn::tensor::activation::mish;
use burn::tensor::module::{conv1d, conv2d};
use burn::tensor::ops::ConvOptions;
use burn::tensor::{Device, Int, Tensor};

use super::params::Cursor;

/// `y = x W^T + b` with a PyTorch `(out, in)` weight, for `x` of shape `(B, in)`.
pub fn linear(x: Tensor<2>, c: &mut Cursor<'_>) -> Tensor<2> {
    let w: Tensor<2> = c.take();
    let b: Tensor<1> = c.take();
    x.matmul(w.transpose()) + b.unsqueeze_dim(0)
}

/// GroupNorm over `(B, C, L)` (PyTorch: biased variance, eps 1e-5, per-channel affine).
pub fn group_norm(x: Tensor<3>, groups: usize, gamma: Tensor<1>, beta: Tensor<1>) -> Tensor<3> {
    let [b, c, l] = x.dims();
    let g = x.reshape([b, groups, (c / groups) * l]);
    let mean = g.clone().mean_dim(2);
    let centred = g - mean;
    let var = centred.clone().square().mean_dim(2);
    let normed = (centred / (var + 1e-5).sqrt()).reshape([b, c, l]);
    normed * gamma.reshape([1, c, 1]) + beta.reshape([1, c, 1])
}

/// GroupNorm over `(B, C, H, W)`.
pub fn group_norm_2d(x: Tensor<4>, groups: usize, gamma: Tensor<1>, beta: Tensor<1>) -> Tensor<4> {
    let [b, c, h, w] = x.dims();
    group_norm(x.reshape([b, c, h * w]), groups, gamma, beta).reshape([b, c, h, w])
}

/// `Conv1dBlock`: Conv1d(k, padding k/2) -> GroupNorm -> Mish.
pub fn conv1d_block(x: Tensor<3>, c: &mut Cursor<'_>, groups: usize) -> Tensor<3> {
    let w: Tensor<3> = c.take();
    let b: Tensor<1> = c.take();
    let k = w.dims()[2];
    let h = conv1d(x, w, Some(b), ConvOptions::new([1], [k / 2], [1], 1));
    let gamma = c.take();
    let beta = c.take();
    mish(group_norm(h, groups, gamma, beta))
}

/// Conv2d with the cursor's weight (and bias when `bias`).
pub fn conv2d_at(
    x: Tensor<4>,
    c: &mut Cursor<'_>,
    stride: usize,
    padding: usize,
    bias: bool,
) -> Tensor<4> {
    let w: Tensor<4> = c.take();
    let b = bias.then(|| c.take::<1>());
    conv2d(
        x,
        w,
        b,
        ConvOptions::new([stride, stride], [padding, padding], [1, 1], 1),
    )
}

/// `linspace(-1, 1, n)` (a single 0 for `n = 1`): the coordinate grids of the spatial softmax
/// and the positional embedding.
pub fn linspace(n: usize, device: &Device) -> Tensor<1> {
    if n == 1 {
        return Tensor::zeros([1], device);
    }
    Tensor::<1, Int>::arange(0..n as i64, device).float() * (2.0 / (n - 1) as f32) - 1.0
}
