//! The wgpu backend (`--features wgpu` or `wgpu-fixed`, docs/gpu.md) against the CPU's: one
//! training step from the same initial parameters, batch, noise and timesteps gives the same
//! losses and gradients on both, and a short run on wgpu trains, checkpoints, resumes and
//! exports a model file the core loads.
//!
//! Without a wgpu adapter each test says why and passes; with `CROSSWAY_REQUIRE_WGPU=1` (CI,
//! on Mesa's software Vulkan driver) a missing adapter fails instead.
#![cfg(feature = "wgpu-fixed")]

use crossway_test_support as support;

use std::path::Path;

use burn::tensor::Device;
use crossway_core::model_file::Model;
use crossway_datasets::Dataset;
use crossway_host_common::rng::SplitRng;
use crossway_train::model::ModelShape;
use crossway_train::train::compare::{compare, step_on, StepInputs};
use crossway_train::train::{
    self, alphas_cumprod, device_of, read_metrics, Config, HostNoise, TrainOptions, TrainSummary,
};

/// The wgpu device, or `None` (with the reason on stderr) where there is no adapter.
fn wgpu_or_skip(test: &str) -> Option<Device> {
    match device_of("wgpu") {
        Ok(device) => Some(device),
        Err(e) if std::env::var("CROSSWAY_REQUIRE_WGPU").as_deref() != Ok("1") => {
            eprintln!("{test}: skipped, no wgpu adapter: {e:#}");
            None
        }
        Err(e) => panic!("{test}: CROSSWAY_REQUIRE_WGPU=1 but no wgpu adapter: {e:#}"),
    }
}

/// The tiny image model with Design A's decoder on `data`, `steps` steps on `backend`.
fn config(data: &Path, steps: usize, backend: &str) -> Config {
    let mut o = vec![
        format!("data.path={:?}", data.display().to_string()),
        "data.val_ratio=0.2".into(),
        format!("train.backend={backend:?}"),
        "train.batch_size=8".into(),
        "train.lr=1e-3".into(),
        "train.warmup_steps=1".into(),
        format!("train.steps={steps}"),
        "train.checkpoint_every=2".into(),
        "train.val_batches=1".into(),
    ];
    o.extend(support::tiny_image_model());
    Config::load(None, &o).unwrap()
}

/// `cfg` trained in `run` until `stop_after` (a checkpoint), then resumed to its end: what each
/// call reports.
fn stop_and_resume(cfg: &Config, run: &Path, stop_after: usize) -> (TrainSummary, TrainSummary) {
    let first = train::train(
        cfg,
        &TrainOptions {
            stop_after: Some(stop_after),
            ..TrainOptions::new(run)
        },
    )
    .unwrap();
    let resumed = train::train(
        cfg,
        &TrainOptions {
            resume: true,
            ..TrainOptions::new(run)
        },
    )
    .unwrap();
    (first, resumed)
}

/// The training losses `run` recorded, step by step.
fn train_losses(run: &Path) -> Vec<f32> {
    read_metrics(&run.join("metrics.jsonl"))
        .unwrap()
        .into_iter()
        .filter(|m| m.kind == "train")
        .map(|m| m.loss)
        .collect()
}

/// The first step's loss of a CPU and a wgpu run agree within `1e-4` relative: the same
/// batches and noise (drawn on the host) and initial parameters.
fn assert_first_losses_agree(cpu: f32, gpu: f32) {
    let r = (cpu - gpu).abs() / cpu;
    assert!(r <= 1e-4, "first loss: cpu {cpu}, wgpu {gpu} ({r:.1e})");
}

/// Exports `run` and builds a core `Policy` from the file; its size in bytes.
fn export_builds_a_policy(run: &Path) -> usize {
    let bytes = crossway_train::export::export_run(run).unwrap();
    let model = Model::parse(&bytes).unwrap();
    let policy = crossway_core::policy::Policy::new(&model).unwrap();
    assert_eq!(policy.frame_len(), support::FRAME * support::FRAME * 3);
    bytes.len()
}

#[test]
fn wgpu_step_matches_the_cpu_step() {
    let Some(gpu) = wgpu_or_skip("wgpu_step_matches_the_cpu_step") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data.zarr");
    support::write_dataset(&data, 3, 24, 11);
    let cfg = config(&data, 1, "flex");
    let ds = Dataset::load(&cfg.data, 16, 2, 8).unwrap();
    let (unet, encoder) = cfg
        .core_configs(ds.action_dim(), ds.low_dim_width, ds.frame_size())
        .unwrap();
    let shape = ModelShape {
        unet,
        encoder,
        n_obs: 2,
        decoder: cfg.decoder.clone(),
    };
    // A batch of the dataset's windows (random crops of seed 0), noise and timesteps from 5.
    let batch = ds.batch(&ds.train[..6], 28, None, Some(0));
    let noise = HostNoise::draw(
        &mut SplitRng::new(5),
        &batch.actions,
        [6, 16, 2],
        &alphas_cumprod(100),
    );
    let inputs = StepInputs {
        batch,
        noise,
        frame: support::FRAME,
    };
    let cpu = step_on(&shape, &inputs, 0, &Device::flex().autodiff()).unwrap();
    let gpu = step_on(&shape, &inputs, 0, &gpu.autodiff()).unwrap();
    let c = compare(&cpu, &gpu).unwrap();
    println!("cpu (flex) against wgpu, {}", c.report());
    assert_eq!(
        c.losses.len(),
        4,
        "total, diffusion and both reconstructions: {c:?}"
    );
    c.within(1e-4).unwrap();
}

#[test]
fn wgpu_run_trains_resumes_and_exports_a_model_the_core_loads() {
    if wgpu_or_skip("wgpu_run_trains_resumes_and_exports_a_model_the_core_loads").is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data.zarr");
    support::write_dataset(&data, 3, 24, 12);
    let (cpu_run, gpu_run) = (dir.path().join("cpu"), dir.path().join("wgpu"));
    train::train(&config(&data, 4, "flex"), &TrainOptions::new(&cpu_run)).unwrap();
    let cfg = config(&data, 4, "wgpu");
    // Stopped after its first checkpoint, then resumed to the end. Where the time went is
    // printed: on a software driver it is the compiling of kernels, launch by launch.
    let (first, s) = stop_and_resume(&cfg, &gpu_run, 2);
    for (name, run) in [("steps 0-1", &first), ("resumed, steps 2-3", &s)] {
        let parts: Vec<String> = run
            .times
            .parts()
            .iter()
            .map(|(part, t)| format!("{part} {:.1} s", t.as_secs_f64()))
            .collect();
        println!("wgpu run, {name}: {}", parts.join(", "));
    }
    assert_eq!(s.steps, 4);
    let (cpu, gpu) = (train_losses(&cpu_run), train_losses(&gpu_run));
    assert_eq!(gpu.len(), 4, "{gpu:?}");
    println!("train losses: cpu {cpu:?}, wgpu {gpu:?}");
    // The first step's loss agrees; later ones drift apart with the rounding of the updates.
    assert_first_losses_agree(cpu[0], gpu[0]);
    assert!(gpu.iter().all(|l| l.is_finite()));
    let provenance = std::fs::read_to_string(gpu_run.join("provenance.json")).unwrap();
    assert!(provenance.contains("\"accelerator\""), "{provenance}");
    export_builds_a_policy(&gpu_run);
}

/// The paper preset (ResNet-18 trunk, 512/1024/2048 U-Net, one-stage decoder: about 263 M
/// parameters) on the synthetic 32-pixel frames, cropped to 28: two steps at batch 2 on wgpu,
/// stopped after the first and resumed, then exported; its first loss against the CPU's.
/// Ignored by default (about 7 GB of memory and a 4 GB checkpoint; four minutes on a software
/// driver): run it with `--ignored`. `.ci/gpu-check` trains the same preset from the command
/// line on a GPU.
#[test]
#[ignore = "the paper preset: 7 GB of memory, a 4 GB checkpoint; run it with --ignored"]
fn wgpu_trains_resumes_and_exports_the_paper_preset() {
    if wgpu_or_skip("wgpu_trains_resumes_and_exports_the_paper_preset").is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data.zarr");
    support::write_dataset(&data, 3, 24, 13);
    let config = |steps: usize, backend: &str| {
        let o: Vec<String> = vec![
            "preset=\"paper\"".into(),
            format!("data.path={:?}", data.display().to_string()),
            "data.val_ratio=0.2".into(),
            format!("train.backend={backend:?}"),
            "train.batch_size=2".into(),
            "train.warmup_steps=1".into(),
            format!("train.steps={steps}"),
            "train.checkpoint_every=1".into(),
            "train.val_batches=1".into(),
            "model.crop_size=28".into(),
            "decoder.image_size=32".into(),
        ];
        Config::load(None, &o).unwrap()
    };
    // The CPU's first step, its 4 GB checkpoint removed as soon as its loss is read.
    let cpu_run = dir.path().join("cpu");
    train::train(&config(1, "flex"), &TrainOptions::new(&cpu_run)).unwrap();
    let cpu = train_losses(&cpu_run)[0];
    std::fs::remove_dir_all(&cpu_run).unwrap();

    let gpu_run = dir.path().join("wgpu");
    let cfg = config(2, "wgpu");
    let started = std::time::Instant::now();
    let (_, s) = stop_and_resume(&cfg, &gpu_run, 1);
    assert_eq!(s.steps, 2);
    let gpu = train_losses(&gpu_run)[0];
    println!(
        "paper preset, first loss: cpu {cpu}, wgpu {gpu}; 2 steps on wgpu with a resume in {:.0} s",
        started.elapsed().as_secs_f64()
    );
    assert_first_losses_agree(cpu, gpu);
    println!("exported: {} bytes", export_builds_a_policy(&gpu_run));
}
