//! Formatting shared by the reports of `quickstart` and `experiment`: sizes, durations, the
//! host, and the score-vs-steps plot.

use std::path::Path;

use anyhow::Result;
use plotters::prelude::*;

use super::stages::EvalResult;
use crossway_train::train::figures::font_available;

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
    let series: Vec<(String, Vec<PlotPoint>)> = series
        .iter()
        .map(|(label, pts)| {
            let pts = pts
                .iter()
                .map(|p| PlotPoint {
                    x: p.steps as f64,
                    y: p.score,
                    err: p.ci95,
                    apart: p.ddpm,
                })
                .collect();
            (label.clone(), pts)
        })
        .collect();
    let max_steps = series
        .iter()
        .flat_map(|(_, p)| p)
        .map(|p| p.x)
        .reduce(f64::max)
        .unwrap_or(16.0)
        .max(2.0);
    plot_scores(
        &series,
        &Axes {
            title,
            x_desc: "denoising steps per action chunk",
            x_range: (0.8, max_steps * 1.3),
            log_x: true,
        },
        out,
    )
}

/// Plots Push-T score against training steps: one line per variant, each point with its error
/// bar (the spread over training seeds), and dashed grey lines for reference curves measured
/// elsewhere (no error bars: their spread is not known here).
pub fn score_vs_training(
    series: &[(String, Vec<PlotPoint>)],
    references: &[(String, Vec<(f64, f64)>)],
    x_desc: &str,
    title: &str,
    out: &Path,
) -> Result<()> {
    let max = series
        .iter()
        .flat_map(|(_, p)| p.iter().map(|p| p.x))
        .chain(references.iter().flat_map(|(_, p)| p.iter().map(|p| p.0)))
        .fold(1.0f64, f64::max);
    plot_scores_with(
        series,
        references,
        &Axes {
            title,
            x_desc,
            x_range: (0.0, max * 1.05),
            log_x: false,
        },
        out,
    )
}

/// Plots Push-T score against the number of demonstrations, log-scaled: one line per set of
/// trainer overrides, each point with its error bar (the spread over training seeds).
pub fn score_vs_demos(series: &[(String, Vec<PlotPoint>)], title: &str, out: &Path) -> Result<()> {
    let xs = series.iter().flat_map(|(_, p)| p).map(|p| p.x.max(1.0));
    let (lo, hi) = xs.fold((f64::INFINITY, 1.0f64), |(lo, hi), x| {
        (lo.min(x), hi.max(x))
    });
    plot_scores(
        series,
        &Axes {
            title,
            x_desc: "demonstrations (finished expert episodes)",
            x_range: (lo.min(hi) * 0.8, hi * 1.25),
            log_x: true,
        },
        out,
    )
}

/// One point of a score plot.
#[derive(Clone, Copy, Debug)]
pub struct PlotPoint {
    pub x: f64,
    pub y: f64,
    /// Half-length of the error bar.
    pub err: f64,
    /// Drawn apart, as a square, instead of joined to the line.
    pub apart: bool,
}

struct Axes<'a> {
    title: &'a str,
    x_desc: &'a str,
    x_range: (f64, f64),
    log_x: bool,
}

fn plot_scores(series: &[(String, Vec<PlotPoint>)], axes: &Axes, out: &Path) -> Result<()> {
    plot_scores_with(series, &[], axes, out)
}

fn plot_scores_with(
    series: &[(String, Vec<PlotPoint>)],
    references: &[(String, Vec<(f64, f64)>)],
    axes: &Axes,
    out: &Path,
) -> Result<()> {
    let hi = series
        .iter()
        .flat_map(|(_, p)| p.iter().map(|p| p.y + p.err))
        .chain(references.iter().flat_map(|(_, p)| p.iter().map(|p| p.1)))
        .fold(0.0f64, f64::max)
        .clamp(0.1, 1.0);
    let y_range = 0f64..(hi * 1.15).min(1.05);
    crossway_host_common::files::write_atomic_with(out, |tmp| {
        let root = BitMapBackend::new(tmp, (760, 460)).into_drawing_area();
        root.fill(&WHITE)?;
        let text = font_available();
        let mut chart = ChartBuilder::on(&root);
        chart.margin(16);
        if text {
            chart
                .caption(axes.title, ("sans-serif", 20))
                .x_label_area_size(40)
                .y_label_area_size(56);
        }
        let (x0, x1) = axes.x_range;
        if axes.log_x {
            let mut chart = chart.build_cartesian_2d((x0..x1).log_scale(), y_range)?;
            draw_scores(&mut chart, series, references, axes, text)?;
        } else {
            let mut chart = chart.build_cartesian_2d(x0..x1, y_range)?;
            draw_scores(&mut chart, series, references, axes, text)?;
        }
        root.present()?;
        Ok(())
    })
}

fn draw_scores<'a, DB, X>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<X, plotters::coord::types::RangedCoordf64>>,
    series: &[(String, Vec<PlotPoint>)],
    references: &[(String, Vec<(f64, f64)>)],
    axes: &Axes,
    text: bool,
) -> Result<()>
where
    DB: DrawingBackend + 'a,
    DB::ErrorType: 'static,
    X: Ranged<ValueType = f64> + plotters::coord::ranged1d::ValueFormatter<f64>,
{
    if text {
        chart
            .configure_mesh()
            .x_desc(axes.x_desc)
            .y_desc("Push-T score")
            .x_label_formatter(&|v| format!("{v:.0}"))
            .y_label_formatter(&|v| format!("{v:.2}"))
            .light_line_style(WHITE)
            .draw()?;
    }
    let colors = [BLUE, RED, GREEN, MAGENTA, CYAN, BLACK];
    for (i, (label, points)) in series.iter().enumerate() {
        let c = colors[i % colors.len()];
        let joined: Vec<(f64, f64)> = points
            .iter()
            .filter(|p| !p.apart)
            .map(|p| (p.x, p.y))
            .collect();
        let s = chart.draw_series(LineSeries::new(joined.clone(), c.stroke_width(2)))?;
        if text {
            s.label(label.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c));
        }
        chart.draw_series(
            joined
                .iter()
                .map(|&(x, y)| Circle::new((x, y), 4, c.filled())),
        )?;
        // Squares a few percent of the axis wide (log axes: a few percent of the value).
        let half_width = |x: f64| match axes.log_x {
            true => x * 0.04,
            false => (axes.x_range.1 - axes.x_range.0) * 0.006,
        };
        chart.draw_series(points.iter().filter(|p| p.apart).map(|p| {
            Rectangle::new(
                [
                    (p.x - half_width(p.x), p.y - 0.008),
                    (p.x + half_width(p.x), p.y + 0.008),
                ],
                c.filled(),
            )
        }))?;
        chart.draw_series(points.iter().map(|p| {
            PathElement::new(vec![(p.x, (p.y - p.err).max(0.0)), (p.x, p.y + p.err)], c)
        }))?;
    }
    let grey = RGBColor(110, 110, 110);
    for (label, points) in references {
        let line = DashedLineSeries::new(points.iter().copied(), 6, 4, grey.stroke_width(2));
        let s = chart.draw_series(line)?;
        if text {
            s.label(label.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], grey));
        }
        chart.draw_series(points.iter().map(|&(x, y)| {
            let (dx, dy) = match axes.log_x {
                true => (x * 0.03, 0.008),
                false => ((axes.x_range.1 - axes.x_range.0) * 0.005, 0.008),
            };
            Rectangle::new([(x - dx, y - dy), (x + dx, y + dy)], grey.filled())
        }))?;
    }
    if text {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
    }
    Ok(())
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
