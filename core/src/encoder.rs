//! The observation encoder (docs/model.md §2), written once as a graph over a kernel set
//! ([`EncoderKernels`]) like the U-Net: per frame, the low-dim state is normalized and placed
//! first, then the image features `ReLU(Linear(SpatialSoftmax(Conv1x1(trunk(crop)))))`.

use crate::config::{
    trunk_steps, EncoderConfig, ImageEncoderConfig, PixelMap, TrunkStep, TRUNK_GROUP_CHANNELS,
};
use crate::cursor::ParamStream;
use crate::error::{check_len as check, check_scratch, Error};
use crate::nn::{self, Conv2dGeom, F32Slice};
use crate::normalizer::Normalizer;

/// The operations the image-encoder graph needs, one implementation per number format.
/// Parameters are consumed in the order of [`crate::params::for_each_encoder_tensor`].
/// Activations are channel-major `(channels, side, side)`.
pub trait EncoderKernels {
    /// Activation element type.
    type Act: Copy;
    /// Encoding of one activation tensor (`()` in f32), passed in and returned like the
    /// U-Net's ([`crate::unet::UnetKernels::Q`]).
    type Q: Copy + Default;
    /// Rewinds the parameter stream to the first trunk layer.
    fn rewind(&mut self);
    /// Copies the `crop x crop` window at `(top, left)` of a `u8` HWC frame of side
    /// `frame_size` into `(3, crop, crop)` activations, mapping pixels `p` to `2 p / 255 - 1`.
    fn load_crop(
        &mut self,
        frame: &[u8],
        frame_size: usize,
        crop: usize,
        top: usize,
        left: usize,
        x: &mut [Self::Act],
    ) -> Result<Self::Q, Error>;
    /// `Conv2d -> GroupNorm(C / 16) -> ReLU (if `layer.relu`)` from `x` into `y`.
    fn conv_norm(
        &mut self,
        x: FeatureMap<'_, Self::Act, Self::Q>,
        layer: ConvNormLayer,
        y: &mut [Self::Act],
    ) -> Result<Self::Q, Error>;
    /// `MaxPool2d(3, stride 2, padding 1)` from `x` into `y`.
    fn max_pool(&mut self, x: FeatureMap<'_, Self::Act, Self::Q>, y: &mut [Self::Act]) -> Self::Q;
    /// `y = ReLU(y + shortcut)` over the first `n` elements.
    fn add_relu(
        &mut self,
        y: &mut [Self::Act],
        yq: Self::Q,
        shortcut: &[Self::Act],
        sq: Self::Q,
        n: usize,
    ) -> Result<Self::Q, Error>;
    /// `Conv2d(C, K, 1)` of the trunk's output `x` into `maps`, spatial softmax into `coords`
    /// (`2 K`), then `ReLU(Linear(2 K, feature_dim))` into `out`.
    fn head(
        &mut self,
        x: FeatureMap<'_, Self::Act, Self::Q>,
        maps: &mut [Self::Act],
        coords: &mut [f32],
        out: &mut [f32],
    ) -> Result<(), Error>;
}

/// A feature map as the trunk graph hands it to a kernel set: `channels` planes of
/// `side x side` values, channel-major, in the set's representation, with their encoding (the
/// image counterpart of [`crate::unet::Activation`]).
#[derive(Debug)]
pub struct FeatureMap<'a, A, Q> {
    /// At least `channels * side * side` values.
    pub data: &'a [A],
    /// The encoding of `data`.
    pub q: Q,
    /// Planes.
    pub channels: usize,
    /// Side of a plane.
    pub side: usize,
}

impl<A, Q: Copy> Clone for FeatureMap<'_, A, Q> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<A, Q: Copy> Copy for FeatureMap<'_, A, Q> {}

impl<'a, A, Q> FeatureMap<'a, A, Q> {
    /// `channels` planes of side `side` of `data`, encoded `q`.
    pub fn new(data: &'a [A], q: Q, channels: usize, side: usize) -> Self {
        FeatureMap {
            data,
            q,
            channels,
            side,
        }
    }

    /// The first `channels * side * side` values.
    pub fn values(&self) -> &'a [A] {
        &self.data[..self.channels * self.side * self.side]
    }
}

/// One `Conv2d -> GroupNorm -> activation` layer of the trunk.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvNormLayer {
    /// The convolution's geometry (`c_in` is the input's channels).
    pub geom: Conv2dGeom,
    /// The convolution has a bias (a plain trunk's stages).
    pub bias: bool,
    /// ReLU after the norm; identity when `false` (a basic block's second conv and shortcut).
    pub relu: bool,
}

/// The working memory of one [`encode_image`]: activations
/// ([`ImageEncoderConfig::act_scratch_len`] elements) and the keypoints' `2 K` coordinates.
#[derive(Debug)]
pub struct EncoderScratch<'s, A> {
    /// Activation elements: the trunk's buffers, then the keypoint maps.
    pub act: &'s mut [A],
    /// `2 K` f32 values.
    pub coords: &'s mut [f32],
}

/// Top-left corner of the centre crop (robomimic's `(size - crop) // 2`).
pub fn centre_crop_offset(frame_size: usize, crop: usize) -> usize {
    (frame_size - crop) / 2
}

/// Runs the image encoder on one frame: the crop at `(top, left)` (see [`centre_crop_offset`]),
/// the steps of [`trunk_steps`], then the keypoint head, into `out`.
pub fn encode_image<K: EncoderKernels>(
    img: &ImageEncoderConfig,
    k: &mut K,
    frame: &[u8],
    (top, left): (usize, usize),
    out: &mut [f32],
    scratch: EncoderScratch<'_, K::Act>,
) -> Result<(), Error> {
    let EncoderScratch { act, coords } = scratch;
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
    check_scratch(act.len(), img.act_scratch_len())?;
    k.rewind();
    let m = img.max_activation_len();
    let (mut x, rest) = act.split_at_mut(m);
    let (mut y, rest) = rest.split_at_mut(m);
    let (h, maps) = rest.split_at_mut(m * (img.trunk_buffers() - 2));
    let mut xq = k.load_crop(frame, fs, crop, top, left, &mut x[..3 * crop * crop])?;
    let (mut ch, mut side) = (3, crop);
    for step in trunk_steps(img) {
        match step {
            TrunkStep::ConvNorm {
                geom, side, bias, ..
            } => {
                let layer = ConvNormLayer {
                    geom,
                    bias,
                    relu: true,
                };
                xq = k.conv_norm(FeatureMap::new(x, xq, geom.c_in, side), layer, y)?;
            }
            TrunkStep::MaxPool { channels, side } => {
                xq = k.max_pool(FeatureMap::new(x, xq, channels, side), y);
            }
            TrunkStep::BasicBlock {
                conv1,
                conv2,
                shortcut,
                side,
                ..
            } => {
                let layer = |geom, relu| ConvNormLayer {
                    geom,
                    bias: false,
                    relu,
                };
                let input = FeatureMap::new(&*x, xq, conv1.c_in, side);
                let mid = conv1.out_size(side);
                let hq = k.conv_norm(input, layer(conv1, true), h)?;
                let yq = k.conv_norm(
                    FeatureMap::new(h, hq, conv2.c_in, mid),
                    layer(conv2, false),
                    y,
                )?;
                let n = conv2.c_out * mid * mid;
                xq = match shortcut {
                    Some(g) => {
                        let dq = k.conv_norm(input, layer(g, false), h)?;
                        k.add_relu(y, yq, h, dq, n)?
                    }
                    None => k.add_relu(y, yq, x, xq, n)?,
                };
            }
        }
        core::mem::swap(&mut x, &mut y);
        (ch, side) = step.output();
    }
    k.head(FeatureMap::new(x, xq, ch, side), maps, coords, out)
}

/// What the f32 encoder kernels computed at one quantization site, with the layer's
/// parameters and its inputs' ids (`Q`, assigned by the observer), in forward order (see
/// [`crate::unet::Site`]).
#[derive(Clone, Copy, Debug)]
pub enum EncoderSite<'e, Q> {
    /// The cropped, scaled frame.
    Crop {
        /// The crop as activations `(3, crop, crop)`, pixels mapped to `[-1, 1]`.
        out: &'e [f32],
    },
    /// A trunk conv with its GroupNorm (and ReLU): the block's output.
    ConvNorm {
        /// Id of the conv's input activations.
        input: Q,
        /// The conv's geometry.
        geom: Conv2dGeom,
        /// The conv weight `(c_out, c_in, kernel, kernel)`, as a little-endian view.
        w: F32Slice<'e>,
        /// The conv bias (`c_out` values); `None` for the bias-free ResNet-18 convs.
        b: Option<F32Slice<'e>>,
        /// The GroupNorm scale, `c_out` values.
        gamma: F32Slice<'e>,
        /// The GroupNorm shift, `c_out` values.
        beta: F32Slice<'e>,
        /// The output after GroupNorm (and ReLU where the layer has one),
        /// `(c_out, side, side)`.
        out: &'e [f32],
    },
    /// A max pool (its output is encoded like its input).
    Pool {
        /// Id of the pool's input; the output shares its encoding, so observers return it.
        input: Q,
    },
    /// A residual `ReLU(y + shortcut)`.
    AddRelu {
        /// Id of `y`, the basic block's second conv output (after its GroupNorm).
        y: Q,
        /// Id of the shortcut: the block's input, or its `1 x 1` shortcut conv's output.
        shortcut: Q,
        /// The block's output `(C, side, side)`.
        out: &'e [f32],
    },
    /// The keypoint conv (its maps before the softmax) and the Linear after the softmax.
    Head {
        /// Id of the trunk's output activations.
        input: Q,
        /// The keypoint conv's weight `(K, C)`, as a little-endian view.
        w: F32Slice<'e>,
        /// The keypoint conv's bias, `K` values.
        b: F32Slice<'e>,
        /// The keypoint maps `(K, side, side)`, before the spatial softmax.
        maps: &'e [f32],
        /// The Linear's weight `(feature_dim, 2 K)`, row-major.
        fc_w: F32Slice<'e>,
        /// The Linear's bias, `feature_dim` values.
        fc_b: F32Slice<'e>,
    },
}

/// Receives every [`EncoderSite`] of an f32 encoder pass, in order.
pub trait EncoderObserver {
    /// Whether sites are wanted at all (`false` lets the f32 path skip the extra work).
    const ACTIVE: bool = true;
    /// Id of one activation tensor, as the observer assigns them.
    type Q: Copy + Default;
    /// Records `site` and returns the id of its output tensor, which later sites quote as
    /// their inputs (the id returned for `Head` is ignored).
    fn site(&mut self, site: EncoderSite<'_, Self::Q>) -> Self::Q;
}

/// No observation (the normal f32 path).
impl EncoderObserver for () {
    const ACTIVE: bool = false;
    type Q = ();
    #[inline(always)]
    fn site(&mut self, _: EncoderSite<'_, ()>) {}
}

/// The pixel map of [`PixelMap`] with its values: `p` of channel `c` becomes
/// `(p / 255) scale[c] + offset[c]`, or exactly `2 (p / 255) - 1` when symmetric (the
/// trainer's own expression, so models trained here keep their bits).
#[derive(Clone, Copy, Debug)]
pub(crate) enum PixelAffine {
    Symmetric,
    PerChannel { scale: [f32; 3], offset: [f32; 3] },
}

impl PixelAffine {
    /// Reads `normalizer.pixels.{scale,offset}` from `params` when the map needs them.
    pub(crate) fn read(map: PixelMap, params: &mut ParamStream<'_>) -> Result<Self, Error> {
        Ok(match map {
            PixelMap::Symmetric => PixelAffine::Symmetric,
            PixelMap::PerChannel => {
                let (s, o) = (params.take(3)?, params.take(3)?);
                PixelAffine::PerChannel {
                    scale: core::array::from_fn(|c| s.get(c)),
                    offset: core::array::from_fn(|c| o.get(c)),
                }
            }
        })
    }

    /// The real value pixel `p` of channel `c` enters the trunk as.
    #[inline]
    pub(crate) fn apply(&self, c: usize, p: u8) -> f32 {
        match self {
            PixelAffine::Symmetric => p as f32 / 255.0 * 2.0 - 1.0,
            PixelAffine::PerChannel { scale, offset } => p as f32 / 255.0 * scale[c] + offset[c],
        }
    }
}

/// The f32 encoder kernel set over weights read in place, optionally reporting its sites.
#[derive(Debug)]
pub struct F32EncoderKernels<'a, O: EncoderObserver = ()> {
    params: ParamStream<'a>,
    start: ParamStream<'a>,
    keypoints: usize,
    feature_dim: usize,
    pixels: PixelMap,
    observer: O,
}

impl<'a> F32EncoderKernels<'a> {
    /// A kernel set for `img` over `params` (the image encoder's, in forward order, as
    /// [`Encoder::image_params`] gives them) that reports nothing.
    pub fn new(img: &ImageEncoderConfig, params: F32Slice<'a>) -> Self {
        F32EncoderKernels::with_observer(img, params, ())
    }
}

impl<'a, O: EncoderObserver> F32EncoderKernels<'a, O> {
    /// A kernel set that reports each site to `observer`.
    pub fn with_observer(img: &ImageEncoderConfig, params: F32Slice<'a>, observer: O) -> Self {
        let s = ParamStream::new(params);
        F32EncoderKernels {
            params: s,
            start: s,
            keypoints: img.keypoints as usize,
            feature_dim: img.feature_dim as usize,
            pixels: img.pixels,
            observer,
        }
    }
    /// Parameters the last pass left unread.
    pub fn remaining(&self) -> usize {
        self.params.remaining()
    }
    /// Gives back the observer, with what it recorded.
    pub fn into_observer(self) -> O {
        self.observer
    }
}

impl<O: EncoderObserver> EncoderKernels for F32EncoderKernels<'_, O> {
    type Act = f32;
    type Q = O::Q;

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
    ) -> Result<O::Q, Error> {
        let map = PixelAffine::read(self.pixels, &mut self.params)?;
        for c in 0..3 {
            for yy in 0..crop {
                let row = &frame[((top + yy) * frame_size + left) * 3..];
                let dst = &mut x[(c * crop + yy) * crop..(c * crop + yy + 1) * crop];
                for (xx, d) in dst.iter_mut().enumerate() {
                    *d = map.apply(c, row[xx * 3 + c]);
                }
            }
        }
        Ok(self.observer.site(EncoderSite::Crop { out: x }))
    }

    fn conv_norm(
        &mut self,
        x: FeatureMap<'_, f32, O::Q>,
        layer: ConvNormLayer,
        y: &mut [f32],
    ) -> Result<O::Q, Error> {
        let ConvNormLayer {
            geom: g,
            bias,
            relu,
        } = layer;
        let w = self.params.take(g.c_out * g.c_in * g.kernel * g.kernel)?;
        let b = if bias {
            Some(self.params.take(g.c_out)?)
        } else {
            None
        };
        let gamma = self.params.take(g.c_out)?;
        let beta = self.params.take(g.c_out)?;
        let s_out = g.out_size(x.side);
        let plane = s_out * s_out;
        let y = &mut y[..g.c_out * plane];
        nn::conv2d(g, x.values(), x.side, w, b, y);
        let groups = g.c_out / TRUNK_GROUP_CHANNELS as usize;
        if relu {
            nn::group_norm_act(y, g.c_out, plane, groups, gamma, beta, nn::relu);
        } else {
            nn::group_norm_act(y, g.c_out, plane, groups, gamma, beta, |v| v);
        }
        Ok(self.observer.site(EncoderSite::ConvNorm {
            input: x.q,
            geom: g,
            w,
            b,
            gamma,
            beta,
            out: y,
        }))
    }

    fn max_pool(&mut self, x: FeatureMap<'_, f32, O::Q>, y: &mut [f32]) -> O::Q {
        nn::max_pool_3s2(x.data, x.channels, x.side, y);
        self.observer.site(EncoderSite::Pool { input: x.q })
    }

    fn add_relu(
        &mut self,
        y: &mut [f32],
        yq: O::Q,
        shortcut: &[f32],
        sq: O::Q,
        n: usize,
    ) -> Result<O::Q, Error> {
        for (v, &s) in y[..n].iter_mut().zip(&shortcut[..n]) {
            *v = (*v + s).max(0.0);
        }
        Ok(self.observer.site(EncoderSite::AddRelu {
            y: yq,
            shortcut: sq,
            out: &y[..n],
        }))
    }

    fn head(
        &mut self,
        x: FeatureMap<'_, f32, O::Q>,
        maps: &mut [f32],
        coords: &mut [f32],
        out: &mut [f32],
    ) -> Result<(), Error> {
        let FeatureMap {
            q: xq,
            channels,
            side,
            ..
        } = x;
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
        nn::conv2d(g, x.values(), side, w, Some(b), maps);
        nn::spatial_softmax(maps, k, side, coords);
        let fc_w = self.params.take(self.feature_dim * 2 * k)?;
        let fc_b = self.params.take(self.feature_dim)?;
        nn::linear(coords, fc_w, fc_b, out);
        for v in out.iter_mut() {
            *v = v.max(0.0);
        }
        self.observer.site(EncoderSite::Head {
            input: xq,
            w,
            b,
            maps,
            fc_w,
            fc_b,
        });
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

    /// The encoder's configuration.
    pub fn config(&self) -> &EncoderConfig {
        &self.cfg
    }

    /// The image encoder's parameters in forward order (after the low-dim normalizer).
    pub fn image_params(&self) -> F32Slice<'a> {
        self.image_params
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
        let Some((img, image, crop)) =
            frame_state(&self.cfg, self.obs_normalizer.as_ref(), low_dim, crop, out)?
        else {
            return Ok(());
        };
        check_scratch(scratch.len(), self.scratch_len())?;
        let (act, coords) = scratch.split_at_mut(img.act_scratch_len());
        let coords = &mut coords[..2 * img.keypoints as usize];
        let mut k = F32EncoderKernels::new(img, self.image_params);
        encode_image(
            img,
            &mut k,
            frame,
            crop,
            image,
            EncoderScratch { act, coords },
        )?;
        crate::error::check_consumed(k.remaining())
    }
}

/// The part of encoding a frame both number formats share: writes the normalized low-dim
/// state at the head of `out` and returns the image configuration, the rest of `out` (the
/// image features) and the crop offset, or `None` for a model without an image encoder.
#[allow(clippy::type_complexity)]
pub(crate) fn frame_state<'c, 'o>(
    cfg: &'c EncoderConfig,
    normalizer: Option<&Normalizer<'_>>,
    low_dim: &[f32],
    crop: Option<(usize, usize)>,
    out: &'o mut [f32],
) -> Result<Option<(&'c ImageEncoderConfig, &'o mut [f32], (usize, usize))>, Error> {
    let d = cfg.low_dim as usize;
    check("low-dim observation", low_dim.len(), d)?;
    check("frame features", out.len(), cfg.frame_features())?;
    let (state, image) = out.split_at_mut(d);
    state.copy_from_slice(low_dim);
    if let Some(n) = normalizer {
        n.normalize(state);
    }
    let Some(img) = &cfg.image else {
        return Ok(None);
    };
    let c = centre_crop_offset(img.frame_size as usize, img.crop_size as usize);
    Ok(Some((img, image, crop.unwrap_or((c, c)))))
}
