//! `crossway import`: tensors reported by name, both namings, normalizer sources.

use std::collections::HashMap;

use crossway_core::model_file::Model;
use crossway_core::params::{for_each_tensor, Layer, Naming};
use crossway_import::config_file::ConfigFile;
use crossway_import::{import, NormalizerSource, TensorMismatch};
use safetensors::tensor::TensorView;
use safetensors::Dtype;

const CONFIG: &str = r#"
[unet]
action_dim = 2
horizon = 8
down_dims = [8, 16]
kernel_size = 3
n_groups = 4
step_embed_dim = 8
global_cond_dim = 4
"#;

fn config(extra: &str) -> ConfigFile {
    toml::from_str(&format!("{extra}\n{CONFIG}")).unwrap()
}

/// A state dict for the config, in `naming`, with `prefix`, as (key, shape, f32 bytes).
fn state_dict(naming: Naming, prefix: &str) -> Vec<(String, Vec<usize>, Vec<u8>)> {
    let cfg = config("").unet_config().unwrap();
    let mut out = Vec::new();
    for_each_tensor(&cfg, &mut |name, shape| {
        if name.layer != Layer::ActionNormalizer {
            let n = shape.numel() as usize;
            let bytes = (0..n)
                .flat_map(|i| ((i % 7) as f32 * 0.01).to_le_bytes())
                .collect();
            out.push((
                format!("{prefix}{}", name.display(naming)),
                shape.dims().iter().map(|&d| d as usize).collect(),
                bytes,
            ));
        }
        Ok::<(), ()>(())
    })
    .unwrap();
    out
}

fn serialize(sd: &[(String, Vec<usize>, Vec<u8>)]) -> Vec<u8> {
    let views: HashMap<String, TensorView> = sd
        .iter()
        .map(|(k, s, b)| {
            (
                k.clone(),
                TensorView::new(Dtype::F32, s.clone(), b).unwrap(),
            )
        })
        .collect();
    safetensors::serialize(views, None).unwrap()
}

#[test]
fn both_namings_import_to_the_same_model() {
    let dp = import(
        &serialize(&state_dict(Naming::DiffusionPolicy, "model.")),
        &config(""),
        None,
        None,
    )
    .unwrap();
    let lr = import(
        &serialize(&state_dict(Naming::LeRobot, "diffusion.unet.")),
        &config(""),
        None,
        None,
    )
    .unwrap();
    assert_eq!(dp.naming, Naming::DiffusionPolicy);
    assert_eq!(lr.naming, Naming::LeRobot);
    assert_eq!(dp.prefix, "model.");
    assert_eq!(lr.prefix, "diffusion.unet.");
    assert_eq!(dp.model, lr.model);
    assert_eq!(dp.normalizer, NormalizerSource::Identity);
    Model::parse(&dp.model).unwrap();
    // A bare state dict (no prefix) works too.
    let bare = import(
        &serialize(&state_dict(Naming::DiffusionPolicy, "")),
        &config(""),
        None,
        None,
    )
    .unwrap();
    assert_eq!(bare.model, dp.model);
}

#[test]
fn missing_extra_and_misshaped_tensors_are_named() {
    let mut sd = state_dict(Naming::DiffusionPolicy, "model.");
    let missing = sd.remove(10).0;
    sd.push((
        "model.down_modules.7.0.residual_conv.weight".into(),
        vec![1],
        vec![0; 4],
    ));
    let (k, shape, _) = &mut sd[3];
    let misshaped = k.clone();
    shape.reverse();
    shape.push(1);
    let fixed: Vec<usize> = shape.clone();
    let n: usize = fixed.iter().product();
    sd[3].2 = vec![0; 4 * n];
    // Keys outside the prefix (encoder, normalizer) are ignored, not reported.
    sd.push(("obs_encoder.conv.weight".into(), vec![2], vec![0; 8]));
    let err = import(&serialize(&sd), &config(""), None, None).unwrap_err();
    let m = err
        .downcast_ref::<TensorMismatch>()
        .expect("a tensor mismatch");
    assert_eq!(m.missing, vec![missing.clone()]);
    assert_eq!(
        m.extra,
        vec!["model.down_modules.7.0.residual_conv.weight".to_string()]
    );
    assert_eq!(m.misshaped.len(), 1);
    assert_eq!(m.misshaped[0].0, misshaped);
    let text = err.to_string();
    assert!(
        text.contains(&missing) && text.contains(&misshaped),
        "{text}"
    );
}

#[test]
fn normalizer_from_config_or_state_dict() {
    let mut sd = state_dict(Naming::DiffusionPolicy, "model.");
    let f = |v: [f32; 2]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    sd.push((
        "normalizer.params_dict.action.scale".into(),
        vec![2],
        f([0.5, 0.25]),
    ));
    sd.push((
        "normalizer.params_dict.action.offset".into(),
        vec![2],
        f([-1.0, -2.0]),
    ));
    let r = import(&serialize(&sd), &config(""), None, None).unwrap();
    assert_eq!(
        r.normalizer,
        NormalizerSource::StateDict("normalizer.params_dict.action".into())
    );
    let m = Model::parse(&r.model).unwrap();
    assert_eq!(
        m.action_normalizer().scale().iter().collect::<Vec<_>>(),
        vec![0.5, 0.25]
    );
    let cfg: ConfigFile = toml::from_str(&format!(
        "{CONFIG}\n[normalizer]\naction_min = [0.0, 10.0]\naction_max = [4.0, 10.00001]\n"
    ))
    .unwrap();
    let r = import(&serialize(&sd), &cfg, None, None).unwrap();
    assert_eq!(r.normalizer, NormalizerSource::Config);
    let m = Model::parse(&r.model).unwrap();
    let n = m.action_normalizer();
    // 2 / (4 - 0) = 0.5; the second dimension is below range_eps: scale 1, offset -min.
    assert_eq!(n.scale().iter().collect::<Vec<_>>(), vec![0.5, 1.0]);
    assert_eq!(n.offset().iter().collect::<Vec<_>>(), vec![-1.0, -10.0]);
}

#[test]
fn an_inverted_or_non_finite_action_range_is_refused_by_key_and_dimension() {
    let sd = state_dict(Naming::DiffusionPolicy, "model.");
    let with = |n: &str| -> ConfigFile {
        toml::from_str(&format!("{CONFIG}\n[normalizer]\n{n}\n")).unwrap()
    };
    let err = import(
        &serialize(&sd),
        &with("action_min = [0.0, 500.0]\naction_max = [4.0, 10.0]"),
        None,
        None,
    )
    .unwrap_err();
    assert!(
        err.to_string()
            .contains("[normalizer] action_min[1] = 500 is above [normalizer] action_max[1] = 10"),
        "{err}"
    );
    let err = import(
        &serialize(&sd),
        &with("action_min = [0.0, nan]\naction_max = [4.0, 10.0]"),
        None,
        None,
    )
    .unwrap_err();
    assert!(
        err.to_string()
            .contains("[normalizer] action_min contains NaN"),
        "{err}"
    );
    let err = import(
        &serialize(&sd),
        &with("action_min = []\naction_max = []"),
        None,
        None,
    )
    .unwrap_err();
    assert!(
        err.to_string()
            .contains("[normalizer] action_min has 0 values, action_dim is 2"),
        "{err}"
    );
    // LeRobot's statistics in the state dict get the same check.
    let mut sd = state_dict(Naming::DiffusionPolicy, "model.");
    let f = |v: [f32; 2]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    sd.push((
        "unnormalize_outputs.buffer_action.min".into(),
        vec![2],
        f([0.0, 500.0]),
    ));
    sd.push((
        "unnormalize_outputs.buffer_action.max".into(),
        vec![2],
        f([4.0, 10.0]),
    ));
    let err = import(&serialize(&sd), &config(""), None, None).unwrap_err();
    assert!(
        err.to_string().contains(
            "unnormalize_outputs.buffer_action.min[1] = 500 is above \
             unnormalize_outputs.buffer_action.max[1] = 10"
        ),
        "{err}"
    );
}

#[test]
fn bad_inputs_get_clear_errors() {
    let err = import(b"not safetensors", &config(""), None, None).unwrap_err();
    assert!(err.to_string().contains("not a safetensors file"), "{err}");
    let bad: Result<ConfigFile, _> = toml::from_str("[unet]\naction_dim = 2\n");
    assert!(bad.unwrap_err().to_string().contains("horizon"));
    let cfg: ConfigFile = toml::from_str(&CONFIG.replace("horizon = 8", "horizon = 7")).unwrap();
    let err = cfg.unet_config().unwrap_err();
    assert!(
        err.to_string().contains("horizon 7 is not divisible by 2"),
        "{err}"
    );
}
