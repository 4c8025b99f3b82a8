//! A LeRobot dataset as training data: the committed fixture is lerobot 0.4.4's copy of the
//! first three Push-T demonstrations `crossway gen-demos --episodes 3 --seed 0` records
//! (tests/golden/generate_lerobot.py). Recorded again here, the zarr and the LeRobot copy must
//! make the same training data: the same rows bit for bit, the same windows and normalizers,
//! and frames that differ only by the video codec's loss, by as much as lerobot measured it.

use std::path::PathBuf;

use crossway_core::observation::LowDimLayout;
use crossway_datasets::{DataConfig, DataFormat, Dataset, LowDimKey};

fn lerobot_fixture(tag: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(format!("golden/fixtures/lerobot/dataset-{tag}"))
}

fn lerobot_config(path: PathBuf) -> DataConfig {
    DataConfig {
        path,
        action_key: "action".into(),
        low_dim: vec![LowDimKey {
            key: "observation.state".into(),
            take: None,
        }],
        image_key: Some("observation.image".into()),
        ..DataConfig::default()
    }
}

/// `decoded_vs_source_abs_err.<tag>.all_frames.mean` of the fixture's manifest: lerobot's
/// decoded frames against the frames it was given, over every pixel of every frame.
fn lerobot_measured_mean_error(tag: &str) -> f64 {
    let manifest: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("golden/fixtures/lerobot/manifest.json"),
        )
        .unwrap(),
    )
    .unwrap();
    manifest["decoded_vs_source_abs_err"][tag]["all_frames"]["mean"]
        .as_f64()
        .unwrap()
}

#[test]
fn a_lerobot_copy_of_the_demonstrations_is_the_same_training_data() {
    let dir = tempfile::tempdir().unwrap();
    let zarr = dir.path().join("demos3.zarr");
    crossway_pusht::demos::gen_demos(&zarr, 3, 0, false, None).unwrap();
    let zarr_cfg = DataConfig {
        path: zarr,
        ..DataConfig::default()
    };
    assert_eq!(zarr_cfg.resolved_format(), DataFormat::Zarr);
    let z = Dataset::load(&zarr_cfg, 16, 2, 8).unwrap();
    for tag in ["av1", "h264"] {
        let cfg = lerobot_config(lerobot_fixture(tag));
        assert_eq!(cfg.resolved_format(), DataFormat::LeRobot);
        let l = Dataset::load(&cfg, 16, 2, 8).unwrap();
        assert_eq!(l.buffer.episode_ends, z.buffer.episode_ends);
        assert_eq!(l.buffer.action, z.buffer.action, "{tag}: actions");
        assert_eq!(
            l.low_dim, z.low_dim,
            "{tag}: observation.state = state[:, :2]"
        );
        assert_eq!(l.low_dim_layout, LowDimLayout::AgentPos);
        assert_eq!(l.normalizers, z.normalizers);
        assert_eq!(
            (l.train.clone(), l.val.clone()),
            (z.train.clone(), z.val.clone())
        );
        assert_eq!(l.frame_size(), 96);

        let (a, b) = (
            &l.buffer.images.as_ref().unwrap().data,
            &z.buffer.images.as_ref().unwrap().data,
        );
        assert_eq!(a.len(), b.len());
        let mean = a
            .iter()
            .zip(b)
            .map(|(x, y)| (*x as f64 - *y as f64).abs())
            .sum::<f64>()
            / a.len() as f64;
        let lerobot = lerobot_measured_mean_error(tag);
        assert!(
            (mean - lerobot).abs() < 1e-4,
            "{tag}: mean |decoded - source| is {mean:.5} here, {lerobot} in lerobot"
        );
    }
}

#[test]
fn a_lerobot_dataset_read_as_zarr_is_an_error_naming_it() {
    let cfg = DataConfig {
        format: DataFormat::Zarr,
        ..lerobot_config(lerobot_fixture("av1"))
    };
    let err = format!("{:#}", Dataset::load(&cfg, 16, 2, 8).err().unwrap());
    assert!(err.contains("dataset-av1"), "{err}");
}
