//! The observation encoder (model.md §2), written once as a graph over a kernel set
//! ([`EncoderKernels`]) like the U-Net: per frame, the low-dim state is normalized and placed
//! first, then the image features `ReLU(Linear(SpatialSoftmax(Conv1x1(trunk(crop)))))`.

use crate::config::{
    Conv2dGeom, EncoderConfig, ImageEncoderConfig, Trunk, RESNET18_STAGES, TRUNK_GROUP_CHANNELS,
};
use crate::error::{check_len as check, check_scratch, Error};
use crate::nn::{self, F32Slice};
use crate::normalizer::Normalizer;
use crate::params::resnet_pool_out;
use crate::unet::ParamStream;

/// The operations the image-encoder graph needs, one implementation per number format.
/// Parameters are consumed in the order of [`crate::params::for_each_encoder_tensor`].
/// Activations are channel-major `(channels, side, side)`.
pub trait EncoderKernels {
    type Act: Copy;
    /// Rewinds the parameter stream to the first trunk layer.
    fn rewind(&mut self);
    /// Copies the `crop x crop` window at `(top, left)` of a `u8` HWC frame of side
    /// `frame_size` into `(3, crop, crop)` activations, mapping pixels `p` to `2 p / 255 - 1`.
    #[allow(clippy::too_many_arguments)]
    fn load_crop(
        &mut self,
        frame: &[u8],
        frame_size: usize,
        crop: usize,
        top: usize,
        left: usize,
        x: &mut [Self::Act],
    );
    /// `Conv2d -> GroupNorm(C / 16) -> ReLU (if relu)`; the conv has a bias when `bias`.
    fn conv_norm(
        &mut self,
        x: &[Self::Act],
        g: Conv2dGeom,
        s_in: usize,
        y: &mut [Self::Act],
        bias: bool,
        relu: bool,
    ) -> Result<(), Error>;
    /// `MaxPool2d(3, stride 2, padding 1)`.
    fn max_pool(&mut self, x: &[Self::Act], channels: usize, s_in: usize, y: &mut [Self::Act]);
    /// `y = ReLU(y + shortcut)` over the first `n` elements.
    fn add_relu(&mut self, y: &mut [Self::Act], shortcut: &[Self::Act], n: usize);
    /// `Conv2d(C, K, 1)` into `maps`, spatial softmax into `coords` (`2 K`), then
    /// `ReLU(Linear(2 K, feature_dim))` into `out`.
    #[allow(clippy::too_many_arguments)]
    fn head(
        &mut self,
        x: &[Self::Act],
        channels: usize,
        side: usize,
        maps: &mut [Self::Act],
        coords: &mut [f32],
        out: &mut [f32],
    ) -> Result<(), Error>;
}

/// Top-left corner of the centre crop (robomimic's `(size - crop) // 2`).
pub fn centre_crop_offset(frame_size: usize, crop: usize) -> usize {
    (frame_size - crop) / 2
}

/// Runs the image encoder on one frame. `act` needs [`image_act_scratch_len`] elements,
/// `coords` `2 K`. `top`/`left` place the crop (see [`centre_crop_offset`]).
#[allow(clippy::too_many_arguments)]
pub fn encode_image<K: EncoderKernels>(
    img: &ImageEncoderConfig,
    k: &mut K,
    frame: &[u8],
    top: usize,
    left: usize,
    out: &mut [f32],
    act: &mut [K::Act],
    coords: &mut [f32],
) -> Result<(), Error> {
    let fs = img.frame_size as usize;
    let crop = img.crop_size as usize;
    check("frame", frame.len(), 3 * fs * fs)?;
    check("image features", out.len(), img.feature_dim as usize)?;
    check(
        "keypoint coordinates",
        coords.len(),
        2 * img.keypoints as usize,
    )?;
    if top + crop > fs || left + crop > fs {
        return Err(Error::BufferLength {
            what: "crop offset",
            expected: fs - crop,
            got: top.max(left),
        });
    }
    check_scratch(act.len(), image_act_scratch_len(img))?;
    k.rewind();
    let m = img.max_activation_len();
    let (mut x, rest) = act.split_at_mut(m);
    let (mut y, rest) = rest.split_at_mut(m);
    k.load_crop(frame, fs, crop, top, left, &mut x[..3 * crop * crop]);
    let mut side = crop;
    let mut ch = 3;
    let maps = match &img.trunk {
        Trunk::Plain {
            widths,
            strides,
            kernel_size,
        } => {
            for (&w, &s) in widths.iter().zip(strides) {
                let g = Conv2dGeom {
                    c_in: ch,
                    c_out: w as usize,
                    kernel: *kernel_size as usize,
                    stride: s as usize,
                    padding: *kernel_size as usize / 2,
                };
                k.conv_norm(x, g, side, y, true, true)?;
                core::mem::swap(&mut x, &mut y);
                side = g.out_size(side);
                ch = g.c_out;
            }
            rest
        }
        Trunk::ResNet18 => {
            let (h, maps) = rest.split_at_mut(m);
            let stem = Conv2dGeom {
                c_in: 3,
                c_out: 64,
                kernel: 7,
                stride: 2,
                padding: 3,
            };
            k.conv_norm(x, stem, side, y, false, true)?;
            side = stem.out_size(side);
            k.max_pool(y, 64, side, x);
            side = resnet_pool_out(side);
            ch = 64;
            for &(w, stride) in RESNET18_STAGES.iter() {
                let w = w as usize;
                for block in 0..2 {
                    let s = if block == 0 { stride as usize } else { 1 };
                    let g1 = Conv2dGeom {
                        c_in: ch,
                        c_out: w,
                        kernel: 3,
                        stride: s,
                        padding: 1,
                    };
                    let out_side = g1.out_size(side);
                    k.conv_norm(x, g1, side, h, false, true)?;
                    let g2 = Conv2dGeom {
                        c_in: w,
                        stride: 1,
                        ..g1
                    };
                    k.conv_norm(h, g2, out_side, y, false, false)?;
                    let n = w * out_side * out_side;
                    if s != 1 || ch != w {
                        let gd = Conv2dGeom {
                            kernel: 1,
                            padding: 0,
                            ..g1
                        };
                        k.conv_norm(x, gd, side, h, false, false)?;
                        k.add_relu(y, h, n);
                    } else {
                        k.add_relu(y, x, n);
                    }
                    core::mem::swap(&mut x, &mut y);
                    side = out_side;
                    ch = w;
                }
            }
            maps
        }
    };
    k.head(x, ch, side, maps, coords, out)
}

/// Activation elements [`encode_image`] needs (trunk buffers and keypoint maps).
pub fn image_act_scratch_len(img: &ImageEncoderConfig) -> usize {
    let (_, s) = img.trunk_output();
    let bufs = match img.trunk {
        Trunk::Plain { .. } => 2,
        Trunk::ResNet18 => 3,
    };
    bufs * img.max_activation_len() + img.keypoints as usize * s * s
}

/// The f32 encoder kernel set over weights read in place.
#[derive(Clone, Copy, Debug)]
pub struct F32EncoderKernels<'a> {
    params: ParamStream<'a>,
    start: ParamStream<'a>,
    keypoints: usize,
    feature_dim: usize,
}

impl<'a> F32EncoderKernels<'a> {
    pub fn new(img: &ImageEncoderConfig, params: F32Slice<'a>) -> Self {
        let s = ParamStream::new(params);
        F32EncoderKernels {
            params: s,
            start: s,
            keypoints: img.keypoints as usize,
            feature_dim: img.feature_dim as usize,
        }
    }
    /// Parameters the last pass left unread.
    pub fn remaining(&self) -> usize {
        self.params.remaining()
    }
}

impl EncoderKernels for F32EncoderKernels<'_> {
    type Act = f32;

    fn rewind(&mut self) {
        self.params = self.start;
    }

    fn load_crop(
        &mut self,
        frame: &[u8],
        frame_size: usize,
        crop: usize,
        top: usize,
        left: usize,
        x: &mut [f32],
    ) {
        for c in 0..3 {
            for yy in 0..crop {
                let row = &frame[((top + yy) * frame_size + left) * 3..];
                let dst = &mut x[(c * crop + yy) * crop..(c * crop + yy + 1) * crop];
                for (xx, d) in dst.iter_mut().enumerate() {
                    *d = row[xx * 3 + c] as f32 / 255.0 * 2.0 - 1.0;
                }
            }
        }
    }

    fn conv_norm(
        &mut self,
        x: &[f32],
        g: Conv2dGeom,
        s_in: usize,
        y: &mut [f32],
        bias: bool,
        relu: bool,
    ) -> Result<(), Error> {
        let w = self.params.take(g.c_out * g.c_in * g.kernel * g.kernel)?;
        let b = if bias {
            Some(self.params.take(g.c_out)?)
        } else {
            None
        };
        let gamma = self.params.take(g.c_out)?;
        let beta = self.params.take(g.c_out)?;
        let s_out = g.out_size(s_in);
        let plane = s_out * s_out;
        let y = &mut y[..g.c_out * plane];
        nn::conv2d(g, &x[..g.c_in * s_in * s_in], s_in, w, b, y);
        let groups = g.c_out / TRUNK_GROUP_CHANNELS as usize;
        if relu {
            nn::group_norm_act(y, g.c_out, plane, groups, gamma, beta, nn::relu);
        } else {
            nn::group_norm_act(y, g.c_out, plane, groups, gamma, beta, |v| v);
        }
        Ok(())
    }

    fn max_pool(&mut self, x: &[f32], channels: usize, s_in: usize, y: &mut [f32]) {
        nn::max_pool_3s2(x, channels, s_in, y);
    }

    fn add_relu(&mut self, y: &mut [f32], shortcut: &[f32], n: usize) {
        for (v, &s) in y[..n].iter_mut().zip(&shortcut[..n]) {
            *v = (*v + s).max(0.0);
        }
    }

    fn head(
        &mut self,
        x: &[f32],
        channels: usize,
        side: usize,
        maps: &mut [f32],
        coords: &mut [f32],
        out: &mut [f32],
    ) -> Result<(), Error> {
        let k = self.keypoints;
        let g = Conv2dGeom {
            c_in: channels,
            c_out: k,
            kernel: 1,
            stride: 1,
            padding: 0,
        };
        let w = self.params.take(k * channels)?;
        let b = self.params.take(k)?;
        let maps = &mut maps[..k * side * side];
        nn::conv2d(g, &x[..channels * side * side], side, w, Some(b), maps);
        nn::spatial_softmax(maps, k, side, coords);
        let w = self.params.take(self.feature_dim * 2 * k)?;
        let b = self.params.take(self.feature_dim)?;
        nn::linear(coords, w, b, out);
        for v in out.iter_mut() {
            *v = v.max(0.0);
        }
        Ok(())
    }
}

/// The f32 observation encoder: configuration, low-dim normalizer and image weights in place.
#[derive(Clone, Debug)]
pub struct Encoder<'a> {
    cfg: EncoderConfig,
    obs_normalizer: Option<Normalizer<'a>>,
    image_params: F32Slice<'a>,
}

impl<'a> Encoder<'a> {
    /// `params` holds exactly the tensors of [`crate::params::for_each_encoder_tensor`], in order.
    pub fn new(cfg: EncoderConfig, params: F32Slice<'a>) -> Result<Self, Error> {
        let mut expected = 0u64;
        let _ = crate::params::for_each_encoder_tensor(&cfg, &mut |_, s| {
            expected += s.numel();
            Ok::<(), ()>(())
        });
        check("encoder parameters", params.len(), expected as usize)?;
        let d = cfg.low_dim as usize;
        let (obs_normalizer, image_params) = if d > 0 {
            let n = Normalizer::from_parts(params.slice(0, d), params.slice(d, d));
            (Some(n), params.slice(2 * d, params.len() - 2 * d))
        } else {
            (None, params)
        };
        Ok(Encoder {
            cfg,
            obs_normalizer,
            image_params,
        })
    }

    pub fn config(&self) -> &EncoderConfig {
        &self.cfg
    }

    /// The low-dim observation normalizer, if the policy has low-dim state.
    pub fn obs_normalizer(&self) -> Option<Normalizer<'a>> {
        self.obs_normalizer
    }

    /// f32 elements of scratch one [`Encoder::encode_frame`] needs.
    pub fn scratch_len(&self) -> usize {
        self.cfg.scratch_len()
    }

    /// Encodes one frame into `out` ([`EncoderConfig::frame_features`] values): `low_dim` is
    /// the raw (unnormalized) state, `frame` the `u8` HWC image (ignored without an image
    /// encoder), cropped at `crop` or centred when `None`.
    pub fn encode_frame(
        &self,
        frame: &[u8],
        low_dim: &[f32],
        crop: Option<(usize, usize)>,
        out: &mut [f32],
        scratch: &mut [f32],
    ) -> Result<(), Error> {
        let d = self.cfg.low_dim as usize;
        check("low-dim observation", low_dim.len(), d)?;
        check("frame features", out.len(), self.cfg.frame_features())?;
        let (state, image) = out.split_at_mut(d);
        state.copy_from_slice(low_dim);
        if let Some(n) = &self.obs_normalizer {
            n.normalize(state);
        }
        let Some(img) = &self.cfg.image else {
            return Ok(());
        };
        check_scratch(scratch.len(), self.scratch_len())?;
        let (act, coords) = scratch.split_at_mut(image_act_scratch_len(img));
        let coords = &mut coords[..2 * img.keypoints as usize];
        let c = centre_crop_offset(img.frame_size as usize, img.crop_size as usize);
        let (top, left) = crop.unwrap_or((c, c));
        let mut k = F32EncoderKernels::new(img, self.image_params);
        encode_image(img, &mut k, frame, top, left, image, act, coords)?;
        crate::error::check_consumed(k.remaining())
    }
}
