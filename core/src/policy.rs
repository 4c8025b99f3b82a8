//! The whole policy as a controller runs it: observation -> encoder -> condition -> denoising
//! loop -> unnormalized actions, with all memory in caller-provided scratch.
//!
//! One [`Policy`] serves every model file: its encoder and its U-Net are each f32 or int8, as
//! the file's header says ([`PolicyEncoder`], [`PolicyUnet`]), and callers never match on the
//! format. Scratch is described once ([`ScratchLen`]: f32, i8 and i32 elements) and passed as
//! one [`Scratch`]; an f32 model needs no i8 or i32 elements, so empty slices do.

use crate::config::{EncoderConfig, UnetConfig};
use crate::encoder::Encoder;
use crate::encoder_int8::Int8Encoder;
use crate::error::{check_len as check, Error};
use crate::model_file::Model;
use crate::normalizer::Normalizer;
use crate::profile::Profiler;
use crate::quant::WeightFormat;
use crate::rng::NoiseSource;
use crate::sampler::{sample, sampler_scratch_len, Observer, SamplerConfig, Sampling};
use crate::schedule::Schedule;
use crate::unet::Unet;
use crate::unet_int8::Int8Unet;

/// `n_obs_steps` observation frames, oldest first.
#[derive(Clone, Copy, Debug)]
pub struct Observation<'o> {
    /// `u8` HWC frames back to back (empty for a policy without an image encoder).
    pub frames: &'o [u8],
    /// Raw low-dim states back to back (`n_obs * low_dim` values).
    pub low_dim: &'o [f32],
}

pub use crate::scratch::{Scratch, ScratchLen};

/// A policy's observation encoder, in the format its model file stores.
#[derive(Clone, Debug)]
pub enum PolicyEncoder<'a> {
    /// f32 weights ([`crate::encoder`]).
    F32(Encoder<'a>),
    /// int8 weights ([`crate::encoder_int8`]).
    Int8(Int8Encoder<'a>),
}

impl PolicyEncoder<'_> {
    /// The encoder's configuration.
    pub fn config(&self) -> &EncoderConfig {
        match self {
            PolicyEncoder::F32(e) => e.config(),
            PolicyEncoder::Int8(e) => e.config(),
        }
    }

    /// The weights' number format.
    pub fn format(&self) -> WeightFormat {
        match self {
            PolicyEncoder::F32(_) => WeightFormat::F32,
            PolicyEncoder::Int8(_) => WeightFormat::Int8,
        }
    }

    /// Scratch of one [`PolicyEncoder::encode_frame`].
    pub fn scratch_len(&self) -> ScratchLen {
        match self {
            PolicyEncoder::F32(e) => ScratchLen {
                f32: e.scratch_len(),
                ..ScratchLen::default()
            },
            PolicyEncoder::Int8(e) => e.scratch_len(),
        }
    }

    /// Encodes one frame (centre crop) into `out`, reporting each int8 operation to `prof`
    /// (the f32 encoder reports nothing).
    pub fn encode_frame(
        &self,
        frame: &[u8],
        low_dim: &[f32],
        out: &mut [f32],
        s: Scratch<'_>,
        prof: &mut dyn Profiler,
    ) -> Result<(), Error> {
        match self {
            PolicyEncoder::F32(e) => e.encode_frame(frame, low_dim, None, out, s.f32),
            PolicyEncoder::Int8(e) => e.encode_frame_profiled(frame, low_dim, None, out, s, prof),
        }
    }
}

/// A policy's U-Net, in the format its model file stores.
#[derive(Clone, Debug)]
pub enum PolicyUnet<'a> {
    /// f32 weights ([`crate::unet`]).
    F32(Unet<'a>),
    /// int8 weights ([`crate::unet_int8`]).
    Int8(Int8Unet<'a>),
}

impl<'a> PolicyUnet<'a> {
    /// The U-Net of `model`, in the format its header records (a model without an encoder has
    /// one too: it denoises a given condition).
    pub fn new(model: &Model<'a>) -> Result<Self, Error> {
        Ok(match model.header().unet_weights {
            WeightFormat::F32 => PolicyUnet::F32(model.unet()?),
            WeightFormat::Int8 => PolicyUnet::Int8(model.int8_unet()?),
        })
    }

    /// The U-Net's configuration.
    pub fn config(&self) -> &UnetConfig {
        match self {
            PolicyUnet::F32(u) => u.config(),
            PolicyUnet::Int8(u) => u.config(),
        }
    }

    /// The weights' number format.
    pub fn format(&self) -> WeightFormat {
        match self {
            PolicyUnet::F32(_) => WeightFormat::F32,
            PolicyUnet::Int8(_) => WeightFormat::Int8,
        }
    }

    /// Scratch of one forward pass.
    pub fn scratch_len(&self) -> ScratchLen {
        match self {
            PolicyUnet::F32(u) => ScratchLen {
                f32: u.scratch_len(),
                ..ScratchLen::default()
            },
            PolicyUnet::Int8(u) => u.scratch_len(),
        }
    }

    /// Scratch of [`PolicyUnet::sample`]: the sampler's buffers, then one forward pass's.
    pub fn sample_scratch_len(&self) -> ScratchLen {
        let f = self.scratch_len();
        ScratchLen {
            f32: sampler_scratch_len(self.config().action_len()) + f.f32,
            ..f
        }
    }

    /// The denoising loop on condition `cond`: `actions` (normalized units) from the noise
    /// of `run.noise`, each step reported to `run.observer`.
    pub fn sample<N: NoiseSource + ?Sized, O: Observer + ?Sized>(
        &self,
        run: Sampling<'_, N, O>,
        cond: &[f32],
        actions: &mut [f32],
        s: Scratch<'_>,
    ) -> Result<(), Error> {
        s.check(self.sample_scratch_len())?;
        let (samp, net) = s
            .f32
            .split_at_mut(sampler_scratch_len(self.config().action_len()));
        let mut work = Scratch {
            f32: net,
            i8: s.i8,
            i32: s.i32,
        };
        match self {
            PolicyUnet::F32(u) => sample(u, run, cond, actions, samp, work.f32),
            PolicyUnet::Int8(u) => sample(&u.denoiser(), run, cond, actions, samp, &mut work),
        }
    }
}

/// Where [`Policy::profile`] reports the operations of each network.
pub struct Profilers<'p> {
    /// The observation encoder's.
    pub encoder: &'p mut dyn Profiler,
    /// The U-Net's.
    pub unet: &'p mut dyn Profiler,
}

/// The policy of a model file with an observation encoder, f32 or int8 part by part.
#[derive(Clone, Debug)]
pub struct Policy<'a> {
    encoder: PolicyEncoder<'a>,
    unet: PolicyUnet<'a>,
    schedule: Schedule,
    action_normalizer: Normalizer<'a>,
    n_obs: usize,
}

impl<'a> Policy<'a> {
    /// The policy of `model`, each part in the format the header records; an error if the
    /// model has no observation encoder.
    pub fn new(model: &Model<'a>) -> Result<Self, Error> {
        let header = model.header();
        let encoder = match header.encoder_weights {
            WeightFormat::F32 => PolicyEncoder::F32(model.encoder()?.ok_or(Error::NoEncoder)?),
            WeightFormat::Int8 => {
                PolicyEncoder::Int8(model.int8_encoder()?.ok_or(Error::NoEncoder)?)
            }
        };
        Ok(Policy {
            encoder,
            unet: PolicyUnet::new(model)?,
            schedule: model.schedule()?,
            action_normalizer: model.action_normalizer(),
            n_obs: header.policy.n_obs_steps as usize,
        })
    }

    /// The observation encoder.
    pub fn encoder(&self) -> &PolicyEncoder<'a> {
        &self.encoder
    }
    /// The U-Net.
    pub fn unet(&self) -> &PolicyUnet<'a> {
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

    /// f32 elements at the head of the scratch that [`Policy::act`] keeps across the loop:
    /// the condition, then the sampler's buffers.
    pub fn head_len(&self) -> usize {
        self.cond_len() + sampler_scratch_len(self.unet.config().action_len())
    }

    /// Scratch of [`Policy::act`]: the head ([`Policy::head_len`]), then the larger of the
    /// encoder's and the U-Net's working memory (they never run at once).
    pub fn scratch_len(&self) -> ScratchLen {
        let work = self.encoder.scratch_len().max(self.unet.scratch_len());
        ScratchLen {
            f32: self.head_len() + work.f32,
            ..work
        }
    }

    /// Encodes the observation into the U-Net condition `cond`, frame-major.
    pub fn encode(
        &self,
        obs: &Observation<'_>,
        cond: &mut [f32],
        s: Scratch<'_>,
    ) -> Result<(), Error> {
        self.encode_profiled(obs, cond, s, &mut ())
    }

    /// [`Policy::encode`], reporting each int8 operation to `prof` (an f32 encoder reports
    /// nothing).
    pub fn encode_profiled(
        &self,
        obs: &Observation<'_>,
        cond: &mut [f32],
        mut s: Scratch<'_>,
        prof: &mut dyn Profiler,
    ) -> Result<(), Error> {
        let (fl, dl) = (self.frame_len(), self.encoder.config().low_dim as usize);
        let n = self.n_obs;
        check("observation frames", obs.frames.len(), n * fl)?;
        check("observation low-dim states", obs.low_dim.len(), n * dl)?;
        check("condition", cond.len(), self.cond_len())?;
        s.check(self.encoder.scratch_len())?;
        let ff = self.encoder.config().frame_features();
        for i in 0..n {
            self.encoder.encode_frame(
                &obs.frames[i * fl..(i + 1) * fl],
                &obs.low_dim[i * dl..(i + 1) * dl],
                &mut cond[i * ff..(i + 1) * ff],
                s.reborrow(),
                prof,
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
        s: Scratch<'_>,
    ) -> Result<(), Error> {
        s.check(self.scratch_len())?;
        let (cond, rest) = s.f32.split_at_mut(self.cond_len());
        let mut rest = Scratch {
            f32: rest,
            i8: s.i8,
            i32: s.i32,
        };
        // The encoder's memory starts after the sampler's, which the loop keeps.
        let (_, enc) = rest
            .f32
            .split_at_mut(sampler_scratch_len(self.unet.config().action_len()));
        self.encode(
            obs,
            cond,
            Scratch {
                f32: enc,
                i8: &mut *rest.i8,
                i32: &mut *rest.i32,
            },
        )?;
        let run = Sampling {
            schedule: &self.schedule,
            config: sampler,
            noise,
            observer,
        };
        self.unet.sample(run, cond, actions, rest.reborrow())?;
        self.action_normalizer.unnormalize(actions);
        Ok(())
    }

    /// One U-Net forward of `sample` at `timestep` on the condition of `obs`, the encoder's
    /// operations reported to `profilers.encoder` and the U-Net's to `profilers.unet` (int8
    /// parts report, f32 ones do not); the predicted noise goes to `eps`. For measurements
    /// (the firmware's per-op report).
    pub fn profile(
        &self,
        obs: &Observation<'_>,
        (sample, timestep): (&[f32], u32),
        eps: &mut [f32],
        profilers: Profilers<'_>,
        s: Scratch<'_>,
    ) -> Result<(), Error> {
        let Profilers {
            encoder: encoder_prof,
            unet: unet_prof,
        } = profilers;
        s.check(self.scratch_len())?;
        let (cond, net) = s.f32.split_at_mut(self.cond_len());
        let mut work = Scratch {
            f32: net,
            i8: s.i8,
            i32: s.i32,
        };
        self.encode_profiled(obs, cond, work.reborrow(), encoder_prof)?;
        match &self.unet {
            PolicyUnet::F32(u) => u.forward(sample, timestep, cond, eps, work.f32),
            PolicyUnet::Int8(u) => u.forward_profiled(sample, timestep, cond, eps, work, unet_prof),
        }
    }
}
