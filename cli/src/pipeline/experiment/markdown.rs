//! `results.md`: the paper-style table over seeds, the comparison, the learning curve and the
//! sampler sweep, with their figures beside it.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;

use super::config::parse_sampler;
use super::{int8_tag, mean_std, run_name, Results, RunResult};
use crate::pipeline::format::{
    kb, mb, minutes, score_vs_demos, score_vs_steps, score_vs_training, PlotPoint, StepPoint,
};
use crate::pipeline::stages::{sampler_name, EVAL_STEPS};

/// The paper-style table and the sweep, as markdown (figures next to it in `out`).
pub fn results_markdown(r: &Results, out: &Path) -> Result<String> {
    let c = &r.config;
    let mut t = String::new();
    writeln!(t, "# Experiment `{}`\n", c.name)?;
    writeln!(
        t,
        "Host: {}. Demonstrations: {} expert episodes (seeds from {}), {} kept. Every run is \
         evaluated on the same {} Push-T seeds from {} with {}; scores are mean ± standard \
         deviation over the training seeds {:?} (unless a variant names its own). Wall time of the timed stages (demonstrations, \
         training as recorded by the trainer, evaluations): {:.0} min.\n",
        r.host,
        c.demos.episodes,
        c.demos.seed,
        r.demos.result.kept,
        c.eval.episodes,
        c.eval.seed,
        sampler_name(parse_sampler(&c.eval.scheduler, c.eval.steps)?),
        c.seeds,
        r.wall_s / 60.0
    )?;
    if !r.variant_demos.is_empty() {
        let sets: Vec<String> = r
            .variant_demos
            .iter()
            .map(|d| format!("{} episodes ({} kept)", d.result.episodes, d.result.kept))
            .collect();
        writeln!(
            t,
            "Variants with demonstrations of their own, from the same seeds: {}.\n",
            sets.join(", ")
        )?;
    }
    writeln!(
        t,
        "| variant | score (mean ± std over seeds) | success rate | per-seed scores | val diffusion loss | val image recon | train time per run |\n|---|---|---|---|---|---|---|"
    )?;
    for v in &c.variant {
        let rs: Vec<&RunResult> = r.runs.iter().filter(|x| x.variant == v.name).collect();
        if rs.is_empty() {
            writeln!(t, "| {} | not run yet | | | | | |", v.name)?;
            continue;
        }
        let o = over_seeds(&rs);
        let per: Vec<String> = o.scores.iter().map(|x| format!("{x:.3}")).collect();
        let vd: Vec<f64> = rs
            .iter()
            .filter_map(|x| x.train.result.val_diffusion.map(f64::from))
            .collect();
        let vr: Vec<f64> = rs
            .iter()
            .filter_map(|x| x.train.result.val_recon_image.map(f64::from))
            .collect();
        // 0: trained before the trainer recorded its time.
        let tt: Vec<f64> = rs
            .iter()
            .map(|x| x.train.result.train_wall_s)
            .filter(|&s| s > 0.0)
            .collect();
        let train_time = if tt.is_empty() {
            "not recorded".to_string()
        } else {
            minutes(mean_std(&tt).0)
        };
        let opt = |xs: &[f64]| match xs {
            [] => "-".to_string(),
            [x] => format!("{x:.4}"),
            _ => {
                let (m, s) = mean_std(xs);
                format!("{m:.4} ± {s:.4}")
            }
        };
        let seeds = if rs.len() == 1 { " (1 seed)" } else { "" };
        writeln!(
            t,
            "| {} | **{}**{seeds} | {} | {} | {} | {} | {} |",
            v.name,
            o.score,
            o.success,
            per.join(", "),
            opt(&vd),
            opt(&vr),
            train_time
        )?;
    }
    if !r.pending.is_empty() {
        writeln!(
            t,
            "\nNot run yet ({} of {} runs; the table covers the others): `{}`.",
            r.pending.len(),
            r.pending.len() + r.runs.len(),
            r.pending.join("`, `")
        )?;
    }
    writeln!(
        t,
        "\nVariants (trainer overrides on `{}`):\n",
        c.train_config.display()
    )?;
    for v in &c.variant {
        let sets = if v.set.is_empty() {
            "the file as it is".to_string()
        } else {
            format!("`{}`", v.set.join("`, `"))
        };
        match v.demos {
            Some(n) => writeln!(t, "- `{}`: {sets}; {n} expert episodes", v.name)?,
            None => writeln!(t, "- `{}`: {sets}", v.name)?,
        }
    }
    comparison_markdown(r, &mut t)?;
    demos_markdown(r, out, &mut t)?;
    hosts_markdown(r, &mut t)?;
    learning_curve_markdown(r, out, &mut t)?;
    if let Some(b) = &r.best {
        writeln!(
            t,
            "\n## Score against denoising steps\n\nThe best variant's best run, `{b}`, on the \
             same {} seeds:\n",
            c.eval.episodes
        )?;
        let mut pts: Vec<StepPoint> = r.sweep.iter().map(|s| StepPoint::of(&s.result)).collect();
        if let Some(main) = r.runs.iter().find(|x| run_name(&x.variant, x.seed) == *b) {
            pts.push(StepPoint::of(&main.eval.result));
        }
        pts.sort_by_key(|p| (p.ddpm, p.steps));
        pts.dedup_by_key(|p| (p.ddpm, p.steps));
        if !pts.is_empty() {
            score_vs_steps(
                &[(b.clone(), pts.clone())],
                "Push-T score vs denoising steps",
                &out.join("score_vs_steps.png"),
            )?;
            writeln!(t, "![score vs steps](score_vs_steps.png)\n")?;
            writeln!(t, "| sampler | score (± 95% CI over episodes) |\n|---|---|")?;
            for p in &pts {
                writeln!(
                    t,
                    "| {}-{} | {:.3} ± {:.3} |",
                    if p.ddpm { "DDPM" } else { "DDIM" },
                    p.steps,
                    p.score,
                    p.ci95
                )?;
            }
        }
    }
    int8_markdown(r, &mut t)?;
    Ok(t)
}

/// The best run in int8 beside its f32 evaluation, and its firmware figures.
fn int8_markdown(r: &Results, t: &mut String) -> Result<()> {
    let Some(q) = &r.int8 else {
        return Ok(());
    };
    let c = &r.config;
    let f32_eval = r
        .runs
        .iter()
        .find(|x| run_name(&x.variant, x.seed) == q.run)
        .map(|x| &x.eval.result.summary);
    let e = &q.eval.result.summary;
    writeln!(
        t,
        "\n## int8\n\nThe best run, `{}`, quantized to int8 (activation ranges calibrated on {} \
         of its training windows; `models/{}.crwy`, {}), on the same {} seeds with {}:\n",
        q.run,
        q.calib,
        int8_tag(&q.run, q.calib),
        mb(q.export.result.bytes as f64),
        c.eval.episodes,
        sampler_name(parse_sampler(&c.eval.scheduler, c.eval.steps)?)
    )?;
    writeln!(
        t,
        "| model | score (± 95% CI over episodes) | success rate |\n|---|---|---|"
    )?;
    if let Some(f) = f32_eval {
        writeln!(
            t,
            "| f32 | {:.3} ± {:.3} | {:.2} |",
            f.score, f.score_ci95, f.success_rate
        )?;
    }
    writeln!(
        t,
        "| int8 | {:.3} ± {:.3} | {:.2} |",
        e.score, e.score_ci95, e.success_rate
    )?;
    if let Some(fw) = &q.firmware {
        let f = &fw.result;
        let m = &f.memory;
        writeln!(
            t,
            "\nThe int8 firmware on QEMU {} ({}, the {}'s budgets), DDIM-{EVAL_STEPS}: {} to \
             the host's int8 policy; {:.1} M instructions per action chunk (encoder {:.1} M, each \
             U-Net step {:.1} M; {:.0} ms at {:.0} MHz and one instruction a cycle); flash {} \
             (model {} + code {}); RAM {} static + {} stack.",
            f.machine,
            f.cpu,
            f.part,
            if f.parity.bit_identical {
                "bit-identical"
            } else {
                "NOT bit-identical"
            },
            f.instructions.action_chunk / 1e6,
            f.instructions.encoder / 1e6,
            f.instructions.unet_step / 1e6,
            f.estimate.action_chunk_ms,
            f.estimate.clock_mhz,
            mb((m.flash_model + m.flash_code) as f64),
            mb(m.flash_model as f64),
            kb(m.flash_code as f64),
            kb(m.ram_static as f64),
            kb(m.stack_used as f64),
        )?;
    }
    if let Some(why) = &q.firmware_missing {
        writeln!(t, "\nThe firmware did not run: {why}")?;
    }
    Ok(())
}

/// A variant's final scores over its training seeds, and the table's cells for them.
struct OverSeeds {
    scores: Vec<f64>,
    mean: f64,
    sd: f64,
    /// `mean ± std`, or the one seed's score alone (one seed has no spread to show).
    score: String,
    /// The success rate the same way.
    success: String,
}

fn over_seeds(rs: &[&RunResult]) -> OverSeeds {
    let scores: Vec<f64> = rs.iter().map(|x| x.eval.result.summary.score).collect();
    let succ: Vec<f64> = rs
        .iter()
        .map(|x| x.eval.result.summary.success_rate)
        .collect();
    let (mean, sd) = mean_std(&scores);
    let (sm, ss) = mean_std(&succ);
    let (score, success) = match rs.len() {
        1 => (format!("{mean:.3}"), format!("{sm:.2}")),
        _ => (format!("{mean:.3} ± {sd:.3}"), format!("{sm:.2} ± {ss:.2}")),
    };
    OverSeeds {
        scores,
        mean,
        sd,
        score,
        success,
    }
}

/// Final scores of one variant's runs, in training order.
fn variant_scores(r: &Results, variant: &str) -> Vec<f64> {
    r.runs
        .iter()
        .filter(|x| x.variant == variant)
        .map(|x| x.eval.result.summary.score)
        .collect()
}

/// Every variant against the first (the reference): the difference of mean scores with
/// Welch's 95% interval over training seeds.
fn comparison_markdown(r: &Results, t: &mut String) -> Result<()> {
    let Some((reference, others)) = r.config.variant.split_first() else {
        return Ok(());
    };
    let base = variant_scores(r, &reference.name);
    if base.is_empty() || others.is_empty() {
        return Ok(());
    }
    writeln!(
        t,
        "
## Against `{}`

The difference of mean scores over training seeds, with its 95% \
         confidence interval and two-sided p-value from Welch's t-test (unequal variances; the \
         seeds' scores as the samples, each a mean over the same {} episodes). An interval \
         that contains 0 means the seeds cannot tell the two apart.\n",
        reference.name, r.config.eval.episodes
    )?;
    writeln!(
        t,
        "| variant | seeds | difference | 95% interval | p |\n|---|---|---|---|---|"
    )?;
    for v in others {
        let xs = variant_scores(r, &v.name);
        if xs.is_empty() {
            continue;
        }
        match crate::pipeline::stats::welch(&xs, &base) {
            Some(w) => writeln!(
                t,
                "| {} | {} | **{:+.3}** | {:+.3} to {:+.3} | {:.2} |",
                v.name,
                xs.len(),
                w.diff,
                w.ci95.0,
                w.ci95.1,
                w.p
            )?,
            None => writeln!(
                t,
                "| {} | {} | {:+.3} | - (one seed, or no spread) | - |",
                v.name,
                xs.len(),
                mean_std(&xs).0 - mean_std(&base).0
            )?,
        }
    }
    Ok(())
}

/// Where each run was trained: the bytes of a run depend on the vector extension its kernels
/// chose (docs/reproducibility.md, "Across hosts"), so a table whose runs come from several
/// hosts says which is which.
fn hosts_markdown(r: &Results, t: &mut String) -> Result<()> {
    if r.runs.is_empty() {
        return Ok(());
    }
    let mut simds: Vec<&str> = r
        .runs
        .iter()
        .flat_map(|x| x.trained_on.iter().map(|h| h.simd.as_str()))
        .collect();
    simds.sort_unstable();
    simds.dedup();
    let unknown = r.runs.iter().filter(|x| x.trained_on.is_empty()).count();
    writeln!(t, "\n## Where each run was trained\n")?;
    if simds.len() > 1 || (unknown > 0 && !simds.is_empty()) {
        writeln!(
            t,
            "The runs come from more than one host: a run's bytes depend on the vector \
             extension its kernels chose, so each is one sample of its training seed on that \
             host, not the run another host would make.\n"
        )?;
    }
    writeln!(
        t,
        "| run | CPU | vector extension | commit | invocations from steps |\n|---|---|---|---|---|"
    )?;
    for x in &r.runs {
        let name = run_name(&x.variant, x.seed);
        if x.trained_on.is_empty() {
            writeln!(t, "| {name} | not recorded (no provenance kept) | | | |")?;
        }
        for h in &x.trained_on {
            let from: Vec<String> = h.from_steps.iter().map(usize::to_string).collect();
            writeln!(
                t,
                "| {name} | {} | {} | {} | {} |",
                h.cpu,
                h.simd,
                h.commit.get(..7).unwrap_or(&h.commit),
                from.join(", ")
            )?;
        }
    }
    Ok(())
}

/// Score against the number of demonstrations, when variants train on sets of their own: a
/// table over every variant and `score_vs_demos.png`, one line per set of trainer overrides
/// (variants that differ only in `demos` form one line).
fn demos_markdown(r: &Results, out: &Path, t: &mut String) -> Result<()> {
    if r.config.variant.iter().all(|v| v.demos.is_none()) {
        return Ok(());
    }
    let kept_of = |episodes: usize| {
        std::iter::once(&r.demos)
            .chain(&r.variant_demos)
            .find(|d| d.result.episodes == episodes)
            .map(|d| d.result.kept)
    };
    writeln!(
        t,
        "\n## Score against demonstrations\n\nThe same expert's episodes from seed {}, each set \
         the start of the larger ones; a demonstration is an episode the expert finished (the \
         others are dropped). Score: mean ± std over training seeds.\n\n\
         ![score vs demonstrations](score_vs_demos.png)\n",
        r.config.demos.seed
    )?;
    writeln!(
        t,
        "| variant | expert episodes | demonstrations | seeds | score | success rate |\n\
         |---|---|---|---|---|---|"
    )?;
    // One line per distinct list of overrides, its points in the order of their set sizes.
    let mut lines: Vec<(&[String], String, Vec<PlotPoint>)> = Vec::new();
    for v in &r.config.variant {
        let rs: Vec<&RunResult> = r.runs.iter().filter(|x| x.variant == v.name).collect();
        let episodes = r.config.episodes_of(v);
        if rs.is_empty() {
            writeln!(t, "| {} | {episodes} | | | not run yet | |", v.name)?;
            continue;
        }
        // The set's record is read with every run that trained on it; without it the row
        // has no number of demonstrations and no point in the figure.
        let kept = kept_of(episodes);
        let o = over_seeds(&rs);
        writeln!(
            t,
            "| {} | {episodes} | {} | {} | {} | {} |",
            v.name,
            kept.map_or("not recorded".to_string(), |k| k.to_string()),
            rs.len(),
            o.score,
            o.success
        )?;
        let Some(kept) = kept else {
            continue;
        };
        let point = PlotPoint {
            x: kept as f64,
            y: o.mean,
            err: if rs.len() > 1 { o.sd } else { 0.0 },
            apart: false,
        };
        match lines
            .iter_mut()
            .find(|(set, _, _)| *set == v.set.as_slice())
        {
            Some((_, _, pts)) => pts.push(point),
            None => {
                let label = if v.set.is_empty() {
                    "no overrides".to_string()
                } else {
                    v.set.join(", ")
                };
                lines.push((v.set.as_slice(), label, vec![point]));
            }
        }
    }
    let mut series: Vec<(String, Vec<PlotPoint>)> = lines
        .into_iter()
        .map(|(_, label, mut pts)| {
            pts.sort_by(|a, b| a.x.total_cmp(&b.x));
            (label, pts)
        })
        .collect();
    series.retain(|(_, pts)| !pts.is_empty());
    if series.is_empty() {
        return Ok(());
    }
    score_vs_demos(
        &series,
        "Push-T score vs demonstrations (± std over seeds)",
        &out.join("score_vs_demos.png"),
    )
}

/// Score against training steps for every variant (mean ± std over seeds at each of the
/// experiment's curve steps and at the end) and the experiment's reference curves, as a table
/// and `learning_curve.png`.
fn learning_curve_markdown(r: &Results, out: &Path, t: &mut String) -> Result<()> {
    if r.config.curve.is_empty() {
        return Ok(());
    }
    // Each variant's (step, scores over seeds), the end of the schedule last, and its steps
    // an epoch where every run recorded the same.
    let mut series = Vec::new();
    let mut steps: Vec<usize> = Vec::new();
    for v in &r.config.variant {
        let runs: Vec<&RunResult> = r.runs.iter().filter(|x| x.variant == v.name).collect();
        let mut at: Vec<(usize, Vec<f64>)> = Vec::new();
        for run in &runs {
            let points = run.curve.iter().map(|p| (p.step, &p.eval.result));
            let end = std::iter::once((run.train.result.steps, &run.eval.result));
            for (step, e) in points.chain(end) {
                match at.iter_mut().find(|(s, _)| *s == step) {
                    Some((_, xs)) => xs.push(e.summary.score),
                    None => at.push((step, vec![e.summary.score])),
                }
            }
        }
        at.sort_by_key(|(s, _)| *s);
        steps.extend(at.iter().map(|(s, _)| *s));
        let per_epoch = runs.first().and_then(|x| x.train.result.steps_per_epoch);
        let per_epoch = per_epoch.filter(|&n| {
            runs.iter()
                .all(|x| x.train.result.steps_per_epoch == Some(n))
        });
        if !at.is_empty() {
            series.push((v.name.clone(), runs.len(), at, per_epoch));
        }
    }
    if series.is_empty() {
        return Ok(());
    }
    let references = &r.config.reference;
    steps.extend(references.iter().flat_map(|c| c.steps.iter().copied()));
    steps.sort_unstable();
    steps.dedup();
    writeln!(
        t,
        "\n## Learning curve\n\nScore (mean ± std over training seeds) at steps of each run's \
         schedule: the runs are exported and evaluated on their way, so every point is the \
         same run at an earlier step. An epoch is one pass over a run's training windows: \
         epochs = steps / (steps an epoch).\n\n![learning curve](learning_curve.png)\n"
    )?;
    let head: Vec<String> = steps.iter().map(|s| format!("step {s}")).collect();
    writeln!(t, "| variant | {} | steps an epoch |", head.join(" | "))?;
    writeln!(t, "|---|{}---|", "---|".repeat(steps.len()))?;
    let mut plot = Vec::new();
    for (name, n, at, per_epoch) in &series {
        let cells: Vec<String> = steps
            .iter()
            .map(|s| match at.iter().find(|(x, _)| x == s) {
                Some((_, xs)) if xs.len() > 1 => {
                    let (m, sd) = mean_std(xs);
                    format!("{m:.3} ± {sd:.3}")
                }
                Some((_, xs)) => format!("{:.3}", xs[0]),
                None => "-".into(),
            })
            .collect();
        let per_epoch = per_epoch.map_or("not recorded".into(), |e| e.to_string());
        writeln!(t, "| {name} | {} | {per_epoch} |", cells.join(" | "))?;
        let pts = at
            .iter()
            .map(|(s, xs)| {
                let (m, sd) = mean_std(xs);
                PlotPoint {
                    x: *s as f64,
                    y: m,
                    err: if xs.len() > 1 { sd } else { 0.0 },
                    apart: false,
                }
            })
            .collect();
        let seeds = if *n == 1 { "seed" } else { "seeds" };
        plot.push((format!("{name} ({n} {seeds})"), pts));
    }
    let mut drawn_references = Vec::new();
    for c in references {
        let cells: Vec<String> = steps
            .iter()
            .map(|s| match c.steps.iter().position(|x| x == s) {
                Some(i) => format!("{:.3}", c.score[i]),
                None => "-".into(),
            })
            .collect();
        writeln!(t, "| {} (reference) | {} | |", c.label, cells.join(" | "))?;
        let pts = c.steps.iter().zip(&c.score);
        let pts = pts.map(|(&s, &y)| (s as f64, y)).collect();
        drawn_references.push((format!("{} (reference)", c.label), pts));
    }
    for c in references {
        writeln!(t, "\n{}: {}", c.label, c.source)?;
    }
    // The epochs on the axis when every variant has the same.
    let epoch = series[0]
        .3
        .filter(|&e| series.iter().all(|s| s.3 == Some(e)));
    let x_desc = match epoch {
        Some(e) => format!("training steps (an epoch is {e} steps)"),
        None => "training steps".into(),
    };
    score_vs_training(
        &plot,
        &drawn_references,
        &x_desc,
        "Push-T score vs training steps (± std over seeds)",
        &out.join("learning_curve.png"),
    )
}
