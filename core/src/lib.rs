//! `crossway-core`: a `no_std`, allocation-free inference core for Diffusion Policy and
//! Crossway Diffusion policies on microcontrollers.
//!
//! - [`unet`]: the conditional 1-D U-Net of the reference, as one graph over a kernel set;
//!   [`unet_int8`] runs it in int8.
//! - [`encoder`]: the observation encoder (plain conv trunk or ResNet-18, spatial softmax).
//! - [`policy`]: observation to actions, the whole loop a controller runs, for f32 and int8
//!   model files alike.
//! - [`nn`]: stateless f32 kernels (conv, transposed conv, GroupNorm + Mish, linear).
//! - [`schedule`], [`sampler`]: `squaredcos_cap_v2`, DDPM and DDIM with diffusers semantics.
//! - [`model_file`]: the model file, parsed and read in place (weights stay in flash).
//! - [`params`]: the single definition of parameter names, shapes and order.
//! - [`quant`]: TFLite Micro / CMSIS-NN fixed-point arithmetic for the int8 kernels in [`nn`].
//! - [`profile`]: per-operation hooks of the int8 graphs (the firmware's instruction counts).
//! - [`observation`]: what the low-dim observation values are (agent position, keypoints).
//! - [`rng`], [`normalizer`], [`config`], [`error`].
//!
//! ```
//! use crossway_core::config::{PolicyConfig, ScheduleConfig, UnetConfig};
//! use crossway_core::model_file::{self, Model, TensorData};
//! use crossway_core::params::for_each_tensor;
//! use crossway_core::policy::{PolicyUnet, Scratch};
//! use crossway_core::rng::GaussianRng;
//! use crossway_core::sampler::{SamplerConfig, Sampling};
//! use crossway_core::schedule::SchedulerKind;
//!
//! let cfg = UnetConfig {
//!     action_dim: 2, horizon: 8, down_dims: heapless::Vec::from_slice(&[8, 16]).unwrap(),
//!     kernel_size: 3, n_groups: 4, step_embed_dim: 8, global_cond_dim: 4, film_scale: true,
//! };
//! // Small deterministic weights, in the order the format defines.
//! let mut names = Vec::new();
//! let mut shapes = Vec::new();
//! for_each_tensor(&cfg, &mut |name, shape| {
//!     names.push(name.to_string());
//!     shapes.push(shape.dims().to_vec());
//!     Ok::<(), ()>(())
//! }).unwrap();
//! let datas: Vec<Vec<f32>> = shapes.iter().enumerate().map(|(i, s)| {
//!     let n: u32 = s.iter().product();
//!     (0..n).map(|j| ((i as u32 * 7 + j) % 13) as f32 * 0.01 - 0.06).collect()
//! }).collect();
//! let tensors: Vec<TensorData> = (0..names.len()).map(|i| TensorData {
//!     name: &names[i], shape: &shapes[i], data: &datas[i],
//! }).collect();
//! let (sched, policy) = (ScheduleConfig::default(), PolicyConfig::default());
//! let mut file = vec![0u8; model_file::encoded_len(&cfg, &sched, &policy, &tensors).unwrap()];
//! model_file::write(&cfg, &sched, &policy, &tensors, &mut file).unwrap();
//!
//! // On the device: parse in place, then sample with caller-provided scratch (the U-Net is
//! // f32 or int8, as the file says; an int8 one asks for i8 and i32 elements too).
//! let model = Model::parse(&file).unwrap();
//! let unet = PolicyUnet::new(&model).unwrap();
//! let need = unet.sample_scratch_len();
//! let (mut f, mut q, mut w) = (vec![0.0; need.f32], vec![0i8; need.i8], vec![0i32; need.i32]);
//! let mut actions = [0.0f32; 16];
//! let run = Sampling {
//!     schedule: &model.schedule().unwrap(),
//!     config: SamplerConfig { kind: SchedulerKind::Ddim, steps: 10 },
//!     noise: &mut GaussianRng::new(7),
//!     observer: &mut (),
//! };
//! let scratch = Scratch { f32: &mut f, i8: &mut q, i32: &mut w };
//! unet.sample(run, &[0.1, 0.2, 0.3, 0.4], &mut actions, scratch).unwrap();
//! assert!(actions.iter().all(|a| a.is_finite()));
//! ```
#![no_std]
// Safe code throughout, but for `nn::int8::dsp`'s Arm instructions (docs/int8-kernels.md).
#![deny(unsafe_code)]
// Every public item says what it is; CI builds with -D warnings.
#![warn(missing_docs)]

#[cfg(test)]
extern crate std;

pub mod config;
pub mod crc;
mod cursor;
pub mod encoder;
pub mod encoder_int8;
pub mod error;
pub mod model_file;
pub mod nn;
pub mod normalizer;
pub mod observation;
pub mod params;
pub mod policy;
pub mod profile;
pub mod quant;
pub mod rng;
pub mod sampler;
pub mod schedule;
pub mod scratch;
pub mod unet;
pub mod unet_int8;

pub use error::Error;
