//! Low-dim Push-T policies: the keypoint layout fitted from a dataset, recorded in the model,
//! and used by closed-loop evaluation; datasets of either keypoint convention.

use crossway_test_support as support;

use std::path::Path;
use std::sync::{Arc, Mutex, PoisonError, Weak};

use crossway_core::model_file::Model;
use crossway_core::observation::{BlockPose, LowDimLayout};
use crossway_core::sampler::SamplerConfig;
use crossway_core::schedule::SchedulerKind;
use crossway_datasets::{DataConfig, Dataset, ReplayBuffer, ReplayWriter};
use crossway_pusht::demos::gen_demos;
use crossway_pusht::eval::evaluate_model;
use crossway_train::train::{self, Config, TrainOptions};

fn tmp(name: &str) -> support::TmpPath {
    support::tmp_path("lowdim", name)
}

/// The `lowdim` preset's data table (keypoint, then state[:2]) over `path`.
fn lowdim_data(path: &Path) -> DataConfig {
    DataConfig {
        path: path.to_path_buf(),
        ..crossway_train::train::config::preset("lowdim")
            .unwrap()
            .data
    }
}

fn layout_of(path: &Path) -> anyhow::Result<LowDimLayout> {
    Dataset::load(&lowdim_data(path), 16, 2, 8).map(|d| d.low_dim_layout)
}

fn keypoints(layout: &LowDimLayout) -> Vec<[f32; 2]> {
    match layout {
        LowDimLayout::KeypointsThenAgentPos(k) => k.local.to_vec(),
        other => panic!("not a keypoint layout: {other:?}"),
    }
}

/// Nine points inside the T, as diffusion_policy's keypoint manager samples them (farthest
/// points of the drawn block, shifted by less than a pixel): not corners.
const SAMPLED: [[f32; 2]; 9] = [
    [-52.3, 4.1],
    [55.8, 26.2],
    [3.4, 117.6],
    [-11.9, 61.0],
    [12.7, 88.3],
    [-30.2, 22.9],
    [31.5, 7.7],
    [-2.2, 35.4],
    [9.6, 50.1],
];

/// A copy of `demos`' episodes whose `keypoint` rows are `local` carried by the block pose.
fn rewrite_keypoints(demos: &Path, out: &Path, local: &[[f32; 2]], nudge_row: Option<usize>) {
    let buf = ReplayBuffer::load(demos, "action", &["state".into()], None).unwrap();
    let state = &buf.low_dim[0].1;
    let mut kp = Vec::new();
    for r in 0..state.rows() {
        let s = state.row(r);
        let (x, y, a) = (s[2] as f64, s[3] as f64, s[4] as f64);
        let (sn, c) = a.sin_cos();
        for (k, l) in local.iter().enumerate() {
            let (lx, ly) = (l[0] as f64, l[1] as f64);
            let nudge = if nudge_row == Some(r) && k == 3 {
                1.0
            } else {
                0.0
            };
            kp.push((x + c * lx - sn * ly + nudge) as f32);
            kp.push((y + sn * lx + c * ly) as f32);
        }
    }
    let rows = state.rows();
    let w = ReplayWriter::create(out).unwrap();
    w.write_f32("state", &[5], &state.data, rows).unwrap();
    w.write_f32("keypoint", &[local.len(), 2], &kp, rows)
        .unwrap();
    w.write_f32("action", &[2], &buf.action.data, rows).unwrap();
    let ends: Vec<i64> = buf.episode_ends.iter().map(|&e| e as i64).collect();
    w.write_episode_ends(&ends).unwrap();
}

/// Three expert demonstrations, shared by the tests that run at the same time. A static
/// holding them would never be dropped, so it holds them weakly: the last test to let go
/// removes them, and a later one generates them again.
fn demos() -> Arc<support::TmpPath> {
    static DEMOS: Mutex<Weak<support::TmpPath>> = Mutex::new(Weak::new());
    // A test that panicked while generating them left none; generate them again.
    let mut shared = DEMOS.lock().unwrap_or_else(PoisonError::into_inner);
    if let Some(d) = shared.upgrade() {
        return d;
    }
    let d = Arc::new(tmp("demos.zarr"));
    gen_demos(&d, 3, 0, false, None).unwrap();
    *shared = Arc::downgrade(&d);
    d
}

#[test]
fn our_demos_record_the_corners_and_centre_of_gravity() {
    let demos = demos();
    let k = keypoints(&layout_of(&demos).unwrap());
    // gym-pusht's T: the bar's and the stem's corners, and the body's centre of gravity,
    // the mean of the two boxes' centroids (0, 15) and (0, 75).
    let mut want = vec![
        [-60.0, 0.0],
        [60.0, 0.0],
        [60.0, 30.0],
        [-60.0, 30.0],
        [-15.0, 30.0],
        [15.0, 30.0],
        [15.0, 120.0],
        [-15.0, 120.0],
    ];
    want.push([0.0, 45.0]);
    assert_eq!(k.len(), 9);
    for (got, w) in k.iter().zip(&want) {
        assert!(
            (got[0] - w[0]).abs() < 1e-3 && (got[1] - w[1]).abs() < 1e-3,
            "{k:?}"
        );
    }
    let described = crossway_pusht::demos::describe_layout(&layout_of(&demos).unwrap());
    assert!(described.contains("crossway"), "{described}");
}

#[test]
fn another_keypoint_convention_is_fitted_from_its_dataset() {
    let path = tmp("sampled.zarr");
    rewrite_keypoints(&demos(), &path, &SAMPLED, None);
    let layout = layout_of(&path).unwrap();
    let k = keypoints(&layout);
    for (got, w) in k.iter().zip(&SAMPLED) {
        assert!(
            (got[0] - w[0]).abs() < 1e-3 && (got[1] - w[1]).abs() < 1e-3,
            "{k:?}"
        );
    }
    let described = crossway_pusht::demos::describe_layout(&layout);
    assert!(described.contains("dataset's own"), "{described}");

    // What a controller assembles from a recorded pose is the dataset's row.
    let buf =
        ReplayBuffer::load(&path, "action", &["keypoint".into(), "state".into()], None).unwrap();
    let (kp, state) = (&buf.low_dim[0].1, &buf.low_dim[1].1);
    for r in [0, kp.rows() / 2, kp.rows() - 1] {
        let s = state.row(r);
        let pose = BlockPose {
            x: s[2],
            y: s[3],
            angle: s[4],
        };
        let mut obs = vec![0.0; 20];
        assert!(layout.fill([s[0], s[1]], pose, &mut obs));
        for (i, (a, b)) in obs[..18].iter().zip(kp.row(r)).enumerate() {
            assert!((a - b).abs() < 2e-3, "row {r} value {i}: {a} vs {b}");
        }
        assert_eq!(&obs[18..], &s[..2]);
    }
}

#[test]
fn keypoints_that_do_not_move_with_the_block_are_refused() {
    let path = tmp("nonrigid.zarr");
    rewrite_keypoints(&demos(), &path, &SAMPLED, Some(5));
    let err = format!("{:#}", layout_of(&path).unwrap_err());
    assert!(
        err.contains("data/keypoint") && err.contains("row 5") && err.contains("keypoint 3"),
        "{err}"
    );
}

#[test]
fn a_lowdim_policy_records_its_layout_and_evaluates_with_it() {
    let path = tmp("train.zarr");
    rewrite_keypoints(&demos(), &path, &SAMPLED, None);
    let run = tmp("run");
    let overrides: Vec<String> = vec![
        "preset=\"lowdim\"".into(),
        format!("data.path={:?}", path.display().to_string()),
        support::TINY_UNET[0].into(),
        support::TINY_UNET[1].into(),
        "train.batch_size=8".into(),
        "train.steps=4".into(),
        "train.warmup_steps=1".into(),
        "train.val_batches=1".into(),
    ];
    let cfg = Config::load(None, &overrides).unwrap();
    train::train(&cfg, &TrainOptions::new(run.to_path_buf())).unwrap();
    let bytes = crossway_train::export::export_run(&run).unwrap();
    let model = Model::parse(&bytes).unwrap();
    assert_eq!(
        keypoints(&model.header().low_dim_layout),
        keypoints(&layout_of(&path).unwrap())
    );
    let sampler = SamplerConfig {
        kind: SchedulerKind::Ddim,
        steps: 2,
    };
    let r = evaluate_model(&model, sampler, &[100000], 16, &|_| false, None).unwrap();
    assert_eq!(r.len(), 1);
    assert!(r[0].steps > 0, "{:?}", r[0].steps);

    // The int8 export keeps the layout.
    let int8 = crossway_train::export::export_run_int8(&run, 4).unwrap();
    let q = Model::parse(&int8).unwrap();
    assert_eq!(q.header().low_dim_layout, model.header().low_dim_layout);

    // A run from before the layout was recorded exports a model that says so, and evaluation
    // refuses it rather than guess what its 20 values are.
    let core = run.join("core.json");
    let mut json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&core).unwrap()).unwrap();
    json.as_object_mut()
        .unwrap()
        .remove("low_dim_layout")
        .unwrap();
    std::fs::write(&core, serde_json::to_vec(&json).unwrap()).unwrap();
    let old = crossway_train::export::export_run(&run).unwrap();
    let old = Model::parse(&old).unwrap();
    assert_eq!(old.header().low_dim_layout, LowDimLayout::Unrecorded);
    let err = evaluate_model(&old, sampler, &[100000], 16, &|_| false, None)
        .err()
        .map(|e| format!("{e:#}"))
        .unwrap();
    assert!(
        err.contains("20 low-dim values") && err.contains("export it again"),
        "{err}"
    );
}
