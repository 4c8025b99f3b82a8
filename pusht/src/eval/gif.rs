//! Animated GIFs of recorded episodes: the reference's own rendering of the scene (goal, block,
//! agent, contacts) with the policy's planned action sequence drawn over it, as the paper's
//! figures draw it, and a coverage bar along the top edge.

use std::path::Path;

use anyhow::Result;
use image::codecs::gif::{GifEncoder, Repeat};
use image::{Delay, Frame as GifFrame, RgbaImage};

use super::Frame;
use crate::pusht::SUCCESS_COVERAGE;
use crate::render::{render_canvas_with_contacts, resize_linear, Canvas, Rgb, WINDOW_SIZE};

/// Planned actions fade from this colour (next) to the background along the horizon.
const PLAN_NEAR: Rgb = [220, 40, 40];
const PLAN_FAR: Rgb = [250, 180, 60];
const BAR_BACK: Rgb = [225, 225, 225];
const BAR_FILL: Rgb = [90, 120, 200];
const BAR_DONE: Rgb = [40, 170, 60];

fn mix(a: Rgb, b: Rgb, t: f64) -> Rgb {
    std::array::from_fn(|i| (a[i] as f64 * (1.0 - t) + b[i] as f64 * t).round() as u8)
}

/// One frame at `size` pixels.
pub fn draw(frame: &Frame, size: usize) -> Canvas {
    let mut cv =
        render_canvas_with_contacts(frame.agent, &frame.block, &frame.contacts, WINDOW_SIZE);
    if !frame.plan.is_empty() {
        let mut pts = vec![frame.agent];
        pts.extend_from_slice(&frame.plan);
        cv.polyline(&pts, 3, PLAN_NEAR);
        let n = frame.plan.len().max(2) - 1;
        for (i, p) in frame.plan.iter().enumerate() {
            cv.disc(*p, 5.0, mix(PLAN_NEAR, PLAN_FAR, i as f64 / n as f64));
        }
    }
    let cov = frame.coverage.clamp(0.0, 1.0);
    let colour = if frame.coverage > SUCCESS_COVERAGE {
        BAR_DONE
    } else {
        BAR_FILL
    };
    for y in 0..8 {
        for x in 0..WINDOW_SIZE as i32 {
            let filled = (x as f64) < cov * WINDOW_SIZE as f64;
            cv.set(x, y, if filled { colour } else { BAR_BACK });
        }
    }
    if size == WINDOW_SIZE {
        cv
    } else {
        resize_linear(&cv, size, size)
    }
}

/// Writes `frames` as a looping GIF at 10 frames per second (the control rate), the last frame
/// held for a second. Written to a temporary name and renamed, so a partial file never shows.
pub fn write(path: &Path, frames: &[Frame], size: usize) -> Result<()> {
    crossway_host_common::files::write_atomic_with(path, |tmp| {
        let file = std::fs::File::create(tmp)?;
        let mut enc = GifEncoder::new_with_speed(std::io::BufWriter::new(file), 10);
        enc.set_repeat(Repeat::Infinite)?;
        for (i, f) in frames.iter().enumerate() {
            let cv = draw(f, size);
            let rgba: Vec<u8> = cv
                .rgb
                .chunks(3)
                .flat_map(|p| [p[0], p[1], p[2], 255])
                .collect();
            let img =
                RgbaImage::from_raw(size as u32, size as u32, rgba).expect("canvas size matches");
            let ms = if i + 1 == frames.len() { 1000 } else { 100 };
            enc.encode_frame(GifFrame::from_parts(
                img,
                0,
                0,
                Delay::from_numer_denom_ms(ms, 1),
            ))?;
        }
        Ok(())
    })
}
