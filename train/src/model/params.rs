//! The trainable tensors whose names, shapes and order the core defines
//! ([`crossway_core::params::for_each_model_tensor`]): the observation encoder and the U-Net.
//! The burn graphs read them through a [`Cursor`] in the same order the core's kernels do, so
//! the export is the tensors as they are, with nothing to map by hand.

use burn::module::{Module, Param};
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use crossway_core::config::{EncoderConfig, UnetConfig};
use crossway_core::params::{for_each_model_tensor, Layer, Param as Wb, TensorName};

/// Is this tensor fitted from data (a normalizer) rather than trained?
pub fn is_normalizer(layer: Layer) -> bool {
    matches!(
        layer,
        Layer::ActionNormalizer | Layer::ObsNormalizer | Layer::PixelNormalizer
    )
}

/// One trainable tensor's identity.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Spec {
    pub name: TensorName,
    pub shape: Vec<usize>,
}

/// The trainable core-defined tensors of a model, in the core's order, each stored flat.
#[derive(Module, Debug)]
pub struct CoreParams {
    pub tensors: Vec<Param<Tensor<1>>>,
    #[module(skip)]
    pub specs: Vec<Spec>,
}

/// The trainable tensors of `unet` and `encoder`, in file order (normalizers left out).
pub fn trainable_specs(unet: &UnetConfig, encoder: Option<&EncoderConfig>) -> Vec<Spec> {
    let mut specs = Vec::new();
    let _ = for_each_model_tensor(unet, encoder, &mut |name, shape| {
        if !is_normalizer(name.layer) {
            specs.push(Spec {
                name,
                shape: shape.dims().iter().map(|&d| d as usize).collect(),
            });
        }
        Ok::<(), ()>(())
    });
    specs
}

/// PyTorch's default initialisation for the layer that owns a tensor: norms start at
/// gamma 1 and beta 0; conv and linear weights and biases are `U(-1/sqrt(fan_in), 1/sqrt(fan_in))`
/// with the fan-in of the layer's weight (`in * kernel`; for ConvTranspose1d `out * kernel`).
fn init_values(spec: &Spec, weight_fan_in: usize, device: &Device) -> Tensor<1> {
    let n: usize = spec.shape.iter().product();
    let norm = matches!(
        spec.name.layer,
        Layer::BlockConv { norm: true, .. }
            | Layer::FinalBlock { norm: true }
            | Layer::TrunkConv { norm: true, .. }
    );
    if norm {
        let v = if spec.name.param == Wb::Weight {
            1.0
        } else {
            0.0
        };
        return Tensor::full([n], v, device);
    }
    let bound = 1.0 / (weight_fan_in.max(1) as f64).sqrt();
    Tensor::random([n], Distribution::Uniform(-bound, bound), device)
}

impl CoreParams {
    /// Fresh parameters with PyTorch's default initialisation.
    pub fn init(specs: Vec<Spec>, device: &Device) -> Self {
        let mut fan_in = 1;
        let tensors = specs
            .iter()
            .map(|s| {
                if s.name.param == Wb::Weight {
                    fan_in = s.shape[1..].iter().product::<usize>().max(1);
                }
                Param::from_tensor(init_values(s, fan_in, device))
            })
            .collect();
        CoreParams { tensors, specs }
    }

    /// Parameters from flat values in spec order (an export read back, or a test's weights).
    pub fn from_values(specs: Vec<Spec>, values: &[Vec<f32>], device: &Device) -> Self {
        let tensors = values
            .iter()
            .map(|v| {
                Param::from_tensor(Tensor::from_data(
                    TensorData::new(v.clone(), [v.len()]),
                    device,
                ))
            })
            .collect();
        CoreParams { tensors, specs }
    }

    /// Each tensor's values, flat, in spec order.
    pub fn values(&self) -> Vec<Vec<f32>> {
        self.tensors
            .iter()
            .map(|p| p.val().try_into_vec_as::<f32>().unwrap_or_default())
            .collect()
    }

    /// A cursor positioned at the first tensor whose layer satisfies `start`.
    pub fn cursor_at(&self, start: impl Fn(Layer) -> bool) -> Cursor<'_> {
        let i = self
            .specs
            .iter()
            .position(|s| start(s.name.layer))
            .unwrap_or(self.specs.len());
        Cursor { p: self, i }
    }
}

/// Reads tensors in order, reshaped to the core's shapes.
pub struct Cursor<'a> {
    p: &'a CoreParams,
    i: usize,
}

impl Cursor<'_> {
    /// The next tensor, checked against what the graph reading it knows: its kind (weight or
    /// bias) and the dims it can tell from its input (`None`: not known there). The graphs
    /// and the specs come from one definition; a mismatch is a bug, reported with the
    /// tensor's name, so a read out of order fails even between tensors of one rank.
    fn take<const D: usize>(&mut self, kind: Wb, known: [Option<usize>; D]) -> Tensor<D> {
        let Some(spec) = self.p.specs.get(self.i) else {
            panic!("the graph reads a {kind:?} past the last tensor");
        };
        let fits = spec.shape.len() == D
            && spec.name.param == kind
            && known
                .iter()
                .zip(&spec.shape)
                .all(|(k, &d)| k.is_none_or(|k| k == d));
        assert!(
            fits,
            "tensor {} has shape {:?}, the graph wants a {kind:?} of shape {known:?}",
            spec.name, spec.shape
        );
        let mut dims = [0usize; D];
        dims.copy_from_slice(&spec.shape);
        self.i += 1;
        self.p.tensors[self.i - 1].val().reshape(dims)
    }

    /// The next tensor as a weight of rank `D` whose dims match `known` where given.
    pub fn weight<const D: usize>(&mut self, known: [Option<usize>; D]) -> Tensor<D> {
        self.take(Wb::Weight, known)
    }

    /// The next tensor as a bias of `len` values.
    pub fn bias(&mut self, len: usize) -> Tensor<1> {
        self.take(Wb::Bias, [Some(len)])
    }

    /// A normalization's gamma and beta over `channels`.
    pub fn norm(&mut self, channels: usize) -> (Tensor<1>, Tensor<1>) {
        let gamma = self.take(Wb::Weight, [Some(channels)]);
        (gamma, self.take(Wb::Bias, [Some(channels)]))
    }

    /// Name of the next tensor (for checks).
    pub fn peek(&self) -> Option<Layer> {
        self.p.specs.get(self.i).map(|s| s.name.layer)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> CoreParams {
        let cfg = UnetConfig {
            action_dim: 2,
            horizon: 8,
            down_dims: heapless::Vec::from_slice(&[8, 16]).unwrap(),
            kernel_size: 3,
            n_groups: 4,
            step_embed_dim: 8,
            global_cond_dim: 4,
            film_scale: true,
        };
        CoreParams::init(trainable_specs(&cfg, None), &Device::flex())
    }

    #[test]
    fn the_cursor_reads_tensors_by_kind_and_shape() {
        let p = params();
        let mut c = p.cursor_at(|l| matches!(l, Layer::StepLinear { .. }));
        // The step MLP's first linear: (4 * 8, 8) and its bias.
        assert_eq!(c.weight([None, Some(8)]).dims(), [32, 8]);
        assert_eq!(c.bias(32).dims(), [32]);
    }

    #[test]
    #[should_panic(
        expected = "diffusion_step_encoder.1.weight has shape [32, 8], the graph wants a Bias"
    )]
    fn a_bias_read_where_a_weight_is_is_refused() {
        let p = params();
        let mut c = p.cursor_at(|l| matches!(l, Layer::StepLinear { .. }));
        let _ = c.bias(32);
    }

    #[test]
    #[should_panic(expected = "of shape [None, Some(9)]")]
    fn a_weight_of_the_right_rank_and_another_shape_is_refused() {
        let p = params();
        let mut c = p.cursor_at(|l| matches!(l, Layer::StepLinear { .. }));
        let _ = c.weight([None, Some(9)]);
    }
}
