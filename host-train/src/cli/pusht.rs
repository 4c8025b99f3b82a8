//! The Push-T commands: `gen-demos`, `replay` and `eval`.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{bail, Context, Result};
use crossway_core::sampler::SamplerConfig;
use crossway_core::schedule::SchedulerKind;
use indicatif::ProgressBar;

use super::SchedulerArg;
use crossway_host_common::files::{parse_model, read_model, write_atomic};
use crossway_pusht::demos;
use crossway_pusht::eval::{
    self, Controller, EpisodeResult, ExpertController, MAX_EPISODES, MAX_EPISODE_STEPS,
};
use crossway_pusht::expert::Expert;

fn bar(len: usize, what: &str) -> ProgressBar {
    crossway_host_common::progress::bar(len, what, "")
}

pub fn gen_demos(out: &Path, episodes: usize, seed: u32, keep_failures: bool) -> Result<()> {
    if episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let b = bar(episodes, "episodes");
    let s = demos::gen_demos(out, episodes, seed, keep_failures, Some(&b))?;
    b.finish_and_clear();
    super::emit(&format!(
        "{} expert episodes from seed {seed}: score {:.3}, {} successes; wrote {} episodes ({} \
         steps) to {}\n",
        s.episodes,
        s.score,
        s.successes,
        s.kept,
        s.steps,
        out.display()
    ))
}

pub fn replay(dataset: &Path, json: Option<&Path>) -> Result<()> {
    let b = bar(0, "episodes");
    let r = demos::replay_dataset(dataset, Some(&b))?;
    b.finish_and_clear();
    let mut t = String::from(
        "episode  steps  max |agent| px  max |block| px  max |angle| rad  replay reward\n",
    );
    for e in &r {
        writeln!(
            t,
            "{:>7}  {:>5}  {:>14.3e}  {:>14.3e}  {:>15.3e}  {:>13.3}",
            e.episode, e.steps, e.agent, e.block_pos, e.block_angle, e.max_reward
        )?;
    }
    let worst = |f: fn(&demos::ReplayResult) -> f64| r.iter().map(f).fold(0.0, f64::max);
    writeln!(
        t,
        "{} episodes: worst agent {:.3e} px, block {:.3e} px / {:.3e} rad; {} replays succeed",
        r.len(),
        worst(|e| e.agent),
        worst(|e| e.block_pos),
        worst(|e| e.block_angle),
        r.iter().filter(|e| e.success).count()
    )?;
    if let Some(j) = json {
        write_atomic(j, serde_json::to_string_pretty(&r)?.as_bytes())?;
    }
    super::emit(&t)?;
    // A validator: the status says whether the dataset replays.
    let drifting = r
        .iter()
        .filter(|e| {
            !(e.agent <= REPLAY_TOLERANCE_PX
                && e.block_pos <= REPLAY_TOLERANCE_PX
                && e.block_angle <= REPLAY_TOLERANCE_RAD)
        })
        .count();
    if drifting > 0 {
        bail!(
            "{}: {drifting} of {} episodes do not replay (drift beyond {REPLAY_TOLERANCE_PX} px or \
             {REPLAY_TOLERANCE_RAD} rad; worst block {:.3e} px)",
            dataset.display(),
            r.len(),
            worst(|e| e.block_pos)
        );
    }
    Ok(())
}

/// Largest drift of a replayed episode from its recorded states that `replay` accepts: our own
/// datasets replay to within f32 rounding (about 1e-5 px).
pub const REPLAY_TOLERANCE_PX: f64 = 1e-2;
pub const REPLAY_TOLERANCE_RAD: f64 = 1e-4;

/// Options of `crossway eval`.
pub struct EvalArgs<'a> {
    pub model: Option<&'a Path>,
    pub expert: bool,
    pub episodes: usize,
    pub seed: u32,
    pub steps: u32,
    pub scheduler: SchedulerArg,
    pub max_steps: usize,
    pub out: Option<&'a Path>,
    pub gifs: usize,
}

pub fn eval(a: &EvalArgs<'_>) -> Result<()> {
    if !(1..=MAX_EPISODES).contains(&a.episodes) {
        bail!("--episodes {} is outside 1..={MAX_EPISODES}", a.episodes);
    }
    if !(1..=MAX_EPISODE_STEPS).contains(&a.max_steps) {
        bail!(
            "--max-steps {} is outside 1..={MAX_EPISODE_STEPS}",
            a.max_steps
        );
    }
    let last = a.seed.checked_add(a.episodes as u32 - 1).with_context(|| {
        format!(
            "--seed {} with --episodes {} runs past the last seed, {}",
            a.seed,
            a.episodes,
            u32::MAX
        )
    })?;
    if let Some(dir) = a.out {
        // Before any episode runs: a directory that cannot be written, or one holding files
        // (an earlier evaluation's GIFs would sit beside the new results), is refused now.
        eval::check_output_dir(dir)?;
    }
    let seeds: Vec<u32> = (a.seed..=last).collect();
    let record_n = if a.out.is_some() { a.gifs } else { 0 };
    let record = |s: u32| s < a.seed + record_n as u32;
    let b = bar(a.episodes, "episodes");
    let sampler = SamplerConfig {
        kind: match a.scheduler {
            SchedulerArg::Ddim => SchedulerKind::Ddim,
            SchedulerArg::Ddpm => SchedulerKind::Ddpm,
        },
        steps: a.steps,
    };
    let bytes;
    let (label, results): (String, Vec<EpisodeResult>) = match (a.model, a.expert) {
        (Some(path), false) => {
            bytes = read_model(path)?;
            let model = parse_model(path, &bytes)?;
            let r = eval::evaluate_model(&model, sampler, &seeds, a.max_steps, &record, Some(&b))
                .with_context(|| format!("{}: cannot run on Push-T", path.display()))?;
            (path.display().to_string(), r)
        }
        (None, true) => {
            let make = |seed: u32| -> Result<Box<dyn Controller>> {
                Ok(Box::new(ExpertController {
                    expert: Expert::new(seed as u64),
                    chunk: 8,
                }))
            };
            let r = eval::evaluate(&make, &seeds, a.max_steps, &record, Some(&b))?;
            ("expert".to_string(), r)
        }
        _ => bail!("give exactly one of --model and --expert"),
    };
    b.finish_and_clear();
    let s = eval::summarize(&results);
    let mut t = format!(
        "{label} on {} Push-T episodes (seeds {}..{}, {} steps max",
        s.episodes, a.seed, last, a.max_steps
    );
    if !a.expert {
        write!(t, ", {:?} {} steps", a.scheduler, a.steps)?;
    }
    writeln!(
        t,
        "):\n  score {:.3} ± {:.3} (95% CI; std {:.3}), success rate {:.3} ± {:.3}, mean steps {:.1}",
        s.score, s.score_ci95, s.score_std, s.success_rate, s.success_ci95, s.mean_steps
    )?;
    if let Some(dir) = a.out {
        eval::write_outputs(dir, &label, &s, &results)?;
        writeln!(t, "  wrote {}", dir.display())?;
    }
    super::emit(&t)
}
