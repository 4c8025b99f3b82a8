//! The int8 image encoder: the graph of [`crate::encoder::encode_image`] over an int8 kernel
//! set, like [`crate::unet_int8`] for the U-Net.
//!
//! Integer: every trunk conv and the keypoint conv (int8 weights per output channel, int8
//! activations per tensor, int32 accumulators from an int32 bias), the max pool (on int8 codes),
//! the keypoint maps' requantization (Q31 multiplier and shift) and the spatial softmax's
//! exponent (a 256-entry table of `exp(-d s)` indexed by the distance to the map's maximum
//! code). In f32: GroupNorm and ReLU, read straight from the accumulators, the residual sums of
//! ResNet blocks, the softmax's weighted sums and the final `Linear(2 K, features)` (a few
//! thousand MACs). The low-dim state is normalized in f32 as in the f32 encoder.
//!
//! Blob records, in forward order (`q` = an activation's [`QParams`]), each record's fields
//! defined once by its type below (size, reader, writer):
//! - the crop: `q`;
//! - each trunk conv with its norm: [`ConvNorm`];
//! - each ResNet block's residual sum: `q`;
//! - the head: [`KeypointHead`].

use crate::config::for_each_trunk_conv;
use crate::config::{EncoderConfig, ImageEncoderConfig, PixelMap, Trunk, TRUNK_GROUP_CHANNELS};
use crate::cursor::{record, Blob, ParamStream, Q_LEN, TABLE_LEN};
use crate::encoder::{
    encode_image, ConvNormLayer, EncoderKernels, EncoderScratch, FeatureMap, PixelAffine,
};
use crate::error::{check_consumed, check_len as check, Error};
use crate::nn::Conv2dGeom;
use crate::nn::{
    self, conv2d_s8, conv2d_s8_scratch_len, group_norm_acc, max_pool_3s2, requantize_channels,
    spatial_softmax_s8, F32Slice, GroupNormParams, NormAct, QFilter, QTensor,
};
use crate::normalizer::Normalizer;
use crate::profile::{Op, Profiler};
use crate::quant::{CodeMap, QParams};
use crate::scratch::{Scratch, ScratchLen};

record! {
    /// A trunk convolution with its GroupNorm (and ReLU).
    ConvNorm, ConvNormOut (c_out, c_in, kernel) {
        /// The output's quantization.
        out: q,
        /// `(o, k, k, i)`, tap-major ([`crate::nn::conv2d_weights_tap_major`]).
        w: i8 [c_out * kernel * kernel * c_in],
        /// Per output channel, on the accumulator's scale (0 for bias-free convs).
        bias: i32 [c_out],
        /// Dequantization scale `s_x s_w` per output channel.
        scale: f32 [c_out],
        /// GroupNorm weight.
        gamma: f32 [c_out],
        /// GroupNorm bias.
        beta: f32 [c_out],
    }
}

record! {
    /// The keypoint head: the 1x1 keypoint conv, the spatial softmax, the f32 Linear.
    KeypointHead, KeypointHeadOut (keypoints, channels, features) {
        /// The keypoint maps' quantization.
        maps: q,
        /// `(K, C)`.
        w: i8 [keypoints * channels],
        /// Per keypoint, on the accumulator's scale.
        bias: i32 [keypoints],
        /// Q31 multiplier per keypoint.
        mult: i32 [keypoints],
        /// Shift per keypoint.
        shift: i32 [keypoints],
        /// `exp(-d s)` by the distance `d` to a map's maximum code.
        exp: f32 [TABLE_LEN],
        /// `(F, 2 K)`.
        fc_w: f32 [features * 2 * keypoints],
        /// `F` values.
        fc_b: f32 [features],
    }
}

/// Bytes of the int8 image-encoder blob for `img` (the layout in the module docs).
pub fn encoder_int8_blob_len(img: &ImageEncoderConfig) -> usize {
    // The crop's q, then the trunk's convs.
    let mut n = Q_LEN;
    for_each_trunk_conv(img, &mut |_, g, _| {
        n += ConvNorm::len(g.c_out, g.c_in, g.kernel);
        Ok::<(), ()>(())
    })
    .ok();
    // One residual-sum q per ResNet block.
    if let Trunk::ResNet18 = img.trunk {
        n += Q_LEN * 8;
    }
    let (c, _) = img.trunk_output();
    n + KeypointHead::len(img.keypoints as usize, c, img.feature_dim as usize)
}

/// int32 accumulators of the largest conv output (trunk or keypoint maps).
fn accumulators_len(img: &ImageEncoderConfig) -> usize {
    let (_, s) = img.trunk_output();
    img.max_activation_len().max(img.keypoints as usize * s * s)
}

/// Words of im2col scratch: the most any conv (trunk or keypoint 1x1) asks for.
fn columns_len(img: &ImageEncoderConfig) -> usize {
    let (c, side) = img.trunk_output();
    let keypoints = Conv2dGeom {
        c_in: c,
        c_out: img.keypoints as usize,
        kernel: 1,
        stride: 1,
        padding: 0,
    };
    let mut m = conv2d_s8_scratch_len(keypoints, side);
    for_each_trunk_conv(img, &mut |_, g, size_in| {
        m = m.max(conv2d_s8_scratch_len(g, size_in));
        Ok::<(), ()>(())
    })
    .ok();
    m
}

/// The int8 kernel set over an encoder blob read in place.
pub struct Int8EncoderKernels<'a, 's> {
    blob: Blob<'a>,
    pixels: PixelAffine,
    acc: &'s mut [i32],
    cols: &'s mut [i32],
    keypoints: usize,
    feature_dim: usize,
    prof: &'s mut dyn Profiler,
}

impl EncoderKernels for Int8EncoderKernels<'_, '_> {
    type Act = i8;
    type Q = QParams;

    fn rewind(&mut self) {
        self.blob.pos = 0;
    }

    fn load_crop(
        &mut self,
        frame: &[u8],
        frame_size: usize,
        crop: usize,
        top: usize,
        left: usize,
        x: &mut [i8],
    ) -> Result<QParams, Error> {
        let q = self.blob.q()?;
        self.prof.begin();
        for c in 0..3 {
            // One table per channel from pixel value to code: the f32 path's real value,
            // quantized (the three are equal for the symmetric map).
            let codes: [i8; 256] =
                core::array::from_fn(|p| q.quantize(self.pixels.apply(c, p as u8)));
            for yy in 0..crop {
                let row = &frame[((top + yy) * frame_size + left) * 3..];
                let dst = &mut x[(c * crop + yy) * crop..(c * crop + yy + 1) * crop];
                for (xx, d) in dst.iter_mut().enumerate() {
                    *d = codes[row[xx * 3 + c] as usize];
                }
            }
        }
        self.prof.end(Op::Crop, 0);
        Ok(q)
    }

    fn conv_norm(
        &mut self,
        x: FeatureMap<'_, i8, QParams>,
        layer: ConvNormLayer,
        y: &mut [i8],
    ) -> Result<QParams, Error> {
        // The bias lives in the int32 accumulator's record whether the f32 layer had one or not.
        let ConvNormLayer { geom: g, relu, .. } = layer;
        let s_in = x.side;
        let ConvNorm {
            out,
            w,
            bias,
            scale,
            gamma,
            beta,
        } = ConvNorm::read(&mut self.blob, g.c_out, g.c_in, g.kernel)?;
        let s_out = g.out_size(s_in);
        let plane = s_out * s_out;
        let n = g.c_out * plane;
        let acc = &mut self.acc[..n];
        self.prof.begin();
        let input = QTensor::new(x.values(), s_in, x.q.zero_point);
        conv2d_s8(g, input, QFilter::new(w, bias), acc, self.cols);
        let macs = n * g.c_in * g.kernel * g.kernel;
        self.prof.end(Op::Conv2d, macs as u64);
        self.prof.begin();
        let groups = g.c_out / TRUNK_GROUP_CHANNELS as usize;
        let y = &mut y[..n];
        let act = if relu {
            NormAct::Relu
        } else {
            NormAct::Identity
        };
        let norm = GroupNormParams {
            scale,
            channels: g.c_out,
            len: plane,
            groups,
            gamma,
            beta,
            act,
            out,
        };
        group_norm_acc(acc, &norm, y);
        self.prof.end(Op::GroupNorm, 0);
        Ok(out)
    }

    fn max_pool(&mut self, x: FeatureMap<'_, i8, QParams>, y: &mut [i8]) -> QParams {
        self.prof.begin();
        max_pool_3s2(x.data, x.channels, x.side, y);
        self.prof.end(Op::MaxPool, 0);
        x.q
    }

    fn add_relu(
        &mut self,
        y: &mut [i8],
        yq: QParams,
        shortcut: &[i8],
        sq: QParams,
        n: usize,
    ) -> Result<QParams, Error> {
        let out = self.blob.q()?;
        self.prof.begin();
        let (zy, zs) = (yq.zero_point as f32, sq.zero_point as f32);
        let my = CodeMap::new(yq.scale, -zy * yq.scale - zs * sq.scale, out);
        let ms = CodeMap::new(sq.scale, 0.0, out);
        let floor = out.zero_code();
        for (v, &s) in y[..n].iter_mut().zip(&shortcut[..n]) {
            *v = my.code2(*v as f32, &ms, s as f32).max(floor);
        }
        self.prof.end(Op::Residual, 0);
        Ok(out)
    }

    fn head(
        &mut self,
        x: FeatureMap<'_, i8, QParams>,
        maps: &mut [i8],
        coords: &mut [f32],
        out: &mut [f32],
    ) -> Result<(), Error> {
        let (channels, side) = (x.channels, x.side);
        let k = self.keypoints;
        let KeypointHead {
            maps: mq,
            w,
            bias,
            mult,
            shift,
            exp: table,
            fc_w,
            fc_b,
        } = KeypointHead::read(&mut self.blob, k, channels, self.feature_dim)?;
        let g = Conv2dGeom {
            c_in: channels,
            c_out: k,
            kernel: 1,
            stride: 1,
            padding: 0,
        };
        let plane = side * side;
        let acc = &mut self.acc[..k * plane];
        self.prof.begin();
        let input = QTensor::new(x.values(), side, x.q.zero_point);
        conv2d_s8(g, input, QFilter::new(w, bias), acc, self.cols);
        self.prof.end(Op::Conv2d, (k * plane * channels) as u64);
        self.prof.begin();
        let maps = &mut maps[..k * plane];
        requantize_channels(acc, plane, mult, shift, mq.zero_point, maps);
        self.prof.end(Op::Requantize, 0);
        self.prof.begin();
        spatial_softmax_s8(maps, k, side, table, coords);
        nn::linear(coords, fc_w, fc_b, out);
        for v in out.iter_mut() {
            *v = v.max(0.0);
        }
        self.prof.end(Op::Softmax, 0);
        Ok(())
    }
}

/// The int8 observation encoder: configuration, the f32 low-dim normalizer and the image blob.
#[derive(Clone, Debug)]
pub struct Int8Encoder<'a> {
    cfg: EncoderConfig,
    obs_normalizer: Option<Normalizer<'a>>,
    pixels: PixelAffine,
    blob: &'a [u8],
}

impl<'a> Int8Encoder<'a> {
    /// `normalizers` holds the f32 tensors of
    /// [`crate::params::for_each_encoder_normalizer_tensor`]: the low-dim `scale` then
    /// `offset` (2 `low_dim` values), then the pixel map's (6, if per channel); `blob` the image
    /// encoder's int8 parameters (empty without an image).
    pub fn new(
        cfg: EncoderConfig,
        normalizers: F32Slice<'a>,
        blob: &'a [u8],
    ) -> Result<Self, Error> {
        let d = cfg.low_dim as usize;
        check(
            "encoder normalizers",
            normalizers.len(),
            crate::params::encoder_normalizer_len(&cfg),
        )?;
        let expected = cfg.image.as_ref().map_or(0, encoder_int8_blob_len);
        check("int8 encoder parameters", blob.len(), expected)?;
        let obs_normalizer = (d > 0)
            .then(|| Normalizer::from_parts(normalizers.slice(0, d), normalizers.slice(d, d)));
        let map = cfg.image.as_ref().map_or(PixelMap::Symmetric, |i| i.pixels);
        let mut rest = ParamStream::new(normalizers.slice(2 * d, normalizers.len() - 2 * d));
        let pixels = PixelAffine::read(map, &mut rest)?;
        Ok(Int8Encoder {
            cfg,
            obs_normalizer,
            pixels,
            blob,
        })
    }

    /// The encoder's configuration.
    pub fn config(&self) -> &EncoderConfig {
        &self.cfg
    }

    /// Elements of the scratch one [`Int8Encoder::encode_frame`] needs (all 0 without an
    /// image encoder): the keypoint coordinates in f32, the trunk activations and keypoint
    /// maps in int8, the accumulators (the largest conv output) then the im2col columns in
    /// int32.
    pub fn scratch_len(&self) -> ScratchLen {
        match &self.cfg.image {
            None => ScratchLen::default(),
            Some(img) => ScratchLen {
                f32: 2 * img.keypoints as usize,
                i8: img.act_scratch_len(),
                i32: accumulators_len(img) + columns_len(img),
            },
        }
    }

    /// Encodes one frame like [`crate::encoder::Encoder::encode_frame`].
    pub fn encode_frame(
        &self,
        frame: &[u8],
        low_dim: &[f32],
        crop: Option<(usize, usize)>,
        out: &mut [f32],
        s: Scratch<'_>,
    ) -> Result<(), Error> {
        self.encode_frame_profiled(frame, low_dim, crop, out, s, &mut ())
    }

    /// [`Int8Encoder::encode_frame`], reporting each operation to `prof`.
    pub fn encode_frame_profiled(
        &self,
        frame: &[u8],
        low_dim: &[f32],
        crop: Option<(usize, usize)>,
        out: &mut [f32],
        s: Scratch<'_>,
        prof: &mut dyn Profiler,
    ) -> Result<(), Error> {
        let Some((img, image, crop)) = crate::encoder::frame_state(
            &self.cfg,
            self.obs_normalizer.as_ref(),
            low_dim,
            crop,
            out,
        )?
        else {
            return Ok(());
        };
        let need = self.scratch_len();
        s.check(need)?;
        let (act, coords) = (s.i8, s.f32);
        let (acc, cols) = s.i32[..need.i32].split_at_mut(accumulators_len(img));
        let mut k = Int8EncoderKernels {
            blob: Blob::new(self.blob),
            pixels: self.pixels,
            acc,
            cols,
            keypoints: img.keypoints as usize,
            feature_dim: img.feature_dim as usize,
            prof,
        };
        let scratch = EncoderScratch {
            act: &mut act[..need.i8],
            coords: &mut coords[..need.f32],
        };
        encode_image(img, &mut k, frame, crop, image, scratch)?;
        check_consumed(k.blob.remaining())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::vec::Vec;

    #[test]
    fn encoder_records_round_trip() {
        let (c_out, c_in, k) = (4, 3, 3);
        let w: Vec<i8> = (0..c_out * c_in * k * k)
            .map(|i| (i % 200) as i8 - 100)
            .collect();
        let bias: Vec<i32> = (0..c_out as i32).map(|i| i * 1_000_003 - 7).collect();
        let f = |at: f32| -> Vec<f32> { (0..c_out).map(|i| at + i as f32).collect() };
        let (scale, gamma, beta) = (f(0.5), f(-1.0), f(2.0));
        let out = QParams::from_range(-3.0, 1.0);
        let mut bytes = Vec::new();
        ConvNormOut {
            out,
            w: &w,
            bias: &bias,
            scale: &scale,
            gamma: &gamma,
            beta: &beta,
        }
        .write(c_out, c_in, k, &mut |b: &[u8]| bytes.extend_from_slice(b))
        .unwrap();
        assert_eq!(bytes.len(), ConvNorm::len(c_out, c_in, k));
        let r = ConvNorm::read(&mut Blob::new(&bytes), c_out, c_in, k).unwrap();
        assert_eq!(r.out, out);
        assert!((0..w.len()).all(|i| r.w.get(i) == w[i] as i32));
        assert!((0..c_out).all(|i| r.bias.get(i) == bias[i] && r.beta.get(i) == beta[i]));

        let (kp, ch, feat) = (2, 5, 3);
        let hw: Vec<i8> = (0..kp * ch).map(|i| i as i8 - 4).collect();
        let hv: Vec<i32> = (0..kp as i32).map(|i| -i - 1).collect();
        let exp: Vec<f32> = (0..TABLE_LEN).map(|d| -(d as f32)).collect();
        let fc_w: Vec<f32> = (0..feat * 2 * kp).map(|i| i as f32 * 0.5).collect();
        let fc_b = [9.0, 8.0, 7.0];
        bytes.clear();
        KeypointHeadOut {
            maps: out,
            w: &hw,
            bias: &hv,
            mult: &hv,
            shift: &hv,
            exp: &exp,
            fc_w: &fc_w,
            fc_b: &fc_b,
        }
        .write(kp, ch, feat, &mut |b: &[u8]| bytes.extend_from_slice(b))
        .unwrap();
        assert_eq!(bytes.len(), KeypointHead::len(kp, ch, feat));
        let r = KeypointHead::read(&mut Blob::new(&bytes), kp, ch, feat).unwrap();
        assert_eq!(r.exp.get(255), -255.0);
        assert_eq!(r.fc_b.get(2), 7.0);
        assert_eq!(r.fc_w.get(11), 5.5);
    }
}
