//! The full Crossway model in burn: observation encoder, conditional U-Net, state decoder.
//!
//! The encoder and U-Net graphs are written over the core's parameter definition
//! ([`params::CoreParams`]); the decoder, which exists only in training, is ordinary burn
//! modules.

pub mod decoder;
pub mod encoder;
pub mod ops;
pub mod params;
pub mod unet;

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use crossway_core::config::{EncoderConfig, UnetConfig};

use decoder::{DecoderConfig, Design, Reconstruction, StateDecoder};
use params::{trainable_specs, CoreParams};

/// What the model needs to know about its shapes.
#[derive(Clone, Debug, PartialEq)]
pub struct ModelShape {
    pub unet: UnetConfig,
    pub encoder: EncoderConfig,
    pub n_obs: usize,
    pub decoder: DecoderConfig,
}

/// Encoder + U-Net (core-defined tensors) and the optional decoder.
#[derive(Module, Debug)]
pub struct Crossway {
    pub core: CoreParams,
    pub decoder: Option<StateDecoder>,
    #[module(skip)]
    pub shape: ModelShape,
}

/// One batch of model inputs, all normalized.
#[derive(Clone, Debug)]
pub struct Inputs {
    /// Cropped frames `(B * n_obs, 3, crop, crop)` in `[-1, 1]`, frame-major per sample.
    pub images: Option<Tensor<4>>,
    /// Low-dim states `(B * n_obs, low_dim)`.
    pub low_dim: Option<Tensor<2>>,
}

/// The loss parts of one batch.
pub struct Losses {
    pub total: Tensor<1>,
    pub diffusion: Tensor<1>,
    pub recon_image: Option<Tensor<1>>,
    pub recon_low_dim: Option<Tensor<1>>,
}

impl Crossway {
    /// A freshly initialised model.
    pub fn new(shape: ModelShape, device: &Device) -> Self {
        let core = CoreParams::init(trainable_specs(&shape.unet, Some(&shape.encoder)), device);
        let decoder = (shape.decoder.design != Design::Baseline).then(|| {
            let levels = shape.unet.levels();
            let len = shape.unet.horizon as usize >> (levels - 1);
            StateDecoder::new(
                &shape.decoder,
                shape.unet.dim(levels - 1),
                len,
                shape.unet.global_cond_dim as usize,
                shape.n_obs,
                shape.encoder.low_dim as usize,
                device,
            )
        });
        Crossway {
            core,
            decoder,
            shape,
        }
        .numbered()
    }

    /// The parameters' ids numbered 0, 1, ... in module order. burn draws a random id for each
    /// new parameter, and checkpoints store the ids (the optimizer's state is keyed by them):
    /// numbered, two runs of one configuration write the same checkpoint bytes
    /// (docs/reproducibility.md).
    fn numbered(self) -> Self {
        use burn::module::{ModuleMapper, Param, ParamId};
        struct Number(u64);
        impl ModuleMapper for Number {
            fn map_float<const D: usize>(&mut self, mut p: Param<Tensor<D>>) -> Param<Tensor<D>> {
                p.id = ParamId::from(self.0);
                self.0 += 1;
                p
            }
        }
        self.map(&mut Number(0))
    }

    /// A model initialised from `seed` alone: burn's generator is process-wide and its
    /// initialisers are lazy, so seeding, building and drawing every value happen under one
    /// lock (two trainings in one process then still start from the same weights). The values
    /// are drawn by the Flex backend whatever `device` is, then copied there, so a seed gives
    /// the same initial model on every backend (each backend's own generator draws others).
    pub fn seeded(shape: ModelShape, device: &Device, seed: u64) -> Self {
        let flex = if device.is_autodiff() {
            Device::flex().autodiff()
        } else {
            Device::flex()
        };
        if *device == flex {
            Self::seeded_here(shape, device, seed)
        } else {
            Self::seeded_here(shape, &flex, seed).fork(device)
        }
    }

    fn seeded_here(shape: ModelShape, device: &Device, seed: u64) -> Self {
        use burn::module::{ModuleVisitor, Param};
        struct Touch;
        impl ModuleVisitor for Touch {
            fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
                let _ = p.val();
            }
        }
        static INIT: std::sync::Mutex<()> = std::sync::Mutex::new(());
        let _guard = INIT.lock().unwrap_or_else(|e| e.into_inner());
        device.seed(seed);
        let model = Crossway::new(shape, device);
        model.visit(&mut Touch);
        model
    }

    /// The U-Net condition `(B, n_obs * frame_features)`.
    pub fn encode(&self, inputs: &Inputs, batch: usize) -> Tensor<2> {
        let mut parts = Vec::new();
        if let Some(low) = &inputs.low_dim {
            parts.push(low.clone());
        }
        if let (Some(img), Some(cfg)) = (&inputs.images, &self.shape.encoder.image) {
            parts.push(encoder::encode_images(cfg, &self.core, img.clone()));
        }
        let per_frame = Tensor::cat(parts, 1);
        let f = per_frame.dims()[1];
        per_frame.reshape([batch, self.shape.n_obs * f])
    }

    /// Predicted noise and intersection for `sample (B, T, A)` at steps `t (B,)`.
    pub fn denoise(&self, sample: Tensor<3>, t: Tensor<1>, cond: Tensor<2>) -> unet::UnetOutput {
        unet::forward(&self.shape.unet, &self.core, sample, t, cond)
    }

    /// `MSE(eps) + alpha * sum MSE(recon)` for one batch: `noisy` actions at steps `t` with
    /// the `noise` that was added; reconstruction targets per frame.
    pub fn losses(
        &self,
        inputs: &Inputs,
        noisy: Tensor<3>,
        t: Tensor<1>,
        noise: Tensor<3>,
        target_images: Option<Tensor<4>>,
        target_low_dim: Option<Tensor<2>>,
    ) -> Losses {
        let b = noisy.dims()[0];
        let cond = self.encode(inputs, b);
        let out = self.denoise(noisy, t, cond.clone());
        let diffusion = (out.eps - noise).square().mean();
        let mut total = diffusion.clone();
        let (mut recon_image, mut recon_low_dim) = (None, None);
        if let Some(dec) = &self.decoder {
            let Reconstruction { image, low_dim } = dec.forward(out.intersection, cond);
            let alpha = self.shape.decoder.alpha;
            if let (Some(r), Some(t)) = (image, target_images) {
                let l = (r - t).square().mean();
                total = total + l.clone() * alpha;
                recon_image = Some(l);
            }
            if let (Some(r), Some(t)) = (low_dim, target_low_dim) {
                let l = (r - t).square().mean();
                total = total + l.clone() * alpha;
                recon_low_dim = Some(l);
            }
        }
        Losses {
            total,
            diffusion,
            recon_image,
            recon_low_dim,
        }
    }

    /// Reconstructed frames for a batch (validation figures).
    pub fn reconstruct(
        &self,
        inputs: &Inputs,
        noisy: Tensor<3>,
        t: Tensor<1>,
    ) -> Option<Reconstruction> {
        let b = noisy.dims()[0];
        let cond = self.encode(inputs, b);
        let out = self.denoise(noisy, t, cond.clone());
        self.decoder
            .as_ref()
            .map(|d| d.forward(out.intersection, cond))
    }
}
