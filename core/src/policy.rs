//! The whole policy as a controller runs it: observation -> encoder -> condition -> denoising
//! loop -> unnormalized actions, with all memory in one caller-provided scratch slice.

use crate::config::EncoderConfig;
use crate::encoder::Encoder;
use crate::encoder_int8::Int8Encoder;
use crate::error::{check_len as check, check_scratch, Error};
use crate::model_file::Model;
use crate::normalizer::Normalizer;
use crate::profile::Profiler;
use crate::quant::WeightFormat;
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

    /// The f32 observation encoder.
    pub fn encoder(&self) -> &Encoder<'a> {
        &self.encoder
    }
    /// The f32 U-Net.
    pub fn unet(&self) -> &Unet<'a> {
        &self.unet
    }
    /// The training noise schedule the sampler steps through.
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

/// The encoder of an int8 model: int8, or f32 when only the U-Net was quantized.
#[derive(Clone, Debug)]
pub enum Int8PolicyEncoder<'a> {
    /// The f32 encoder of a model whose encoder was not quantized.
    F32(Encoder<'a>),
    /// The int8 encoder ([`crate::encoder_int8`]).
    Int8(Int8Encoder<'a>),
}

impl Int8PolicyEncoder<'_> {
    /// The encoder's configuration.
    pub fn config(&self) -> &EncoderConfig {
        match self {
            Int8PolicyEncoder::F32(e) => e.config(),
            Int8PolicyEncoder::Int8(e) => e.config(),
        }
    }
}

/// The policy of an int8 model: the encoder (int8, or f32), then the int8 U-Net
/// ([`crate::unet_int8`]) in the denoising loop.
#[derive(Clone, Debug)]
pub struct Int8Policy<'a> {
    encoder: Int8PolicyEncoder<'a>,
    /// Policy's schedule, normalizer and loop; its f32 encoder and U-Net slots are not run
    /// when the encoder is int8.
    f32_parts: Policy<'a>,
    unet: Int8Unet<'a>,
}

/// Scratch of [`Int8Policy::act`], by element type.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Int8PolicyScratchLen {
    /// f32: the condition, the sampler, the encoder's f32 buffers, the U-Net's condition buffers.
    pub f32: usize,
    /// int8 activations of the encoder or the U-Net (they never run at once).
    pub i8: usize,
    /// int32 accumulators.
    pub i32: usize,
}

impl Int8PolicyScratchLen {
    /// Bytes of the three buffers together.
    pub fn bytes(&self) -> usize {
        4 * self.f32 + self.i8 + 4 * self.i32
    }
}

impl<'a> Int8Policy<'a> {
    /// The policy of an int8 model file (an error for an f32 one or one without an encoder).
    pub fn new(model: &Model<'a>) -> Result<Self, Error> {
        let unet = model.int8_unet()?;
        let header = model.header();
        let cfg = header.encoder.clone().ok_or(Error::NoEncoder)?;
        let encoder = match header.encoder_weights {
            WeightFormat::F32 => Int8PolicyEncoder::F32(model.encoder()?.ok_or(Error::NoEncoder)?),
            WeightFormat::Int8 => {
                Int8PolicyEncoder::Int8(model.int8_encoder()?.ok_or(Error::NoEncoder)?)
            }
        };
        let f32_parts = Policy {
            encoder: match &encoder {
                Int8PolicyEncoder::F32(e) => e.clone(),
                Int8PolicyEncoder::Int8(_) => Encoder::empty(cfg),
            },
            unet: Unet::empty(unet.config().clone()),
            schedule: model.schedule()?,
            action_normalizer: model.action_normalizer(),
            n_obs: header.policy.n_obs_steps as usize,
        };
        Ok(Int8Policy {
            encoder,
            f32_parts,
            unet,
        })
    }

    /// The observation encoder, int8 or f32.
    pub fn encoder(&self) -> &Int8PolicyEncoder<'a> {
        &self.encoder
    }
    /// The encoder's configuration.
    pub fn encoder_config(&self) -> &EncoderConfig {
        self.f32_parts.encoder.config()
    }
    /// The int8 U-Net.
    pub fn unet(&self) -> &Int8Unet<'a> {
        &self.unet
    }
    /// Number of observation frames.
    pub fn n_obs(&self) -> usize {
        self.f32_parts.n_obs
    }
    /// Bytes of one frame (0 without an image encoder).
    pub fn frame_len(&self) -> usize {
        self.f32_parts.frame_len()
    }
    /// Length of the U-Net condition.
    pub fn cond_len(&self) -> usize {
        self.f32_parts.cond_len()
    }

    /// Elements of scratch [`Int8Policy::act`] needs, by type.
    pub fn scratch_len(&self) -> Int8PolicyScratchLen {
        let u = self.unet.scratch_len();
        let cfg = self.unet.config();
        let head = self.cond_len() + sampler_scratch_len(cfg.action_len());
        match &self.encoder {
            Int8PolicyEncoder::F32(e) => Int8PolicyScratchLen {
                f32: head + e.scratch_len().max(u.real),
                i8: u.act + u.cond,
                i32: u.acc,
            },
            Int8PolicyEncoder::Int8(e) => {
                let en = e.scratch_len();
                Int8PolicyScratchLen {
                    f32: head + en.coords.max(u.real),
                    i8: en.act.max(u.act + u.cond),
                    i32: en.acc.max(u.acc),
                }
            }
        }
    }

    /// Encodes the observation into the U-Net condition `cond`, frame-major.
    pub fn encode(
        &self,
        obs: &Observation<'_>,
        cond: &mut [f32],
        f32_scratch: &mut [f32],
        i8_scratch: &mut [i8],
        i32_scratch: &mut [i32],
    ) -> Result<(), Error> {
        self.encode_profiled(obs, cond, f32_scratch, i8_scratch, i32_scratch, &mut ())
    }

    /// [`Int8Policy::encode`], reporting each int8 operation to `prof` (an f32 encoder reports
    /// nothing).
    pub fn encode_profiled(
        &self,
        obs: &Observation<'_>,
        cond: &mut [f32],
        f32_scratch: &mut [f32],
        i8_scratch: &mut [i8],
        i32_scratch: &mut [i32],
        prof: &mut dyn Profiler,
    ) -> Result<(), Error> {
        let enc = match &self.encoder {
            Int8PolicyEncoder::F32(_) => return self.f32_parts.encode(obs, cond, f32_scratch),
            Int8PolicyEncoder::Int8(e) => e,
        };
        let (fl, dl) = (self.frame_len(), enc.config().low_dim as usize);
        let n = self.n_obs();
        check("observation frames", obs.frames.len(), n * fl)?;
        check("observation low-dim states", obs.low_dim.len(), n * dl)?;
        check("condition", cond.len(), self.cond_len())?;
        let ff = enc.config().frame_features();
        for i in 0..n {
            enc.encode_frame_profiled(
                &obs.frames[i * fl..(i + 1) * fl],
                &obs.low_dim[i * dl..(i + 1) * dl],
                None,
                &mut cond[i * ff..(i + 1) * ff],
                i8_scratch,
                i32_scratch,
                f32_scratch,
                prof,
            )?;
        }
        Ok(())
    }

    /// One U-Net forward of `sample` at `timestep` on the condition of `obs`, the encoder's
    /// operations reported to `encoder_prof` and the U-Net's to `unet_prof`; the predicted
    /// noise goes to `eps`. For measurements (the firmware's per-op report).
    #[allow(clippy::too_many_arguments)]
    pub fn profile(
        &self,
        obs: &Observation<'_>,
        sample: &[f32],
        timestep: u32,
        eps: &mut [f32],
        encoder_prof: &mut dyn Profiler,
        unet_prof: &mut dyn Profiler,
        f32_scratch: &mut [f32],
        i8_scratch: &mut [i8],
        i32_scratch: &mut [i32],
    ) -> Result<(), Error> {
        let need = self.scratch_len();
        check_scratch(f32_scratch.len(), need.f32)?;
        check_scratch(i8_scratch.len(), need.i8)?;
        check_scratch(i32_scratch.len(), need.i32)?;
        let (cond, net) = f32_scratch.split_at_mut(self.cond_len());
        self.encode_profiled(obs, cond, net, i8_scratch, i32_scratch, encoder_prof)?;
        let u = self.unet.scratch_len();
        let (act, rest8) = i8_scratch.split_at_mut(u.act);
        let buffers = Int8Buffers {
            act,
            acc: i32_scratch,
            real: &mut net[..u.real],
            cond: &mut rest8[..u.cond],
        };
        self.unet
            .forward_profiled(sample, timestep, cond, eps, buffers, unet_prof)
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
        self.encode(obs, cond, net, i8_scratch, i32_scratch)?;
        let u = self.unet.scratch_len();
        let (act, rest8) = i8_scratch.split_at_mut(u.act);
        let mut buffers = Int8Buffers {
            act,
            acc: i32_scratch,
            real: &mut net[..u.real],
            cond: &mut rest8[..u.cond],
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
