//! A replay buffer written by zarr-python 2 and numcodecs the way diffusion_policy writes it
//! (tests/golden/generate_zarr.py) loads unchanged, and the trainer's windows are the
//! reference SequenceSampler's.

use std::path::PathBuf;

use crossway_datasets::{DataConfig, Dataset, LowDimKey};
use serde::Deserialize;

#[derive(Deserialize)]
struct Window {
    index: usize,
    action: Vec<Vec<f32>>,
    agent_pos: Vec<Vec<f32>>,
    image_sums: Vec<f64>,
}

#[derive(Deserialize)]
struct Expect {
    episode_ends: Vec<usize>,
    action: Vec<Vec<f32>>,
    state: Vec<Vec<f32>>,
    keypoint_row3: Vec<f32>,
    image_sums: Vec<f64>,
    pixel_5_40_60: Vec<f32>,
    num_windows: usize,
    windows: Vec<Window>,
}

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("golden/fixtures/replay")
        .join(name)
}

#[test]
fn reference_replay_buffer_loads_and_windows_match_the_reference_sampler() {
    let expect: Expect =
        serde_json::from_str(&std::fs::read_to_string(fixture("pusht_like.json")).unwrap())
            .unwrap();
    let cfg = DataConfig {
        path: fixture("pusht_like.zarr"),
        low_dim: vec![
            LowDimKey {
                key: "state".into(),
                take: Some(2),
            },
            LowDimKey {
                key: "keypoint".into(),
                take: None,
            },
        ],
        val_ratio: 0.0,
        ..DataConfig::default()
    };
    let ds = Dataset::load(&cfg, 16, 2, 8).unwrap();
    let b = &ds.buffer;
    assert_eq!(b.episode_ends, expect.episode_ends);
    assert_eq!(b.action.data, expect.action.concat());
    assert_eq!(b.low_dim[0].1.data, expect.state.concat());
    assert_eq!(b.low_dim[1].1.row(3), expect.keypoint_row3.as_slice());
    let img = b.images.as_ref().unwrap();
    assert_eq!(img.row_shape, vec![96, 96, 3]);
    for (i, &s) in expect.image_sums.iter().enumerate() {
        let sum: f64 = img.row(i).iter().map(|&p| p as f64).sum();
        assert_eq!(sum, s, "frame {i}");
    }
    let px = &img.row(5)[(40 * 96 + 60) * 3..(40 * 96 + 60) * 3 + 3];
    assert_eq!(
        px.iter().map(|&p| p as f32).collect::<Vec<_>>(),
        expect.pixel_5_40_60
    );

    assert_eq!(ds.train.len(), expect.num_windows);
    for w in &expect.windows {
        let win = ds.train[w.index];
        for (k, a) in w.action.iter().enumerate() {
            assert_eq!(
                b.action.row(ds.row(win, k as i32)),
                a.as_slice(),
                "window {} step {k}",
                w.index
            );
        }
        for (j, (pos, &sum)) in w.agent_pos.iter().zip(&w.image_sums).enumerate() {
            let r = ds.row(win, j as i32);
            assert_eq!(&ds.low_dim[r * 20..r * 20 + 2], pos.as_slice());
            assert_eq!(img.row(r).iter().map(|&p| p as f64).sum::<f64>(), sum);
        }
    }
    println!(
        "{} episodes, {} windows, all values equal",
        b.episodes(),
        ds.train.len()
    );
}
