//! Damaged or unsupported LeRobot checkpoints are refused before any work, by file, key and
//! dimension (the parity of a good one is `tests/tests/lerobot.rs`).

use std::path::{Path, PathBuf};

use crossway_import::lerobot::import_lerobot;
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};

fn fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/golden/fixtures/lerobot/policy")
}

/// The fixture's JSON and statistics files in a fresh directory, without the weights (every
/// check below fails before reading them).
fn copy() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for e in std::fs::read_dir(fixture()).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap();
        if name != "model.safetensors" {
            std::fs::copy(&p, dir.path().join(name)).unwrap();
        }
    }
    dir
}

fn edit_config(dir: &Path, f: impl FnOnce(&mut serde_json::Value)) {
    let p = dir.join("config.json");
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(&p, serde_json::to_vec(&v).unwrap()).unwrap();
}

/// Rewrites tensor `key` of the preprocessor's statistics with `values`.
fn edit_stat(dir: &Path, key: &str, values: &[f32]) {
    let p = dir.join("policy_preprocessor_step_3_normalizer_processor.safetensors");
    let bytes = std::fs::read(&p).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let new: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(n, t)| (n, t.shape().to_vec(), t.data().to_vec()))
        .collect();
    let t = owned.iter_mut().find(|(n, _, _)| n == key).unwrap();
    assert_eq!(t.2.len(), new.len(), "{key}");
    t.2 = new;
    let views: Vec<(String, TensorView)> = owned
        .iter()
        .map(|(n, s, d)| {
            (
                n.clone(),
                TensorView::new(Dtype::F32, s.clone(), d).unwrap(),
            )
        })
        .collect();
    std::fs::write(&p, safetensors::serialize(views, None).unwrap()).unwrap();
}

fn refused(dir: &Path) -> String {
    format!("{:#}", import_lerobot(dir, None).unwrap_err())
}

/// What is changed, the change to config.json, what the error must say.
type Case = (&'static str, fn(&mut serde_json::Value), &'static str);

#[test]
fn unsupported_policies_are_refused_by_their_key() {
    let cases: [Case; 6] = [
        (
            "type",
            |v| v["type"] = "act".into(),
            "`type` = \"act\": only LeRobot's diffusion policy",
        ),
        (
            "BatchNorm",
            |v| v["use_group_norm"] = false.into(),
            "`use_group_norm` = false: a BatchNorm backbone",
        ),
        (
            "backbone",
            |v| v["vision_backbone"] = "resnet50".into(),
            "`vision_backbone` = \"resnet50\"",
        ),
        (
            "two cameras",
            |v| {
                let cam = v["input_features"]["observation.image"].clone();
                v["input_features"]["observation.images.wrist"] = cam;
            },
            "`input_features` has 2 cameras (observation.image, observation.images.wrist)",
        ),
        (
            "environment state",
            |v| {
                v["input_features"]["observation.environment_state"] =
                    serde_json::json!({"type": "ENV", "shape": [16]});
            },
            "`input_features.observation.environment_state` of type ENV",
        ),
        (
            "crop",
            |v| v["crop_shape"] = serde_json::json!([84, 80]),
            "`crop_shape` = [84, 80]: the core takes a square crop",
        ),
    ];
    for (what, edit, needle) in cases {
        let dir = copy();
        edit_config(dir.path(), edit);
        let err = refused(dir.path());
        assert!(
            err.contains("config.json") && err.contains(needle),
            "{what}: {err}"
        );
    }
}

#[test]
fn bad_statistics_are_refused_by_file_key_and_dimension() {
    let dir = copy();
    edit_stat(dir.path(), "observation.state.min", &[10.0, 500.0]);
    let err = refused(dir.path());
    assert!(
        err.contains("policy_preprocessor_step_3_normalizer_processor.safetensors")
            && err.contains("`observation.state.min`[1] = 500 is above `observation.state.max`[1]"),
        "{err}"
    );
    let dir = copy();
    edit_stat(dir.path(), "observation.image.std", &[0.2, 0.0, 0.2]);
    let err = refused(dir.path());
    assert!(
        err.contains("`observation.image.std`[1] = 0: a standard deviation must be above 0"),
        "{err}"
    );
    let dir = copy();
    edit_stat(dir.path(), "observation.image.mean", &[0.5, f32::NAN, 0.5]);
    let err = refused(dir.path());
    assert!(err.contains("`observation.image.mean`[1] = NaN"), "{err}");
}

#[test]
fn missing_and_damaged_files_are_named() {
    let dir = copy();
    std::fs::remove_file(dir.path().join("policy_postprocessor.json")).unwrap();
    let err = refused(dir.path());
    assert!(
        err.contains("policy_postprocessor.json: missing") && err.contains("lerobot 0.4"),
        "{err}"
    );
    let dir = copy();
    std::fs::write(dir.path().join("config.json"), b"{\"type\": ").unwrap();
    assert!(refused(dir.path()).contains("config.json: not valid JSON"));
    // The weights: absent, then cut short.
    let dir = copy();
    let err = refused(dir.path());
    assert!(err.contains("model.safetensors"), "{err}");
    let cut = &std::fs::read(fixture().join("model.safetensors")).unwrap()[..100_000];
    std::fs::write(dir.path().join("model.safetensors"), cut).unwrap();
    let err = refused(dir.path());
    assert!(
        err.contains("model.safetensors: not a safetensors file"),
        "{err}"
    );
}
