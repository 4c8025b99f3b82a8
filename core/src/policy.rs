//! The whole policy as a controller runs it: observation -> encoder -> condition -> denoising
//! loop -> unnormalized actions, with all memory in one caller-provided scratch slice.

use crate::encoder::Encoder;
use crate::error::{check_len as check, check_scratch, Error};
use crate::model_file::Model;
use crate::normalizer::Normalizer;
use crate::rng::NoiseSource;
use crate::sampler::{sample, sampler_scratch_len, Denoiser, Observer, SamplerConfig};
use crate::schedule::Schedule;
use crate::unet::Unet;
use crate::unet_int8::{Int8Buffers, Int8Unet};

/// `n_obs_steps` observation frames, oldest first.
#[derive(Clone, Copy, Debug)]
pub struct Observation<'o> {
    /// `u8` HWC frames back to back (empty for a policy without an image encoder).
    pub frames: &'o [u8],
    /// Raw low-dim states back to back (`n_obs * low_dim` values).
    pub low_dim: &'o [f32],
}

/// An f32 policy over a parsed model file with an encoder.
#[derive(Clone, Debug)]
pub struct Policy<'a> {
    encoder: Encoder<'a>,
    unet: Unet<'a>,
    schedule: Schedule,
    action_normalizer: Normalizer<'a>,
    n_obs: usize,
}

impl<'a> Policy<'a> {
    /// The policy of `model`; an error if the model has no observation encoder.
    pub fn new(model: &Model<'a>) -> Result<Self, Error> {
        let encoder = model.encoder()?.ok_or(Error::NoEncoder)?;
        Ok(Policy {
            encoder,
            unet: model.unet()?,
            schedule: model.schedule()?,
            action_normalizer: model.action_normalizer(),
            n_obs: model.header().policy.n_obs_steps as usize,
        })
    }

    pub fn encoder(&self) -> &Encoder<'a> {
        &self.encoder
    }
    pub fn unet(&self) -> &Unet<'a> {
        &self.unet
    }
    pub fn schedule(&self) -> &Schedule {
        &self.schedule
    }

    /// Bytes of one frame (0 without an image encoder).
    pub fn frame_len(&self) -> usize {
        self.encoder.config().image.as_ref().map_or(0, |i| {
            let s = i.frame_size as usize;
            3 * s * s
        })
    }

    /// Number of observation frames.
    pub fn n_obs(&self) -> usize {
        self.n_obs
    }

    /// Length of the U-Net condition.
    pub fn cond_len(&self) -> usize {
        self.unet.config().global_cond_dim as usize
    }

    /// f32 elements of scratch for [`Policy::act`]: the condition, the sampler's buffers and
    /// the larger of the encoder's and the U-Net's working memory (they never overlap in time).
    pub fn scratch_len(&self) -> usize {
        self.cond_len()
            + sampler_scratch_len(self.unet.config().action_len())
            + self.encoder.scratch_len().max(self.unet.scratch_len())
    }

    /// Encodes the observation into the U-Net condition `cond`, frame-major.
    pub fn encode(
        &self,
        obs: &Observation<'_>,
        cond: &mut [f32],
        scratch: &mut [f32],
    ) -> Result<(), Error> {
        let (fl, dl) = (self.frame_len(), self.encoder.config().low_dim as usize);
        let n = self.n_obs;
        check("observation frames", obs.frames.len(), n * fl)?;
        check("observation low-dim states", obs.low_dim.len(), n * dl)?;
        check("condition", cond.len(), self.cond_len())?;
        let ff = self.encoder.config().frame_features();
        for i in 0..n {
            self.encoder.encode_frame(
                &obs.frames[i * fl..(i + 1) * fl],
                &obs.low_dim[i * dl..(i + 1) * dl],
                None,
                &mut cond[i * ff..(i + 1) * ff],
                scratch,
            )?;
        }
        Ok(())
    }

    /// Predicts an action sequence `(horizon, action_dim)` in the dataset's units.
    pub fn act<N: NoiseSource + ?Sized, O: Observer + ?Sized>(
        &self,
        obs: &Observation<'_>,
        sampler: SamplerConfig,
        noise: &mut N,
        observer: &mut O,
        actions: &mut [f32],
        scratch: &mut [f32],
    ) -> Result<(), Error> {
        check_scratch(scratch.len(), self.scratch_len())?;
        let (cond, rest) = scratch.split_at_mut(self.cond_len());
        let (samp, net) = rest.split_at_mut(sampler_scratch_len(self.unet.config().action_len()));
        self.encode(obs, cond, net)?;
        self.denoise(
            &self.unet, sampler, cond, noise, observer, actions, samp, net,
        )
    }

    /// The sampler over `denoiser`, then the actions unnormalized.
    #[allow(clippy::too_many_arguments)]
    fn denoise<D: Denoiser + ?Sized, N: NoiseSource + ?Sized, O: Observer + ?Sized>(
        &self,
        denoiser: &D,
        sampler: SamplerConfig,
        cond: &[f32],
        noise: &mut N,
        observer: &mut O,
        actions: &mut [f32],
        samp: &mut [f32],
        net: &mut D::Scratch,
    ) -> Result<(), Error> {
        sample(
            denoiser,
            &self.schedule,
            sampler,
            cond,
            noise,
            observer,
            actions,
            samp,
            net,
        )?;
        self.action_normalizer.unnormalize(actions);
        Ok(())
    }
}

/// The policy of an int8 model: the f32 encoder, then the int8 U-Net
/// ([`crate::unet_int8`]) in the denoising loop.
#[derive(Clone, Debug)]
pub struct Int8Policy<'a> {
    f32_parts: Policy<'a>,
    unet: Int8Unet<'a>,
}

/// Scratch of [`Int8Policy::act`], by element type.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Int8PolicyScratchLen {
    /// f32: the condition, the sampler, the encoder (or the U-Net's f32 staging).
    pub f32: usize,
    /// The U-Net's int8 activations and quantized condition.
    pub i8: usize,
    /// The U-Net's int32 accumulators.
    pub i32: usize,
}

impl Int8PolicyScratchLen {
    pub fn bytes(&self) -> usize {
        4 * self.f32 + self.i8 + 4 * self.i32
    }
}

impl<'a> Int8Policy<'a> {
    /// The policy of an int8 model file (an error for an f32 one or one without an encoder).
    pub fn new(model: &Model<'a>) -> Result<Self, Error> {
        let encoder = model.encoder()?.ok_or(Error::NoEncoder)?;
        let unet = model.int8_unet()?;
        // The f32 parts share Policy's code; its U-Net slot is never run.
        let f32_parts = Policy {
            encoder,
            unet: Unet::empty(unet.config().clone()),
            schedule: model.schedule()?,
            action_normalizer: model.action_normalizer(),
            n_obs: model.header().policy.n_obs_steps as usize,
        };
        Ok(Int8Policy { f32_parts, unet })
    }

    pub fn encoder(&self) -> &Encoder<'a> {
        &self.f32_parts.encoder
    }
    pub fn unet(&self) -> &Int8Unet<'a> {
        &self.unet
    }
    pub fn n_obs(&self) -> usize {
        self.f32_parts.n_obs
    }
    pub fn frame_len(&self) -> usize {
        self.f32_parts.frame_len()
    }
    pub fn cond_len(&self) -> usize {
        self.f32_parts.cond_len()
    }

    /// Elements of scratch [`Int8Policy::act`] needs, by type.
    pub fn scratch_len(&self) -> Int8PolicyScratchLen {
        let u = self.unet.scratch_len();
        let cfg = self.unet.config();
        Int8PolicyScratchLen {
            f32: self.cond_len()
                + sampler_scratch_len(cfg.action_len())
                + self.f32_parts.encoder.scratch_len().max(u.real),
            i8: u.act + u.cond,
            i32: u.acc,
        }
    }

    /// Predicts an action sequence `(horizon, action_dim)` in the dataset's units.
    #[allow(clippy::too_many_arguments)]
    pub fn act<N: NoiseSource + ?Sized, O: Observer + ?Sized>(
        &self,
        obs: &Observation<'_>,
        sampler: SamplerConfig,
        noise: &mut N,
        observer: &mut O,
        actions: &mut [f32],
        f32_scratch: &mut [f32],
        i8_scratch: &mut [i8],
        i32_scratch: &mut [i32],
    ) -> Result<(), Error> {
        let need = self.scratch_len();
        check_scratch(f32_scratch.len(), need.f32)?;
        check_scratch(i8_scratch.len(), need.i8)?;
        check_scratch(i32_scratch.len(), need.i32)?;
        let p = &self.f32_parts;
        let (cond, rest) = f32_scratch.split_at_mut(p.cond_len());
        let (samp, net) = rest.split_at_mut(sampler_scratch_len(self.unet.config().action_len()));
        p.encode(obs, cond, net)?;
        let u = self.unet.scratch_len();
        let (act, cond8) = i8_scratch.split_at_mut(u.act);
        let mut buffers = Int8Buffers {
            act,
            acc: i32_scratch,
            real: &mut net[..u.real],
            cond: cond8,
        };
        p.denoise(
            &self.unet.denoiser(),
            sampler,
            cond,
            noise,
            observer,
            actions,
            samp,
            &mut buffers,
        )
    }
}
