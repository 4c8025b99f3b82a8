//! A camera's mp4: its frames decoded in presentation order by FFmpeg (libdav1d for AV1, the
//! native H.264 and HEVC decoders) and converted to packed RGB the way LeRobot's decoders get
//! them (docs/lerobot.md, "LeRobot datasets": swscale, BT.601 limited range for untagged
//! streams).
//!
//! The decoder reads the whole file once, front to back, and copies each frame that a request
//! asks for straight into the caller's buffer: nothing but the requested frames is kept.

use std::path::Path;

use anyhow::{anyhow, bail, ensure, Context, Result};
use ffmpeg::codec::Id;
use ffmpeg::format::Pixel;
use ffmpeg::software::scaling;
use ffmpeg::util::frame::Video as Frame;
use ffmpeg_next as ffmpeg;

/// LeRobot's `tolerance_s`: a frame answers a query time when its presentation time is less
/// than this far from it.
pub const TOLERANCE_S: f64 = 1e-4;

/// The codecs LeRobot writes (`vcodec` "libsvtav1", "h264", "hevc").
const CODECS: [(Id, &str); 3] = [(Id::AV1, "av1"), (Id::H264, "h264"), (Id::HEVC, "hevc")];

/// One frame wanted from a video: its time in the file and the output slot it fills.
#[derive(Clone, Copy, Debug)]
pub struct FrameRequest {
    /// Seconds from the start of the file (the episode's `from_timestamp` plus the row's
    /// `timestamp`).
    pub time_s: f64,
    /// Index of the `height * width * 3` slot in the output buffer.
    pub slot: usize,
    /// For messages: the episode and the frame index within it.
    pub episode: u64,
    pub frame_index: u64,
}

/// What was found in a video besides the requested frames.
#[derive(Clone, Debug, PartialEq)]
pub struct VideoSummary {
    pub codec: &'static str,
    pub width: usize,
    pub height: usize,
    /// Presentation time of every decoded frame, in seconds, in order.
    pub pts_s: Vec<f64>,
}

/// Starts FFmpeg once per process (registering codecs is idempotent, but its log level is
/// set here: errors only, since every failure is reported as an error of ours).
fn init() -> Result<()> {
    static INIT: std::sync::Once = std::sync::Once::new();
    let mut failed = None;
    INIT.call_once(|| {
        if let Err(e) = ffmpeg::init() {
            failed = Some(e);
        }
        ffmpeg::util::log::set_level(ffmpeg::util::log::Level::Fatal);
    });
    match failed {
        Some(e) => Err(anyhow!("FFmpeg could not start: {e}")),
        None => Ok(()),
    }
}

/// Decodes `path` (the video of camera `key`), expecting `height x width` frames, and copies
/// the frame of each request into `out` (slots of `height * width * 3` bytes, HWC RGB).
/// `requests` must be sorted by time. Every request must be answered by a frame within
/// [`TOLERANCE_S`], or the error names the episode, the frame and the nearest frame's time.
pub fn decode_into(
    path: &Path,
    key: &str,
    (height, width): (usize, usize),
    requests: &[FrameRequest],
    out: &mut [u8],
) -> Result<VideoSummary> {
    init()?;
    let file = path.display();
    ensure!(path.is_file(), "{file}: the video of {key} is missing");
    let mut input = ffmpeg::format::input(path)
        .with_context(|| format!("{file}: not a video FFmpeg can open"))?;
    let stream = input
        .streams()
        .best(ffmpeg::media::Type::Video)
        .ok_or_else(|| anyhow!("{file}: no video stream (camera {key})"))?;
    let stream_index = stream.index();
    let time_base = f64::from(stream.time_base());
    let params = stream.parameters();
    let id = params.id();
    let codec = CODECS
        .iter()
        .find(|(c, _)| *c == id)
        .map(|(_, n)| *n)
        .ok_or_else(|| {
            anyhow!(
                "{file}: camera {key} is encoded as {}; LeRobot datasets are read in av1, h264 or hevc",
                id.name()
            )
        })?;
    ensure!(
        ffmpeg::decoder::find(id).is_some(),
        "{file}: this FFmpeg has no {codec} decoder (for AV1 it needs libdav1d)"
    );
    let mut decoder = ffmpeg::codec::context::Context::from_parameters(params)
        .and_then(|c| c.decoder().video())
        .with_context(|| format!("{file}: cannot open the {codec} decoder"))?;
    let (w, h) = (decoder.width() as usize, decoder.height() as usize);
    ensure!(
        (h, w) == (height, width),
        "{file}: camera {key} is {w}x{h} pixels, meta/info.json says {width}x{height}"
    );
    let mut scaler = scaling::Context::get(
        decoder.format(),
        decoder.width(),
        decoder.height(),
        Pixel::RGB24,
        decoder.width(),
        decoder.height(),
        scaling::Flags::BILINEAR,
    )
    .with_context(|| format!("{file}: no conversion from {:?} to RGB", decoder.format()))?;

    let frame_len = height * width * 3;
    let mut summary = VideoSummary {
        codec,
        width,
        height,
        pts_s: Vec::new(),
    };
    let mut next = 0usize;
    let (mut decoded, mut rgb) = (Frame::empty(), Frame::empty());
    // Takes each decoded frame: answers the requests it is within tolerance of, and fails
    // for a request it has passed without answering.
    let mut take = |decoder: &mut ffmpeg::decoder::Video,
                    summary: &mut VideoSummary|
     -> Result<()> {
        while decoder.receive_frame(&mut decoded).is_ok() {
            let ts = decoded.timestamp().or(decoded.pts()).ok_or_else(|| {
                anyhow!(
                    "{file}: frame {} of camera {key} has no timestamp",
                    summary.pts_s.len()
                )
            })?;
            let t = ts as f64 * time_base;
            let previous = summary.pts_s.last().copied();
            summary.pts_s.push(t);
            while let Some(r) = requests.get(next) {
                if (r.time_s - t).abs() < TOLERANCE_S {
                    scaler
                        .run(&decoded, &mut rgb)
                        .with_context(|| format!("{file}: converting the frame at {t:.4} s"))?;
                    let dst = &mut out[r.slot * frame_len..(r.slot + 1) * frame_len];
                    let stride = rgb.stride(0);
                    for (y, row) in dst.chunks_exact_mut(width * 3).enumerate() {
                        row.copy_from_slice(&rgb.data(0)[y * stride..y * stride + width * 3]);
                    }
                    next += 1;
                } else if r.time_s < t {
                    bail!(
                        "{file}: episode {} frame {} of {key} is at {:.6} s in the video, but no \
                         frame is within {TOLERANCE_S} s of it (the nearest are at {} and {t:.6} s): \
                         its timestamp is off the video's frame grid",
                        r.episode,
                        r.frame_index,
                        r.time_s,
                        previous.map_or("none".into(), |p| format!("{p:.6}")),
                    );
                } else {
                    break;
                }
            }
        }
        Ok(())
    };
    let mut packet = ffmpeg::Packet::empty();
    loop {
        match packet.read(&mut input) {
            Ok(()) => {}
            Err(ffmpeg::Error::Eof) => break,
            Err(e) => bail!(
                "{file}: the video of {key} is damaged after {} frames: {e}",
                summary.pts_s.len()
            ),
        }
        if packet.stream() != stream_index {
            continue;
        }
        decoder.send_packet(&packet).with_context(|| {
            format!(
                "{file}: the video of {key} does not decode after {} frames",
                summary.pts_s.len()
            )
        })?;
        take(&mut decoder, &mut summary)?;
    }
    decoder
        .send_eof()
        .with_context(|| format!("{file}: the video of {key} does not end cleanly"))?;
    take(&mut decoder, &mut summary)?;
    if let Some(r) = requests.get(next) {
        bail!(
            "{file}: the video of {key} ends after {} frames (last at {}), but episode {} frame {} \
             is at {:.6} s: the video has fewer frames than the data has rows",
            summary.pts_s.len(),
            summary.pts_s.last().map_or("none".into(), |p| format!("{p:.6} s")),
            r.episode,
            r.frame_index,
            r.time_s,
        );
    }
    Ok(summary)
}
