//! Damaged LeRobot datasets: each is the committed fixture with one file replaced (by a copy
//! from tests/golden/fixtures/lerobot/hostile, made by tests/golden/generate_lerobot_hostile.py,
//! or edited here), and each must fail with an error that names the file, the key and, where
//! there is one, the episode and frame.

use std::path::{Path, PathBuf};

use crossway_lerobot_dataset::{load, Request};

const DATA: &str = "data/chunk-000/file-000.parquet";
const EPISODES: &str = "meta/episodes/chunk-000/file-000.parquet";
const VIDEO: &str = "videos/observation.image/chunk-000/file-000.mp4";
const INFO: &str = "meta/info.json";

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/golden/fixtures/lerobot")
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let dst = to.join(e.file_name());
        if e.path().is_dir() {
            copy_dir(&e.path(), &dst);
        } else {
            std::fs::copy(e.path(), dst).unwrap();
        }
    }
}

/// A copy of the AV1 fixture with `damage` applied.
fn damaged(damage: impl FnOnce(&Path)) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    copy_dir(&fixtures().join("dataset-av1"), dir.path());
    damage(dir.path());
    dir
}

fn replaced(file: &str, with: &str) -> tempfile::TempDir {
    damaged(|root| {
        std::fs::copy(fixtures().join("hostile").join(with), root.join(file)).unwrap();
    })
}

fn edit_info(edit: impl FnOnce(&mut serde_json::Value)) -> tempfile::TempDir {
    damaged(|root| {
        let p = root.join(INFO);
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
        edit(&mut v);
        std::fs::write(&p, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    })
}

/// The error of loading `root` with the fixture's keys (and `action` as the action key).
fn error_of(root: &Path, action: &str) -> String {
    let low = ["observation.state".to_string()];
    let req = Request {
        action,
        low_dim: &low,
        camera: Some("observation.image"),
    };
    match load(root, &req) {
        Ok(_) => panic!("{}: loaded", root.display()),
        Err(e) => format!("{e:#}"),
    }
}

#[track_caller]
fn assert_names(err: &str, parts: &[&str]) {
    for p in parts {
        assert!(err.contains(p), "{p:?} not in: {err}");
    }
}

#[test]
fn a_missing_video_is_named() {
    let d = damaged(|root| std::fs::remove_file(root.join(VIDEO)).unwrap());
    assert_names(
        &error_of(d.path(), "action"),
        &[VIDEO, "observation.image", "missing"],
    );
}

#[test]
fn a_video_shorter_than_the_rows_names_the_first_frame_it_lacks() {
    // 300 of 358 frames: row 300 is episode 2 (rows 253..358) frame 47.
    let d = replaced(VIDEO, "video-short.mp4");
    assert_names(
        &error_of(d.path(), "action"),
        &[
            VIDEO,
            "ends after 300 frames",
            "episode 2 frame 47",
            "fewer frames than the data has rows",
        ],
    );
}

#[test]
fn a_truncated_video_file_is_an_error() {
    let d = damaged(|root| {
        let p = root.join(VIDEO);
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    });
    assert_names(&error_of(d.path(), "action"), &[VIDEO, "observation.image"]);
}

#[test]
fn a_video_that_is_not_a_video_is_named() {
    let d = damaged(|root| std::fs::write(root.join(VIDEO), b"not an mp4 at all").unwrap());
    assert_names(&error_of(d.path(), "action"), &[VIDEO, "not a video"]);
}

#[test]
fn an_unsupported_codec_is_named() {
    let d = replaced(VIDEO, "video-mpeg4.mp4");
    assert_names(
        &error_of(d.path(), "action"),
        &[VIDEO, "observation.image", "mpeg4", "av1, h264 or hevc"],
    );
}

#[test]
fn a_timestamp_off_the_frame_grid_names_episode_and_frame() {
    let d = replaced(DATA, "data-timestamp-off.parquet");
    assert_names(
        &error_of(d.path(), "action"),
        &[VIDEO, "episode 1 frame 10", "off the video's frame grid"],
    );
}

#[test]
fn an_episode_whose_video_span_holds_too_few_frames_is_named() {
    let d = replaced(EPISODES, "episodes-span-short.parquet");
    assert_names(
        &error_of(d.path(), "action"),
        &[VIDEO, "episode 1", "holds 86 frames", "87 rows"],
    );
}

#[test]
fn a_nan_in_the_rows_names_key_episode_and_frame() {
    let d = replaced(DATA, "data-nan-action.parquet");
    assert_names(
        &error_of(d.path(), "action"),
        &[DATA, "episode 0 frame 3", "action holds NaN"],
    );
}

#[test]
fn a_row_wider_than_its_feature_is_named() {
    let d = replaced(DATA, "data-wide-state.parquet");
    assert_names(
        &error_of(d.path(), "action"),
        &[
            DATA,
            "episode 0 frame 0",
            "observation.state has 3 values",
            "shape [2]",
        ],
    );
}

#[test]
fn a_missing_or_foreign_data_file_is_named() {
    let d = damaged(|root| std::fs::remove_file(root.join(DATA)).unwrap());
    assert_names(
        &error_of(d.path(), "action"),
        &[DATA, "missing", "episode 0"],
    );
    let d = damaged(|root| std::fs::write(root.join(DATA), b"PAR1 but not really").unwrap());
    assert_names(&error_of(d.path(), "action"), &[DATA, "not a Parquet file"]);
}

#[test]
fn an_episodes_table_that_is_gone_is_named() {
    let d = damaged(|root| std::fs::remove_file(root.join(EPISODES)).unwrap());
    assert_names(
        &error_of(d.path(), "action"),
        &["meta/episodes", "no episodes table"],
    );
}

#[test]
fn a_missing_key_lists_the_features() {
    let d = damaged(|_| {});
    assert_names(
        &error_of(d.path(), "actions"),
        &[
            r#"no feature "actions""#,
            "action, episode_index",
            "observation.image",
        ],
    );
}

#[test]
fn info_json_that_disagrees_is_named() {
    let d = edit_info(|v| v["codebase_version"] = "v2.1".into());
    assert_names(
        &error_of(d.path(), "action"),
        &[INFO, r#""v2.1""#, "convert_dataset_v21_to_v30"],
    );
    let d = edit_info(|v| v["total_frames"] = 359.into());
    assert_names(
        &error_of(d.path(), "action"),
        &["358 rows", "total_frames = 359"],
    );
    let d = edit_info(|v| v["total_episodes"] = 4.into());
    assert_names(
        &error_of(d.path(), "action"),
        &["3 episodes", "total_episodes = 4"],
    );
    let d =
        edit_info(|v| v["features"]["observation.image"]["shape"] = serde_json::json!([84, 84, 3]));
    assert_names(
        &error_of(d.path(), "action"),
        &[VIDEO, "96x96 pixels", "says 84x84"],
    );
    let d = edit_info(|v| v["features"]["observation.image"]["dtype"] = "image".into());
    assert_names(
        &error_of(d.path(), "action"),
        &["observation.image", r#""image""#, "videos"],
    );
    let d = edit_info(|v| v["fps"] = 0.into());
    assert_names(&error_of(d.path(), "action"), &[INFO, "fps is 0"]);
    let d = damaged(|root| std::fs::write(root.join(INFO), "{ not json").unwrap());
    assert_names(
        &error_of(d.path(), "action"),
        &[INFO, "not a LeRobot info.json"],
    );
}
