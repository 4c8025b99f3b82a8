//! The image encoder: its activation ranges over real frames, and its int8 blob.

use anyhow::{ensure, Result};
use crossway_core::config::ImageEncoderConfig;
use crossway_core::encoder::{
    encode_image, EncoderObserver, EncoderScratch, EncoderSite, F32EncoderKernels,
};
use crossway_core::encoder_int8::{ConvNormOut, KeypointHeadOut};
use crossway_core::nn::{conv2d_weights_tap_major, F32Slice};

use crate::{
    bias_i32, codes, dequantized, quantize_weights, requantization, BlobWriter, Calibration,
};

impl EncoderObserver for Calibration {
    type Q = u32;
    fn site(&mut self, site: EncoderSite<'_, u32>) -> u32 {
        match site {
            EncoderSite::Crop { out } => {
                self.next = 0;
                self.id(out)
            }
            EncoderSite::ConvNorm { out, .. } | EncoderSite::AddRelu { out, .. } => self.id(out),
            EncoderSite::Pool { input } => input,
            EncoderSite::Head { maps, .. } => self.id(maps),
        }
    }
}

impl EncoderObserver for &mut Calibration {
    type Q = u32;
    fn site(&mut self, site: EncoderSite<'_, u32>) -> u32 {
        EncoderObserver::site(&mut **self, site)
    }
}

/// Runs the f32 image encoder over `frames` (centre crops) recording every site's range.
pub fn calibrate_encoder(
    img: &ImageEncoderConfig,
    params: F32Slice<'_>,
    frames: &[&[u8]],
) -> Result<Calibration> {
    let mut cal = Calibration::default();
    let mut act = vec![0.0; img.act_scratch_len()];
    let mut coords = vec![0.0; 2 * img.keypoints as usize];
    let mut out = vec![0.0; img.feature_dim as usize];
    let c =
        crossway_core::encoder::centre_crop_offset(img.frame_size as usize, img.crop_size as usize);
    for (i, f) in frames.iter().enumerate() {
        let mut k = F32EncoderKernels::with_observer(img, params, &mut cal);
        let scratch = EncoderScratch {
            act: &mut act,
            coords: &mut coords,
        };
        encode_image(img, &mut k, f, (c, c), &mut out, scratch)
            .map_err(|e| anyhow::anyhow!("calibrating the encoder on frame {i}: {e}"))?;
    }
    ensure!(!cal.ranges.is_empty(), "encoder calibration saw no frame");
    Ok(cal)
}

struct EncoderEmitter<'c> {
    cal: &'c Calibration,
    ids: Calibration,
    blob: BlobWriter,
}

impl EncoderObserver for EncoderEmitter<'_> {
    type Q = u32;
    fn site(&mut self, site: EncoderSite<'_, u32>) -> u32 {
        let cal = self.cal;
        match site {
            EncoderSite::Crop { out } => {
                self.ids.next = 0;
                let id = self.ids.id(out);
                self.blob.q(cal.q(id));
                id
            }
            EncoderSite::ConvNorm {
                input,
                geom,
                w,
                b,
                gamma,
                beta,
                out,
            } => {
                let id = self.ids.id(out);
                // The int8 kernel reads trunk weights tap-major.
                let tap_major = |s: &[u8], d: &mut [u8]| conv2d_weights_tap_major(geom, s, d);
                let bias = |o: usize| b.map_or(0.0, |b| b.get(o));
                let d = dequantized(w, bias, cal.q(input), geom.c_out, Some(&tap_major));
                let (g, bt): (Vec<f32>, Vec<f32>) = (gamma.iter().collect(), beta.iter().collect());
                let r = ConvNormOut {
                    out: cal.q(id),
                    w: &d.w,
                    bias: &d.bias,
                    scale: &d.scale,
                    gamma: &g,
                    beta: &bt,
                };
                self.blob
                    .record(|o| r.write(geom.c_out, geom.c_in, geom.kernel, o));
                id
            }
            EncoderSite::Pool { input } => input,
            EncoderSite::AddRelu { out, .. } => {
                let id = self.ids.id(out);
                self.blob.q(cal.q(id));
                id
            }
            EncoderSite::Head {
                input,
                w,
                b,
                maps,
                fc_w,
                fc_b,
            } => {
                let id = self.ids.id(maps);
                let (xq, mq) = (cal.q(input), cal.q(id));
                let k = b.len();
                let per = w.len() / k;
                let (q, sw) = quantize_weights(w, k, per, |o, j| o * per + j);
                let bias: Vec<i32> = (0..k)
                    .map(|o| bias_i32(b.get(o), xq.scale * sw[o]))
                    .collect();
                let (mult, shift) = requantization(xq, &sw, mq);
                // exp((q - q_max) s) for q_max - q = d.
                let exp: Vec<f32> = (0..256).map(|d| (-(d as f32) * mq.scale).exp()).collect();
                let (fw, fb): (Vec<f32>, Vec<f32>) = (fc_w.iter().collect(), fc_b.iter().collect());
                let w = codes(&q);
                let r = KeypointHeadOut {
                    maps: mq,
                    w: &w,
                    bias: &bias,
                    mult: &mult,
                    shift: &shift,
                    exp: &exp,
                    fc_w: &fw,
                    fc_b: &fb,
                };
                self.blob.record(|o| r.write(k, per, fb.len(), o));
                id
            }
        }
    }
}

/// The int8 image-encoder blob, written by one f32 pass over `frame`.
pub fn encoder_blob(
    img: &ImageEncoderConfig,
    params: F32Slice<'_>,
    cal: &Calibration,
    frame: &[u8],
) -> Result<Vec<u8>> {
    let mut k = F32EncoderKernels::with_observer(
        img,
        params,
        EncoderEmitter {
            cal,
            ids: Calibration::default(),
            blob: BlobWriter::default(),
        },
    );
    let mut act = vec![0.0; img.act_scratch_len()];
    let mut coords = vec![0.0; 2 * img.keypoints as usize];
    let mut out = vec![0.0; img.feature_dim as usize];
    let c =
        crossway_core::encoder::centre_crop_offset(img.frame_size as usize, img.crop_size as usize);
    let scratch = EncoderScratch {
        act: &mut act,
        coords: &mut coords,
    };
    encode_image(img, &mut k, frame, (c, c), &mut out, scratch)
        .map_err(|e| anyhow::anyhow!("quantizing the encoder: {e}"))?;
    k.into_observer().blob.finish(
        "encoder blob",
        crossway_core::encoder_int8::encoder_int8_blob_len(img),
    )
}
