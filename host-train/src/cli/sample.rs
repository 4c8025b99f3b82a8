use std::fmt::Write as _;
use std::path::Path;

use anyhow::{bail, Context, Result};
use crossway_core::rng::GaussianRng;
use crossway_core::sampler::{sample, sampler_scratch_len, Observer, SamplerConfig, Step};
use crossway_core::schedule::SchedulerKind;
use serde::{Deserialize, Serialize};

use super::SchedulerArg;
use crate::model_io::{parse_model, read_model, write_atomic};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CondFile {
    cond: Vec<f32>,
}

#[derive(Serialize)]
struct TraceStep {
    t: u32,
    sample: Vec<f32>,
    eps: Vec<f32>,
    prev: Vec<f32>,
}

#[derive(Serialize)]
struct Trace {
    scheduler: &'static str,
    steps: Vec<TraceStep>,
}

pub fn run(
    model_path: &Path,
    cond_path: &Path,
    steps: u32,
    scheduler: SchedulerArg,
    seed: u64,
    trace_path: Option<&Path>,
) -> Result<()> {
    let bytes = read_model(model_path)?;
    let model = parse_model(model_path, &bytes)?;
    let text = std::fs::read_to_string(cond_path)
        .with_context(|| format!("reading {}", cond_path.display()))?;
    let cond: CondFile = serde_json::from_str(&text).with_context(|| {
        format!(
            "parsing {} (expected {{\"cond\": [numbers]}})",
            cond_path.display()
        )
    })?;
    let u = &model.header().unet;
    if cond.cond.len() != u.global_cond_dim as usize {
        bail!(
            "{}: \"cond\" has {} values, the model's global_cond_dim is {}",
            cond_path.display(),
            cond.cond.len(),
            u.global_cond_dim
        );
    }
    if let Some(i) = cond.cond.iter().position(|v| !v.is_finite()) {
        bail!("{}: \"cond\"[{i}] is not finite", cond_path.display());
    }
    let unet = model.unet()?;
    let schedule = model.schedule()?;
    let (kind, name) = match scheduler {
        SchedulerArg::Ddim => (SchedulerKind::Ddim, "ddim"),
        SchedulerArg::Ddpm => (SchedulerKind::Ddpm, "ddpm"),
    };
    let n = u.action_len();
    let mut actions = vec![0.0; n];
    let mut scratch = vec![0.0; sampler_scratch_len(n)];
    let mut net = vec![0.0; unet.scratch_len()];
    let mut trace = Trace {
        scheduler: name,
        steps: Vec::new(),
    };
    let mut record = |s: Step<'_>| {
        trace.steps.push(TraceStep {
            t: s.t,
            sample: s.sample.to_vec(),
            eps: s.eps.to_vec(),
            prev: s.prev.to_vec(),
        })
    };
    let cfg = SamplerConfig { kind, steps };
    let mut rng = GaussianRng::new(seed);
    let mut ignore = ();
    let observer: &mut dyn Observer = if trace_path.is_some() {
        &mut record
    } else {
        &mut ignore
    };
    sample(
        &unet,
        &schedule,
        cfg,
        &cond.cond,
        &mut rng,
        observer,
        &mut actions,
        &mut scratch,
        &mut net[..],
    )?;
    let mut unnorm = actions.clone();
    model.action_normalizer().unnormalize(&mut unnorm);
    let a = u.action_dim as usize;
    let mut out = String::new();
    writeln!(
        out,
        "{name} with {steps} steps, seed {seed}: {} actions of {a} values",
        u.horizon
    )?;
    writeln!(out, "{:>4}  {:<32}  unnormalized", "step", "normalized")?;
    for (i, (r, q)) in actions.chunks(a).zip(unnorm.chunks(a)).enumerate() {
        let f = |v: &[f32]| {
            v.iter()
                .map(|x| format!("{x:9.4}"))
                .collect::<Vec<_>>()
                .join(" ")
        };
        writeln!(out, "{i:>4}  {:<32}  {}", f(r), f(q))?;
    }
    if let Some(p) = trace_path {
        let json = serde_json::to_vec(&trace)?;
        write_atomic(p, &json)?;
        writeln!(
            out,
            "trace of {} steps written to {}",
            trace.steps.len(),
            p.display()
        )?;
    }
    super::emit(&out)
}
