//! The committed LeRobot fixtures (tests/golden/fixtures/lerobot, written by lerobot 0.4.4's own
//! `LeRobotDataset` writer from three Push-T demonstrations; docs/lerobot.md): the reader must
//! find what LeRobot wrote, and the frames LeRobot's decoder gives.

use std::path::PathBuf;

use crossway_lerobot_dataset::{episodes, load, Info, Loaded, Request};
use safetensors::SafeTensors;

const CAMERA: &str = "observation.image";
const FRAME: usize = 96 * 96 * 3;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/golden/fixtures/lerobot")
}

fn load_codec(tag: &str) -> Loaded {
    let low = ["observation.state".to_string()];
    let req = Request {
        action: "action",
        low_dim: &low,
        camera: Some(CAMERA),
    };
    load(&fixtures().join(format!("dataset-{tag}")), &req).unwrap()
}

/// The reference tensors: `name` as bytes, checked to have `shape`.
fn tensor(st: &SafeTensors, name: &str, shape: &[usize]) -> Vec<u8> {
    let t = st.tensor(name).unwrap();
    assert_eq!(t.shape(), shape, "{name}");
    t.data().to_vec()
}

fn f32s(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
        .collect()
}

fn i64s(bytes: &[u8]) -> Vec<i64> {
    bytes
        .chunks_exact(8)
        .map(|b| i64::from_le_bytes(b.try_into().unwrap()))
        .collect()
}

#[test]
fn episodes_are_those_lerobot_wrote() {
    let expect: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(fixtures().join("dataset_expect.json")).unwrap(),
    )
    .unwrap();
    for tag in ["av1", "h264"] {
        let e = &expect[tag];
        let root = fixtures().join(e["root"].as_str().unwrap());
        let info = Info::read(&root).unwrap();
        assert_eq!(info.fps, e["fps"].as_f64().unwrap());
        assert_eq!(info.total_frames, e["total_frames"].as_u64().unwrap());
        let eps = episodes(&root, &info, Some(CAMERA)).unwrap();
        let want = e["episodes"].as_array().unwrap();
        assert_eq!(eps.len(), want.len());
        for (got, w) in eps.iter().zip(want) {
            let int = |k: &str| w[k].as_i64().unwrap();
            let key = |k: &str| format!("videos/{CAMERA}/{k}");
            assert_eq!(got.index as i64, int("episode_index"));
            assert_eq!(got.length as i64, int("length"));
            assert_eq!(got.from as i64, int("dataset_from_index"));
            assert_eq!(got.to as i64, int("dataset_to_index"));
            assert_eq!(
                got.data_file,
                (int("data/chunk_index"), int("data/file_index"))
            );
            assert_eq!(
                got.video,
                Some((
                    int(&key("chunk_index")),
                    int(&key("file_index")),
                    w[key("from_timestamp")].as_f64().unwrap(),
                    w[key("to_timestamp")].as_f64().unwrap(),
                ))
            );
        }
        let l = load_codec(tag);
        let ends: Vec<usize> = eps.iter().map(|e| e.to).collect();
        assert_eq!(l.episode_ends, ends);
        let f = l.frames.as_ref().unwrap();
        assert_eq!((f.height, f.width, f.files), (96, 96, 1));
        assert_eq!(f.codecs, [tag]);
    }
}

/// LeRobot's `__getitem__` with the diffusion policy's windows: observations at rows t-1 and t,
/// actions t-1 .. t+14, clamped to the episode (docs/lerobot.md, "LeRobot datasets").
#[test]
fn rows_and_frames_match_lerobots_getitem_bit_for_bit() {
    let bytes = std::fs::read(fixtures().join("parity.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let rows = i64s(&tensor(&st, "ds.index", &[3]));
    let state = f32s(&tensor(&st, "obs.state", &[3, 2, 2]));
    let action = f32s(&tensor(&st, "raw.action", &[3, 16, 2]));
    let window = tensor(&st, "obs.image_u8", &[3, 2, 96, 96, 3]);
    for tag in ["av1", "h264"] {
        let l = load_codec(tag);
        let frames = &l.frames.as_ref().unwrap().data;
        let decoded = tensor(&st, &format!("ds.image_u8_{tag}"), &[3, 96, 96, 3]);
        for (b, &row) in rows.iter().enumerate() {
            let row = row as usize;
            let ep = l.episode_ends.partition_point(|&end| end <= row);
            let start = if ep == 0 { 0 } else { l.episode_ends[ep - 1] };
            let at = |d: i64| {
                (row as i64 + d).clamp(start as i64, l.episode_ends[ep] as i64 - 1) as usize
            };
            assert_eq!(
                &frames[row * FRAME..(row + 1) * FRAME],
                &decoded[b * FRAME..(b + 1) * FRAME],
                "{tag}: the frame of row {row}"
            );
            for (k, d) in [-1i64, 0].into_iter().enumerate() {
                let r = at(d);
                assert_eq!(
                    l.low_dim[0].data[r * 2..r * 2 + 2],
                    state[(b * 2 + k) * 2..(b * 2 + k) * 2 + 2],
                    "{tag}: observation.state of row {row}{d:+}"
                );
                if tag == "av1" {
                    let w = &window[(b * 2 + k) * FRAME..(b * 2 + k + 1) * FRAME];
                    assert_eq!(
                        &frames[r * FRAME..(r + 1) * FRAME],
                        w,
                        "frame of row {row}{d:+}"
                    );
                }
            }
            for (k, d) in (-1i64..15).enumerate() {
                let r = at(d);
                assert_eq!(
                    l.action.data[r * 2..r * 2 + 2],
                    action[(b * 16 + k) * 2..(b * 16 + k) * 2 + 2],
                    "{tag}: action of row {row}{d:+}"
                );
            }
        }
    }
}

/// The two codecs hold the same rows; their frames differ only by what each codec lost.
#[test]
fn both_codecs_hold_the_same_rows() {
    let (a, h) = (load_codec("av1"), load_codec("h264"));
    assert_eq!(a.action, h.action);
    assert_eq!(a.low_dim, h.low_dim);
    let (fa, fh) = (&a.frames.unwrap().data, &h.frames.unwrap().data);
    let mean = fa
        .iter()
        .zip(fh)
        .map(|(x, y)| (*x as f64 - *y as f64).abs())
        .sum::<f64>()
        / fa.len() as f64;
    assert!(fa != fh && mean < 3.0, "mean |av1 - h264| = {mean}");
}

#[test]
fn without_a_camera_no_video_is_read() {
    let root = fixtures().join("dataset-av1");
    let l = load(
        &root,
        &Request {
            action: "action",
            low_dim: &[],
            camera: None,
        },
    )
    .unwrap();
    assert!(l.frames.is_none() && l.low_dim.is_empty());
    assert_eq!(l.action.data.len(), 358 * 2);
    assert_eq!(l.action.shape, [2]);
}
