//! Training is reproducible: one configuration, seed and data give the same bytes in every
//! file of the run (checkpoints, metrics, figures) and in the exported model, run twice, on
//! one, two or four threads, and stopped and resumed (docs/reproducibility.md).

use crossway_test_support as support;

use std::path::Path;

use crossway_train::train::{self, Config, TrainOptions};

/// [`support::parallel_image_run`]'s configuration.
fn config(data: &Path, steps: usize) -> Config {
    Config::load(None, &support::parallel_image_run(data, steps)).unwrap()
}

/// Trains `cfg` on a pool of `threads`, as `RAYON_NUM_THREADS` would.
fn train_on(threads: usize, cfg: &Config, opts: TrainOptions) {
    support::on_threads(threads, || train::train(cfg, &opts)).unwrap();
}

fn assert_same(a: &Path, b: &Path, what: &str) {
    let (fa, fb) = (support::run_files(a), support::run_files(b));
    assert_eq!(
        fa.keys().collect::<Vec<_>>(),
        fb.keys().collect::<Vec<_>>(),
        "{what}: different files"
    );
    let differ: Vec<_> = fa
        .iter()
        .filter(|(name, bytes)| *bytes != &fb[*name])
        .map(|(name, b)| {
            format!(
                "{} ({} bytes, first at {:?})",
                name.display(),
                b.len(),
                b.iter().zip(&fb[name]).position(|(x, y)| x != y)
            )
        })
        .collect();
    assert!(differ.is_empty(), "{what}: {differ:?} differ");
    assert_same_export(a, b, what);
}

/// The model files `crossway export` writes from runs `a` and `b` are equal.
fn assert_same_export(a: &Path, b: &Path, what: &str) {
    let (ea, eb) = (
        crossway_train::export::export_run(a).unwrap(),
        crossway_train::export::export_run(b).unwrap(),
    );
    assert!(ea == eb, "{what}: the exported model files differ");
}

/// A temporary directory holding `write_dataset`'s episodes from `seed`, and an 8-step
/// [`config`] on them.
fn fixture(seed: u64) -> (tempfile::TempDir, Config) {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data.zarr");
    support::write_dataset(&data, 6, 24, seed);
    let cfg = config(&data, 8);
    (dir, cfg)
}

#[test]
fn runs_give_the_same_bytes_on_any_thread_count() {
    let (dir, cfg) = fixture(7);
    let run = |name: &str, threads: usize| {
        let out = dir.path().join(name);
        train_on(threads, &cfg, TrainOptions::new(out.clone()));
        out
    };
    let first = run("two-threads", 2);
    for (name, threads) in [
        ("two-threads-again", 2),
        ("one-thread", 1),
        ("four-threads", 4),
    ] {
        assert_same(&first, &run(name, threads), name);
    }
}

#[test]
fn a_stopped_run_resumes_to_the_same_bytes() {
    // Checkpoints every 4 steps and at a stop, the last two kept: the whole run keeps steps
    // 4 and 8, the resumed one 6 (its stop) and 8; compare the final state.
    let (dir, cfg) = fixture(8);
    let whole = dir.path().join("whole");
    train_on(2, &cfg, TrainOptions::new(whole.clone()));
    let parts = dir.path().join("parts");
    let stop = TrainOptions {
        stop_after: Some(6),
        ..TrainOptions::new(parts.clone())
    };
    train_on(1, &cfg, stop);
    let resume = TrainOptions {
        resume: true,
        ..TrainOptions::new(parts.clone())
    };
    train_on(2, &cfg, resume);
    let (w, p) = (support::run_files(&whole), support::run_files(&parts));
    for name in [
        "metrics.jsonl",
        "loss.png",
        "reconstruction.png",
        "checkpoints/latest",
        "checkpoints/step_00000008/model.bpk",
        "checkpoints/step_00000008/optimizer.bpk",
        "checkpoints/step_00000008/ema.safetensors",
        "checkpoints/step_00000008/state.json",
    ] {
        let name = Path::new(name);
        assert!(w.contains_key(name), "{}: missing", name.display());
        assert!(w.get(name) == p.get(name), "{} differs", name.display());
    }
    assert_same_export(&whole, &parts, "resumed");
}
