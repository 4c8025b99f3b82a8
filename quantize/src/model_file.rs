//! Whole model files: an f32 file in, its int8 file out (the U-Net, and the image encoder
//! when it has one), calibrated on conditions, windows or a dataset.

use anyhow::{ensure, Result};
use crossway_core::model_file::Model;
use crossway_core::policy::Policy;

use crate::{calibrate, calibrate_encoder, calibration_sampler, dataset_windows, encoder_blob};
use crate::{int8_blob, window_conds, Window};

/// The int8 model file of an f32 one with only the U-Net quantized (the encoder stays f32),
/// activation ranges calibrated on the U-Net conditions `conds` over every denoising step
/// (DDIM through all training timesteps).
pub fn quantize_model(f32_model: &[u8], conds: &[Vec<f32>]) -> Result<Vec<u8>> {
    let model = parse_f32(f32_model)?;
    let unet_blob = unet_blob_for(&model, conds)?;
    write_quantized(&model, &unet_blob, None)
}

/// The int8 model file of an f32 one, encoder and U-Net quantized: the encoder calibrated on
/// every frame of `windows`, the U-Net on their conditions over every denoising step.
pub fn quantize_policy(f32_model: &[u8], windows: &[Window]) -> Result<Vec<u8>> {
    let model = parse_f32(f32_model)?;
    let policy = policy_of(&model)?;
    quantize_parsed(&model, &policy, windows)
}

/// [`quantize_policy`] on a model already parsed, with its policy.
fn quantize_parsed(model: &Model<'_>, policy: &Policy<'_>, windows: &[Window]) -> Result<Vec<u8>> {
    let conds = window_conds(policy, windows)?;
    let unet_blob = unet_blob_for(model, &conds)?;
    let enc = model
        .encoder()
        .map_err(|e| anyhow::anyhow!("the f32 model's encoder: {e}"))?
        .ok_or_else(|| anyhow::anyhow!("the f32 model has no encoder"))?;
    let Some(img) = enc.config().image.clone() else {
        return write_quantized(model, &unet_blob, None);
    };
    let frames: Vec<&[u8]> = windows
        .iter()
        .flat_map(|w| w.frames.chunks(policy.frame_len()))
        .collect();
    let cal = calibrate_encoder(&img, enc.image_params(), &frames)?;
    let enc_blob = encoder_blob(&img, enc.image_params(), &cal, frames[0])?;
    write_quantized(model, &unet_blob, Some(&enc_blob))
}

/// The int8 model file of an f32 one, calibrated on `calib` windows of the replay buffer that
/// `data` names (its action key, low-dim keys and image key): the `crossway quantize` step,
/// which `crossway export --quantize int8` runs with a run's own data config.
pub fn quantize_on_dataset(
    f32_model: &[u8],
    data: &crossway_datasets::DataConfig,
    calib: usize,
) -> Result<Vec<u8>> {
    let model = parse_f32(f32_model)?;
    let policy = policy_of(&model)?;
    let buf = data.load_buffer(policy.frame_len() > 0)?;
    let windows = dataset_windows(&policy, &buf, &data.low_dim, calib)?;
    quantize_parsed(&model, &policy, &windows)
}

fn policy_of<'m>(model: &Model<'m>) -> Result<Policy<'m>> {
    Policy::new(model).map_err(|e| anyhow::anyhow!("the f32 model has no policy: {e}"))
}

fn parse_f32(bytes: &[u8]) -> Result<Model<'_>> {
    use crossway_core::model_file::WeightFormat;
    let model = Model::parse(bytes).map_err(|e| anyhow::anyhow!("the f32 model: {e}"))?;
    let h = model.header();
    ensure!(
        h.unet_weights == WeightFormat::F32 && h.encoder_weights == WeightFormat::F32,
        "the model is already quantized"
    );
    Ok(model)
}

fn unet_blob_for(model: &Model<'_>, conds: &[Vec<f32>]) -> Result<Vec<u8>> {
    let h = model.header();
    let unet = model.unet().map_err(|e| anyhow::anyhow!("{e}"))?;
    let schedule = model.schedule().map_err(|e| anyhow::anyhow!("{e}"))?;
    let all_steps = calibration_sampler(h.schedule.num_train_timesteps);
    let cal = calibrate(&h.unet, unet.params(), &schedule, conds, all_steps, 0)?;
    int8_blob(&h.unet, unet.params(), &cal)
}

/// Writes the int8 file: the f32 tensors it keeps (action normalizer, then the f32 encoder, or
/// only the encoder's normalizers beside an int8 encoder blob), then the blobs.
fn write_quantized(
    model: &Model<'_>,
    unet_blob: &[u8],
    encoder_blob: Option<&[u8]>,
) -> Result<Vec<u8>> {
    use crossway_core::model_file::{self, Configs, Int8Parts, TensorData};
    use crossway_core::params::{Layer, TensorName};
    let h = model.header();
    let mut keep = Vec::new();
    crossway_core::params::for_each_policy_tensor(
        &h.unet,
        h.encoder.as_ref(),
        &mut |name: TensorName, _| {
            let kept = encoder_blob.is_none()
                || matches!(
                    name.layer,
                    Layer::ActionNormalizer | Layer::ObsNormalizer | Layer::PixelNormalizer
                );
            keep.push(kept);
            Ok::<(), ()>(())
        },
    )
    .ok();
    let entries: Vec<_> = model
        .tensors()
        .zip(&keep)
        .filter(|(_, &k)| k)
        .map(|(e, _)| e)
        .collect();
    let values: Vec<Vec<f32>> = entries
        .iter()
        .map(|e| {
            model
                .tensor(e.name)
                .map(|t| t.iter().collect())
                .unwrap_or_default()
        })
        .collect();
    let shapes: Vec<Vec<u32>> = entries.iter().map(|e| e.shape.to_vec()).collect();
    let tensors: Vec<TensorData<'_>> = entries
        .iter()
        .enumerate()
        .map(|(i, e)| TensorData {
            name: e.name,
            shape: &shapes[i],
            data: &values[i],
        })
        .collect();
    let configs = Configs {
        unet: &h.unet,
        schedule: &h.schedule,
        policy: &h.policy,
        encoder: h.encoder.as_ref(),
        low_dim_layout: &h.low_dim_layout,
    };
    let parts = Int8Parts {
        encoder: encoder_blob,
        unet: unet_blob,
    };
    let mut out = vec![0u8; model_file::encoded_len_int8(&configs, &tensors, parts)?];
    model_file::write_int8(&configs, &tensors, parts, &mut out)?;
    Ok(out)
}
