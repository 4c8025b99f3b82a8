//! The reports of `quickstart` and `experiment`: markdown tables and the score-vs-steps plot.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use plotters::prelude::*;

use super::quickstart::{QuickstartOptions, QuickstartResults};
use super::EvalResult;
use crate::model_io::write_atomic;
use crate::train::figures::font_available;

/// One point of a score-vs-steps curve.
#[derive(Clone, Debug)]
pub struct StepPoint {
    pub steps: u32,
    pub ddpm: bool,
    pub score: f64,
    pub ci95: f64,
}

impl StepPoint {
    pub fn of(e: &EvalResult) -> Self {
        StepPoint {
            steps: e.steps,
            ddpm: e.scheduler == "ddpm",
            score: e.summary.score,
            ci95: e.summary.score_ci95,
        }
    }
}

/// Plots score (with 95% intervals) against denoising steps, log-scaled; DDIM points are
/// joined, DDPM points drawn apart as squares.
pub fn score_vs_steps(series: &[(String, Vec<StepPoint>)], title: &str, out: &Path) -> Result<()> {
    let pts = series.iter().flat_map(|(_, p)| p);
    let max_steps = pts.clone().map(|p| p.steps).max().unwrap_or(16).max(2) as f64;
    let hi = pts
        .map(|p| p.score + p.ci95)
        .fold(0.0f64, f64::max)
        .clamp(0.1, 1.0);
    crate::model_io::write_atomic_with(out, |tmp| {
        let root = BitMapBackend::new(tmp, (760, 460)).into_drawing_area();
        root.fill(&WHITE)?;
        let text = font_available();
        let mut chart = ChartBuilder::on(&root);
        chart.margin(16);
        if text {
            chart
                .caption(title, ("sans-serif", 20))
                .x_label_area_size(40)
                .y_label_area_size(56);
        }
        let mut chart = chart.build_cartesian_2d(
            (0.8f64..max_steps * 1.3).log_scale(),
            0f64..(hi * 1.15).min(1.05),
        )?;
        if text {
            chart
                .configure_mesh()
                .x_desc("denoising steps per action chunk")
                .y_desc("Push-T score")
                .x_label_formatter(&|v| format!("{v:.0}"))
                .y_label_formatter(&|v| format!("{v:.2}"))
                .light_line_style(WHITE)
                .draw()?;
        }
        let colors = [BLUE, RED, GREEN, MAGENTA, CYAN, BLACK];
        for (i, (label, points)) in series.iter().enumerate() {
            let c = colors[i % colors.len()];
            let ddim: Vec<(f64, f64)> = points
                .iter()
                .filter(|p| !p.ddpm)
                .map(|p| (p.steps as f64, p.score))
                .collect();
            let s = chart.draw_series(LineSeries::new(ddim.clone(), c.stroke_width(2)))?;
            if text {
                s.label(label.as_str())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c));
            }
            chart.draw_series(
                ddim.iter()
                    .map(|&(x, y)| Circle::new((x, y), 4, c.filled())),
            )?;
            chart.draw_series(points.iter().filter(|p| p.ddpm).map(|p| {
                Rectangle::new(
                    [
                        (p.steps as f64 * 0.96, p.score - 0.008),
                        (p.steps as f64 * 1.04, p.score + 0.008),
                    ],
                    c.filled(),
                )
            }))?;
            chart.draw_series(points.iter().map(|p| {
                let x = p.steps as f64;
                PathElement::new(
                    vec![(x, (p.score - p.ci95).max(0.0)), (x, p.score + p.ci95)],
                    c,
                )
            }))?;
        }
        if text {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()?;
        }
        root.present()?;
        Ok(())
    })
}

/// `1.55 MB`.
pub fn mb(bytes: f64) -> String {
    format!("{:.2} MB", bytes / 1e6)
}

/// `KB` with one decimal.
pub fn kb(bytes: f64) -> String {
    format!("{:.1} KB", bytes / 1e3)
}

/// `m:ss`.
pub fn minutes(s: f64) -> String {
    format!("{}:{:02}", (s / 60.0) as u64, (s % 60.0) as u64)
}

/// What this machine is, for the report's header.
pub fn host_description() -> String {
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string());
    format!("{cores} cores, {cpu}, {}", std::env::consts::OS)
}

fn score_cell(e: &EvalResult) -> String {
    format!(
        "{:.3} ± {:.3} (std {:.3})",
        e.summary.score, e.summary.score_ci95, e.summary.score_std
    )
}

fn json_f64(v: &serde_json::Value, path: &[&str]) -> Option<f64> {
    path.iter().try_fold(v, |v, k| v.get(k))?.as_f64()
}

/// Writes `report.md` (and `score_vs_steps.png`) into the quickstart directory.
pub fn quickstart_report(o: &QuickstartOptions, r: &QuickstartResults) -> Result<PathBuf> {
    let dir = &o.out;
    let mut t = String::new();
    let total: f64 = [
        r.demos.as_ref().map(|x| x.wall_s),
        r.train.as_ref().map(|x| x.wall_s),
        r.export_f32.as_ref().map(|x| x.wall_s),
        r.export_int8.as_ref().map(|x| x.wall_s),
        r.eval_f32.as_ref().map(|x| x.wall_s),
        r.eval_int8.as_ref().map(|x| x.wall_s),
        r.action_error.as_ref().map(|x| x.wall_s),
    ]
    .into_iter()
    .flatten()
    .chain(r.sweep.iter().map(|x| x.wall_s))
    .chain(r.firmware.iter().map(|x| x.wall_s))
    .sum();
    writeln!(t, "# Crossway quickstart report\n")?;
    writeln!(
        t,
        "`crossway quickstart --out {}` on {}: {} (min:s) of stages in all.\n",
        dir.display(),
        host_description(),
        minutes(total)
    )?;
    writeln!(
        t,
        "Push-T (the built-in simulator, bit-exact with gym-pusht): expert demonstrations, the \
         edge preset trained with Crossway Design A, exported in f32 and int8 and run by \
         `crossway-core` in closed loop; the int8 model also in the Cortex-M firmware under QEMU.\n"
    )?;
    let fw = |cpu: &str| {
        r.firmware
            .iter()
            .find(|f| f.result["cpu"].as_str() == Some(cpu))
    };
    writeln!(t, "## Summary\n")?;
    writeln!(t, "| | f32 | int8 |\n|---|---|---|")?;
    if let (Some(a), Some(b)) = (&r.eval_f32, &r.eval_int8) {
        writeln!(
            t,
            "| Push-T score, {} seeds from 100000, DDIM-10 (mean ± 95% CI) | {} | {} |",
            a.result.summary.episodes,
            score_cell(&a.result),
            score_cell(&b.result)
        )?;
        writeln!(
            t,
            "| success rate (coverage > 0.95) | {:.2} | {:.2} |",
            a.result.summary.success_rate, b.result.summary.success_rate
        )?;
    }
    if let (Some(a), Some(b)) = (&r.export_f32, &r.export_int8) {
        writeln!(
            t,
            "| model file | {} | {} |",
            mb(a.result.bytes as f64),
            mb(b.result.bytes as f64)
        )?;
    }
    if let Some(e) = &r.action_error {
        writeln!(
            t,
            "| action error vs f32, normalized units, {} dataset observations, same noise | | mean {:.4}, max {:.4} |",
            e.result.windows, e.result.mean_abs, e.result.max_abs
        )?;
    }
    for cpu in ["Cortex-M7", "Cortex-M4"] {
        if let Some(f) = fw(cpu) {
            let f = &f.result;
            writeln!(
                t,
                "| instructions per action chunk (DDIM-10), {cpu}, QEMU {} | {} | {:.3} G (estimate at {:.0} MHz, 1 instruction/cycle: {:.2} s) |",
                f["machine"].as_str().unwrap_or("?"),
                if f["f32_fit"].as_str() == Some("fits") {
                    "not run (the firmware runs the int8 model)".to_string()
                } else {
                    format!("does not fit the {} ({} model)", f["part"].as_str().unwrap_or("?"), mb(f["f32_model_bytes"].as_f64().unwrap_or(0.0)))
                },
                json_f64(f, &["instructions", "action_chunk"]).unwrap_or(0.0) / 1e9,
                json_f64(f, &["estimate", "clock_mhz"]).unwrap_or(0.0),
                json_f64(f, &["estimate", "action_chunk_ms"]).unwrap_or(0.0) / 1e3,
            )?;
        }
    }
    if let Some(f) = r.firmware.first() {
        let f = &f.result;
        let g = |k: &str| json_f64(f, &["memory", k]).unwrap_or(0.0);
        writeln!(
            t,
            "| flash, {}: model + firmware code | | {} + {} = {} |",
            f["part"].as_str().unwrap_or("?"),
            mb(g("flash_model")),
            kb(g("flash_code")),
            mb(g("flash_model") + g("flash_code"))
        )?;
        writeln!(
            t,
            "| RAM: statics (scratch included) + stack high-water | | {} + {} = {} |",
            kb(g("ram_static")),
            kb(g("stack_used")),
            kb(g("ram_static") + g("stack_used"))
        )?;
        writeln!(
            t,
            "| firmware vs the host's int8 policy | | {} |",
            if f["parity"]["bit_identical"].as_bool() == Some(true) {
                "bit-identical"
            } else {
                "DIFFERENT"
            }
        )?;
    }
    if let Some(why) = &r.firmware_missing {
        writeln!(t, "| firmware | | not run: {why} |")?;
    }
    if let Some(d) = &r.demos {
        writeln!(
            t,
            "\nThe expert that recorded the demonstrations scored {:.3} on their seeds ({} of {} \
             episodes successful and kept, {} steps). A random controller scores about 0.08.\n",
            d.result.expert_score, d.result.expert_successes, d.result.episodes, d.result.steps
        )?;
    }
    writeln!(t, "## Quick settings\n")?;
    writeln!(
        t,
        "- demonstrations: {} expert episodes (seeds 0..{}), failures dropped",
        o.demos,
        o.demos - 1
    )?;
    writeln!(
        t,
        "- training: `edge` preset (plain conv trunk 16/32/32/64, U-Net 32/64/128, k 5), \
         Crossway Design A decoder (alpha 0.1, 32x32 reconstruction), {} steps of batch {}, \
         AdamW lr {:e} with {} warmup steps and cosine decay, EMA weights exported \
         (`{}/run/config.toml` has every value)",
        o.train_steps,
        o.batch_size,
        o.lr,
        o.train_config()?.train.warmup_steps,
        dir.display()
    )?;
    writeln!(
        t,
        "- int8: post-training quantization calibrated on {} training windows (encoder and \
         U-Net convolutions in int8)",
        o.calib
    )?;
    writeln!(
        t,
        "- evaluation: diffusion_policy's runner (2 observation frames, 8 actions per call, 300 \
         steps), {} seeds; sweep on the first {} seeds",
        o.eval_episodes, o.sweep_episodes
    )?;
    writeln!(
        t,
        "\nThis is a run sized to finish in under 30 minutes on 2 CPU cores, not a trained \
         policy: the paper trains for thousands of epochs on a GPU. `configs/edge.toml` with \
         `crossway train` is the full-length run.\n"
    )?;
    writeln!(t, "## Training\n")?;
    if let Some(tr) = &r.train {
        writeln!(
            t,
            "{} steps: loss {:.4} -> {:.4} (diffusion {:.4}{}).\n",
            tr.result.steps,
            tr.result.first_loss,
            tr.result.last_loss,
            tr.result.last_diffusion,
            tr.result
                .last_recon_image
                .map_or(String::new(), |v| format!(", image reconstruction {v:.4}"))
        )?;
    }
    writeln!(t, "![loss curves](run/loss.png)\n")?;
    writeln!(
        t,
        "Validation frames (top) and the state decoder's reconstructions from the U-Net's \
         intersection (bottom):\n\n![reconstructions](run/reconstruction.png)\n"
    )?;
    writeln!(t, "## Rollouts (seed 100000)\n")?;
    writeln!(
        t,
        "| f32 | int8 |\n|---|---|\n| ![f32](eval-f32/episode_100000.gif) | ![int8](eval-int8/episode_100000.gif) |\n"
    )?;
    writeln!(
        t,
        "The planned action sequence is drawn over each frame; the bar is the coverage (green \
         at success). `eval-*/episodes.csv` has every episode.\n"
    )?;
    writeln!(t, "## Score against denoising steps (f32)\n")?;
    let mut pts: Vec<StepPoint> = r.sweep.iter().map(|e| StepPoint::of(&e.result)).collect();
    pts.sort_by_key(|p| p.steps);
    if !pts.is_empty() {
        score_vs_steps(
            &[("f32, DDIM".to_string(), pts.clone())],
            "Push-T score vs DDIM steps",
            &dir.join("score_vs_steps.png"),
        )?;
        writeln!(t, "![score vs steps](score_vs_steps.png)\n")?;
        writeln!(
            t,
            "| sampler | seeds | score (± 95% CI) | success rate |\n|---|---|---|---|"
        )?;
        for e in &r.sweep {
            writeln!(
                t,
                "| {} | {} | {:.3} ± {:.3} | {:.2} |",
                super::sampler_name(crossway_core::sampler::SamplerConfig {
                    kind: if e.result.scheduler == "ddpm" {
                        crossway_core::schedule::SchedulerKind::Ddpm
                    } else {
                        crossway_core::schedule::SchedulerKind::Ddim
                    },
                    steps: e.result.steps,
                }),
                e.result.summary.episodes,
                e.result.summary.score,
                e.result.summary.score_ci95,
                e.result.summary.success_rate
            )?;
        }
        writeln!(t)?;
    }
    if let Some(f) = fw("Cortex-M7") {
        let f = &f.result;
        writeln!(t, "## Firmware (int8, QEMU)\n")?;
        writeln!(
            t,
            "Instructions retired, counted by QEMU icount (not cycles): encoder {:.1} M, one \
             U-Net step {:.1} M, action chunk {:.3} G. The same ELF gives the same counts on the \
             Cortex-M4 machine. `firmware-sim/README.md` explains the measurement.\n",
            json_f64(f, &["instructions", "encoder"]).unwrap_or(0.0) / 1e6,
            json_f64(f, &["instructions", "unet_step"]).unwrap_or(0.0) / 1e6,
            json_f64(f, &["instructions", "action_chunk"]).unwrap_or(0.0) / 1e9,
        )?;
    }
    writeln!(t, "## Stages\n\n| stage | wall time (min:s) |\n|---|---|")?;
    let stages = dir.join("stages");
    let mut names: Vec<(std::time::SystemTime, String, f64)> = Vec::new();
    for e in std::fs::read_dir(&stages).with_context(|| format!("reading {}", stages.display()))? {
        let e = e?;
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(e.path())?)?;
        names.push((
            e.metadata()?.modified()?,
            e.path()
                .file_stem()
                .unwrap_or_default()
                .to_string_lossy()
                .into(),
            v["wall_s"].as_f64().unwrap_or(0.0),
        ));
    }
    names.sort_by(|a, b| a.0.cmp(&b.0).then_with(|| a.1.cmp(&b.1)));
    for (_, n, s) in names {
        writeln!(t, "| {n} | {} |", minutes(s))?;
    }
    let path = dir.join("report.md");
    write_atomic(&path, t.as_bytes())?;
    Ok(path)
}
