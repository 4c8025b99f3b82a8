//! The experiment pipeline's stages: a run trained through its learning-curve points is the
//! straight run, bit for bit (docs/experiments.md).

use crossway_cli::pipeline::stages::train_stage;
use crossway_test_support as support;
use crossway_train::train::{self, Config, TrainOptions};

/// The reproducibility tests' run ([`support::parallel_image_run`]), 8 steps on
/// [`support::write_dataset`]'s episodes from `seed`.
fn fixture(seed: u64) -> (tempfile::TempDir, Config) {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data.zarr");
    support::write_dataset(&data, 6, 24, seed);
    let cfg = Config::load(None, &support::parallel_image_run(&data, 8)).unwrap();
    (dir, cfg)
}

/// Trains `cfg` on a pool of `threads`, as `RAYON_NUM_THREADS` would.
fn train_on(threads: usize, cfg: &Config, opts: TrainOptions) {
    support::on_threads(threads, || train::train(cfg, &opts)).unwrap();
}

fn assert_same_export(a: &std::path::Path, b: &std::path::Path, what: &str) {
    let (ea, eb) = (
        crossway_train::export::export_run(a).unwrap(),
        crossway_train::export::export_run(b).unwrap(),
    );
    assert!(ea == eb, "{what}: the exported model files differ");
}

#[test]
fn an_experiments_curve_points_leave_the_run_a_straight_run() {
    // `crossway experiment` trains each run to its curve steps, then to the end, through
    // train_stage; a stage repeated after a kill at its step trains nothing more.
    let (dir, cfg) = fixture(9);
    let whole = dir.path().join("whole");
    train_on(2, &cfg, TrainOptions::new(whole.clone()));
    let parts = dir.path().join("parts");
    assert_eq!(train_stage(&cfg, &parts, Some(4)).unwrap().steps, 4);
    let metrics = std::fs::read(parts.join("metrics.jsonl")).unwrap();
    assert_eq!(train_stage(&cfg, &parts, Some(4)).unwrap().steps, 4);
    assert!(metrics == std::fs::read(parts.join("metrics.jsonl")).unwrap());
    assert_eq!(train_stage(&cfg, &parts, Some(6)).unwrap().steps, 6);
    assert_eq!(train_stage(&cfg, &parts, None).unwrap().steps, 8);
    assert!(
        std::fs::read(whole.join("metrics.jsonl")).unwrap()
            == std::fs::read(parts.join("metrics.jsonl")).unwrap()
    );
    assert_same_export(&whole, &parts, "trained through the curve stages");
}
