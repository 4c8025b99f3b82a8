//! One training step on two backends from the same start: the seeded parameters (drawn on the
//! CPU for every backend), one host batch and one draw of noise and timesteps. The losses and
//! every parameter's gradient are read back and compared, relative to each tensor's own scale
//! (at least [`SCALE_FLOOR`] of the model's largest gradient).
//! `crossway bench --train --check-step` and the wgpu tests use it (docs/gpu.md).

use anyhow::{ensure, Result};
use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};

use super::{alphas_cumprod, to_device, HostNoise};
use crate::model::{Crossway, ModelShape};
use crossway_datasets::HostBatch;
use crossway_host_common::rng::SplitRng;

/// What one step starts from, on the host.
pub struct StepInputs {
    pub batch: HostBatch,
    pub noise: HostNoise,
    /// Side of the frames in `batch.target_images` (resized to the decoder's on the device).
    pub frame: usize,
}

impl StepInputs {
    /// A batch of `batch` samples of `shape`'s sizes, every value drawn from `seed`: images and
    /// targets in `[-1, 1]` (targets `frame` pixels a side), states and actions normal.
    pub fn synthetic(shape: &ModelShape, batch: usize, frame: usize, seed: u64) -> Self {
        let mut rng = SplitRng::new(seed);
        let n = batch * shape.n_obs;
        let crop = shape
            .encoder
            .image
            .as_ref()
            .map_or(0, |i| i.crop_size as usize);
        let low = shape.encoder.low_dim as usize;
        let (t, a) = (shape.unet.horizon as usize, shape.unet.action_dim as usize);
        let uniform = |rng: &mut SplitRng, len: usize| -> Vec<f32> {
            (0..len).map(|_| rng.uniform() as f32 * 2.0 - 1.0).collect()
        };
        let images = uniform(&mut rng, n * 3 * crop * crop);
        let target_images = if crop > 0 && shape.decoder.targets().is_some() {
            uniform(&mut rng, n * 3 * frame * frame)
        } else {
            Vec::new()
        };
        let mut normal = |len: usize| -> Vec<f32> { (0..len).map(|_| rng.gaussian()).collect() };
        let low_dim = normal(n * low);
        let target_low_dim = normal(n * low);
        let actions = normal(batch * t * a);
        let noise = HostNoise::draw(
            &mut rng,
            &actions,
            [batch, t, a],
            &alphas_cumprod(super::TRAIN_TIMESTEPS),
        );
        StepInputs {
            batch: HostBatch {
                batch,
                images,
                low_dim,
                actions,
                target_images,
                target_low_dim,
            },
            noise,
            frame,
        }
    }
}

/// A step's losses and every parameter's values and gradient, in the module's order.
pub struct StepResult {
    /// Total, diffusion, image and low-dim reconstruction (absent without that decoder).
    pub losses: [Option<f32>; 4],
    pub values: Vec<Vec<f32>>,
    pub gradients: Vec<Option<Vec<f32>>>,
}

const LOSS_NAMES: [&str; 4] = [
    "total",
    "diffusion",
    "image reconstruction",
    "low-dim reconstruction",
];

struct Collect<'a> {
    grads: &'a GradientsParams,
    values: Vec<Vec<f32>>,
    gradients: Vec<Option<Vec<f32>>>,
    /// The first tensor that could not be read back, and why.
    failed: Option<String>,
}

impl Collect<'_> {
    fn host<const D: usize>(&mut self, t: Tensor<D>, what: &str) -> Vec<f32> {
        let n = self.values.len();
        t.try_into_vec_as::<f32>().unwrap_or_else(|e| {
            self.failed
                .get_or_insert_with(|| format!("reading the {what} of parameter {n}: {e:?}"));
            Vec::new()
        })
    }
}

impl ModuleVisitor for Collect<'_> {
    fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
        let grad = self
            .grads
            .get::<D>(p.id)
            .map(|g| self.host(g.inner(), "gradient"));
        let value = self.host(p.val().inner(), "value");
        self.values.push(value);
        self.gradients.push(grad);
    }
}

/// The losses and gradients of one step of the model seeded with `seed` on `device` (an
/// autodiff device), on `inputs`.
pub fn step_on(
    shape: &ModelShape,
    inputs: &StepInputs,
    seed: u64,
    device: &Device,
) -> Result<StepResult> {
    let model = Crossway::seeded(shape.clone(), device, seed);
    let [b, t, a] = [
        inputs.batch.batch,
        shape.unet.horizon as usize,
        shape.unet.action_dim as usize,
    ];
    let db = to_device(
        &inputs.batch,
        shape,
        inputs.frame,
        shape.decoder.image_size,
        device,
    );
    let noise = inputs.noise.clone().to_tensors([b, t, a], device);
    let l = model.losses(
        &db.inputs,
        noise.noisy,
        noise.steps,
        noise.noise,
        db.target_images,
        db.target_low_dim,
    );
    let scalar = |t: &Tensor<1>| t.clone().into_scalar::<f32>();
    let losses = [
        Some(scalar(&l.total)),
        Some(scalar(&l.diffusion)),
        l.recon_image.as_ref().map(scalar),
        l.recon_low_dim.as_ref().map(scalar),
    ];
    let grads = GradientsParams::from_grads(l.total.backward(), &model);
    let mut c = Collect {
        grads: &grads,
        values: Vec::new(),
        gradients: Vec::new(),
        failed: None,
    };
    model.visit(&mut c);
    if let Some(e) = c.failed {
        anyhow::bail!("{e}");
    }
    Ok(StepResult {
        losses,
        values: c.values,
        gradients: c.gradients,
    })
}

/// How far one step on a second backend is from the same step on the first.
#[derive(Debug)]
pub struct Comparison {
    /// Each loss on both backends and their difference relative to the first.
    pub losses: Vec<(&'static str, f32, f32, f64)>,
    /// Whether both started from bit-identical parameters.
    pub same_start: bool,
    pub parameters: usize,
    pub with_gradients: usize,
    /// The largest [`relative_to_scale`] over the parameters' gradients, and which.
    pub worst_gradient: f64,
    pub worst_parameter: usize,
}

/// How far the gradients of a parameter whose gradient is zero but for rounding count: a
/// floor of `1e-3` of the model's largest gradient under each tensor's own scale.
pub const SCALE_FLOOR: f64 = 1e-3;

/// `max |a - b|` over `max(max |a|, floor)`: the difference relative to the tensor's own scale
/// (an element-wise ratio would divide by gradients that are zero or nearly so), the scale
/// taken at least `floor` (for gradients that are zero up to rounding: the bias of a
/// convolution that a GroupNorm follows, whose shift the normalization cancels).
pub fn relative_to_scale(a: &[f32], b: &[f32], floor: f64) -> f64 {
    let scale = a.iter().fold(floor, |m, &x| m.max(f64::from(x).abs()));
    let diff = a.iter().zip(b).fold(0f64, |m, (&x, &y)| {
        m.max((f64::from(x) - f64::from(y)).abs())
    });
    if scale == 0.0 {
        diff
    } else {
        diff / scale
    }
}

/// Compares `b`'s step with `a`'s; an error when they do not hold the same parameters or
/// gradients (a wiring fault, not a rounding difference).
pub fn compare(a: &StepResult, b: &StepResult) -> Result<Comparison> {
    ensure!(
        a.values.len() == b.values.len(),
        "the two models hold {} and {} parameters",
        a.values.len(),
        b.values.len()
    );
    let mut losses = Vec::new();
    for (name, (x, y)) in LOSS_NAMES.iter().zip(a.losses.iter().zip(&b.losses)) {
        match (x, y) {
            (Some(x), Some(y)) => {
                let r = f64::from((x - y).abs()) / f64::from(x.abs()).max(f64::MIN_POSITIVE);
                losses.push((*name, *x, *y, r));
            }
            (None, None) => {}
            _ => anyhow::bail!("the {name} loss exists on one backend only"),
        }
    }
    let largest = a
        .gradients
        .iter()
        .flatten()
        .flatten()
        .fold(0f64, |m, &x| m.max(f64::from(x).abs()));
    let floor = SCALE_FLOOR * largest;
    let (mut worst_gradient, mut worst_parameter, mut with_gradients) = (0.0, 0, 0);
    for (i, (x, y)) in a.gradients.iter().zip(&b.gradients).enumerate() {
        match (x, y) {
            (Some(x), Some(y)) => {
                ensure!(
                    x.len() == y.len(),
                    "parameter {i}: gradients of {} and {} values",
                    x.len(),
                    y.len()
                );
                with_gradients += 1;
                let r = relative_to_scale(x, y, floor);
                if r >= worst_gradient {
                    (worst_gradient, worst_parameter) = (r, i);
                }
            }
            (None, None) => {}
            _ => anyhow::bail!("parameter {i} has a gradient on one backend only"),
        }
    }
    Ok(Comparison {
        losses,
        same_start: a.values == b.values,
        parameters: a.values.len(),
        with_gradients,
        worst_gradient,
        worst_parameter,
    })
}

impl Comparison {
    /// The comparison as lines of text.
    pub fn report(&self) -> String {
        let mut s = String::new();
        for (name, x, y, r) in &self.losses {
            s += &format!("loss {name:<22} {x:>12.7} {y:>12.7}  relative {r:.1e}\n");
        }
        s += &format!(
            "gradients of {} of {} parameters: the largest difference {:.1e} of its tensor's \
             scale (parameter {}); same initial parameters: {}",
            self.with_gradients,
            self.parameters,
            self.worst_gradient,
            self.worst_parameter,
            if self.same_start { "yes" } else { "no" }
        );
        s
    }

    /// An error naming what differs by more than `tolerance` (relative).
    pub fn within(&self, tolerance: f64) -> Result<()> {
        ensure!(
            self.same_start,
            "the two backends started from different parameters"
        );
        for (name, x, y, r) in &self.losses {
            ensure!(
                *r <= tolerance,
                "loss {name}: {x} against {y}, {r:.1e} relative (tolerance {tolerance:.0e})"
            );
        }
        ensure!(
            self.worst_gradient <= tolerance,
            "the gradient of parameter {} differs by {:.1e} of its scale (tolerance {tolerance:.0e})",
            self.worst_parameter,
            self.worst_gradient
        );
        ensure!(
            self.with_gradients * 10 >= self.parameters * 9,
            "only {} of {} parameters have gradients",
            self.with_gradients,
            self.parameters
        );
        Ok(())
    }
}
