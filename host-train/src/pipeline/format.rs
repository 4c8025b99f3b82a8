//! Formatting shared by the reports of `quickstart` and `experiment`: sizes, durations, the
//! host, and the score-vs-steps plot.

use std::path::Path;

use anyhow::Result;
use plotters::prelude::*;

use super::stages::EvalResult;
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
