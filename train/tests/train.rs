//! The trainer on a small synthetic Push-T-like dataset written in the reference layout:
//! losses fall, the reconstruction improves, gradients from the reconstruction reach the
//! U-Net, a killed run resumes to the same result, and bad data is refused by name.

use crossway_test_support as support;

use std::path::Path;

use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};
use crossway_core::config::Stage;
use crossway_core::model_file::Model;
use crossway_core::params::Layer;
use crossway_datasets::{Dataset, ReplayWriter};
use crossway_host_common::rng::SplitRng;
use crossway_train::model::{Crossway, ModelShape};
use crossway_train::train::{
    self, alphas_cumprod, noise_batch, read_metrics, to_device, Config, TrainOptions,
};

use support::{write_dataset, FRAME};

/// A four-row buffer with the given actions and episode ends (blank frames and states).
fn write_rows(dir: &Path, actions: &[f32], ends: &[i64]) {
    let w = ReplayWriter::create(dir).unwrap();
    let frames = vec![0.0; 4 * FRAME * FRAME * 3];
    w.write_f32("img", &[FRAME, FRAME, 3], &frames, 4).unwrap();
    w.write_f32("state", &[5], &[0.0; 20], 4).unwrap();
    w.write_f32("action", &[2], actions, 4).unwrap();
    w.write_episode_ends(ends).unwrap();
}

fn tmp(name: &str) -> support::TmpPath {
    support::tmp_path("train", name)
}

fn small_config(data: &Path, steps: usize, extra: &[&str]) -> Config {
    let mut o: Vec<String> = vec![
        format!("data.path={:?}", data.display().to_string()),
        "data.val_ratio=0.2".into(),
    ];
    o.extend(support::tiny_image_model());
    o.extend::<[String; 6]>([
        "train.batch_size=16".into(),
        "train.lr=1e-3".into(),
        "train.warmup_steps=5".into(),
        format!("train.steps={steps}"),
        "train.checkpoint_every=10".into(),
        "train.val_batches=1".into(),
    ]);
    o.extend(extra.iter().map(|s| s.to_string()));
    Config::load(None, &o).unwrap()
}

fn mean(v: &[f32]) -> f32 {
    v.iter().sum::<f32>() / v.len() as f32
}

#[test]
fn losses_fall_and_the_export_runs_in_the_core() {
    let data = tmp("learn.zarr");
    write_dataset(&data, 6, 30, 1);
    let run = tmp("learn-run");
    let cfg = small_config(&data, 80, &[]);
    let s = train::train(&cfg, &TrainOptions::new(run.to_path_buf())).unwrap();
    assert_eq!(s.steps, 80);
    let ms: Vec<_> = read_metrics(&run.join("metrics.jsonl"))
        .unwrap()
        .into_iter()
        .filter(|m| m.kind == "train")
        .collect();
    let diff: Vec<f32> = ms.iter().map(|m| m.diffusion).collect();
    let rec: Vec<f32> = ms.iter().map(|m| m.recon_image.unwrap()).collect();
    let (d0, d1) = (mean(&diff[..10]), mean(&diff[diff.len() - 10..]));
    let (r0, r1) = (mean(&rec[..10]), mean(&rec[rec.len() - 10..]));
    println!("diffusion loss {d0:.4} -> {d1:.4}, image reconstruction {r0:.4} -> {r1:.4}");
    assert!(d1 < 0.6 * d0, "diffusion loss did not fall: {d0} -> {d1}");
    assert!(
        r1 < 0.8 * r0,
        "reconstruction loss did not fall: {r0} -> {r1}"
    );
    assert!(run.join("loss.png").is_file() && run.join("reconstruction.png").is_file());

    let bytes = crossway_train::export::export_run(&run).unwrap();
    let model = Model::parse(&bytes).unwrap();
    let policy = crossway_core::policy::Policy::new(&model).unwrap();
    assert_eq!(policy.frame_len(), FRAME * FRAME * 3);
}

#[test]
fn reconstruction_gradients_reach_the_unet() {
    let data = tmp("grad.zarr");
    write_dataset(&data, 3, 24, 2);
    let cfg = small_config(&data, 1, &[]);
    let ds = Dataset::load(&cfg.data, 16, 2, 8).unwrap();
    let (unet, encoder) = cfg
        .core_configs(ds.action_dim(), ds.low_dim_width, ds.frame_size())
        .unwrap();
    let shape = ModelShape {
        unet: unet.clone(),
        encoder,
        n_obs: 2,
        decoder: cfg.decoder.clone(),
    };
    let device = Device::flex().autodiff();
    let model = Crossway::seeded(shape.clone(), &device, 0);
    let hb = ds.batch(&ds.train[..4], 28, None, Some(0));
    let db = to_device(&hb, &shape, FRAME, 16, &device);
    let acp = alphas_cumprod(100);
    let nb = noise_batch(
        &mut SplitRng::new(3),
        &hb.actions,
        [4, 16, 2],
        &acp,
        &device,
    );
    let l = model.losses(
        &db.inputs,
        nb.noisy,
        nb.steps,
        nb.noise,
        db.target_images,
        db.target_low_dim,
    );
    // Only the reconstruction loss: its gradient must reach the U-Net's first down block.
    let grads = GradientsParams::from_grads(l.recon_image.unwrap().backward(), &model);
    let i = model
        .core
        .specs
        .iter()
        .position(|s| {
            matches!(
                s.name.layer,
                Layer::BlockConv {
                    stage: Stage::Down(0),
                    block: 0,
                    conv: 0,
                    norm: false
                }
            )
        })
        .unwrap();
    let g: Tensor<1> = grads
        .get(model.core.tensors[i].id)
        .expect("no gradient from the reconstruction loss reaches the U-Net");
    let norm = g.square().sum().into_scalar::<f32>().sqrt();
    println!("|d recon / d down_modules.0.0.blocks.0.block.0.weight| = {norm:.3e}");
    assert!(
        norm > 1e-8,
        "the decoder is not connected to the intersection"
    );
}

/// A run that fails mid-way (here its loss diverges) reports the error at once, while the
/// batch thread, blocked two batches ahead, is told to stop instead of being waited for.
#[test]
fn a_run_that_fails_mid_way_returns_its_error() {
    let data = tmp("diverge.zarr");
    write_dataset(&data, 6, 30, 1);
    let run = tmp("diverge-run");
    let cfg = small_config(&data, 400, &["train.lr=1e30", "train.warmup_steps=0"]);
    let (tx, rx) = std::sync::mpsc::channel();
    let out = run.to_path_buf();
    std::thread::spawn(move || {
        let _ = tx.send(train::train(&cfg, &TrainOptions::new(out)).map(|s| s.steps));
    });
    let result = rx
        .recv_timeout(std::time::Duration::from_secs(120))
        .expect("the failed run did not return within 120 s");
    let err = format!(
        "{:#}",
        result.expect_err("a loss of 1e30-sized weights stayed finite")
    );
    assert!(err.contains("loss became"), "{err}");
}

#[test]
fn a_killed_run_resumes_to_the_same_result() {
    let data = tmp("resume.zarr");
    write_dataset(&data, 4, 24, 4);
    let cfg = small_config(&data, 20, &[]);
    let whole = tmp("resume-whole");
    train::train(&cfg, &TrainOptions::new(whole.to_path_buf())).unwrap();
    let parts = tmp("resume-parts");
    train::train(
        &cfg,
        &TrainOptions {
            stop_after: Some(13),
            ..TrainOptions::new(parts.to_path_buf())
        },
    )
    .unwrap();
    // A second start without --resume refuses to overwrite the run.
    let err = train::train(&cfg, &TrainOptions::new(parts.to_path_buf())).unwrap_err();
    assert!(format!("{err:#}").contains("--resume"), "{err:#}");
    train::train(
        &cfg,
        &TrainOptions {
            resume: true,
            ..TrainOptions::new(parts.to_path_buf())
        },
    )
    .unwrap();
    // Byte for byte (tests/reproducible.rs compares the checkpoints and exports too).
    let a = std::fs::read(whole.join("metrics.jsonl")).unwrap();
    let b = std::fs::read(parts.join("metrics.jsonl")).unwrap();
    assert!(a == b, "the resumed run's metrics differ");
}

#[test]
fn bad_datasets_are_refused_by_name() {
    let data = tmp("bad.zarr");
    write_dataset(&data, 2, 20, 5);
    let cfg = small_config(&data, 1, &["data.action_key=\"nope\""]);
    let err = format!("{:#}", Dataset::load(&cfg.data, 16, 2, 8).err().unwrap());
    assert!(
        err.contains("bad.zarr") && err.contains("/data/nope"),
        "{err}"
    );

    // A NaN in the actions and an empty episode.
    let nan = tmp("nan.zarr");
    write_rows(&nan, &[0.0, 1.0, f32::NAN, 0.0, 0.0, 0.0, 1.0, 1.0], &[4]);
    let cfg = small_config(&nan, 1, &[]);
    let err = format!("{:#}", Dataset::load(&cfg.data, 16, 2, 8).err().unwrap());
    assert!(
        err.contains("/data/action") && err.contains("non-finite") && err.contains("row 1"),
        "{err}"
    );

    let empty = tmp("empty.zarr");
    write_rows(&empty, &[0.0; 8], &[2, 2, 4]);
    let cfg = small_config(&empty, 1, &[]);
    let err = format!("{:#}", Dataset::load(&cfg.data, 16, 2, 8).err().unwrap());
    assert!(err.contains("episode 1 is empty"), "{err}");

    // Frames that are not square.
    let wide = tmp("wide.zarr");
    let w = ReplayWriter::create(&wide).unwrap();
    w.write_f32(
        "img",
        &[FRAME, FRAME + 4, 3],
        &vec![0.0; 4 * FRAME * (FRAME + 4) * 3],
        4,
    )
    .unwrap();
    w.write_f32("state", &[5], &[0.0; 20], 4).unwrap();
    w.write_f32("action", &[2], &[0.0; 8], 4).unwrap();
    w.write_episode_ends(&[4]).unwrap();
    let cfg = small_config(&wide, 1, &[]);
    let err = format!("{:#}", Dataset::load(&cfg.data, 16, 2, 8).err().unwrap());
    assert!(
        err.contains("wide.zarr") && err.contains("img") && err.contains("square"),
        "{err}"
    );
}

#[test]
fn every_decoder_design_and_backend_trains() {
    let data = tmp("designs.zarr");
    write_dataset(&data, 3, 24, 6);
    let cases: &[&[&str]] = &[
        &["decoder.design=\"baseline\""],
        &["decoder.design=\"b\""],
        &["decoder.design=\"c\""],
        &["decoder.design=\"d\""],
        &["decoder.visual_only=true"],
        &["decoder.future=3"],
        &[
            "decoder.stages=1",
            "decoder.channels=[16]",
            "decoder.image_size=8",
        ],
        #[cfg(feature = "ndarray")]
        &["train.backend=\"ndarray\""],
        &[
            "preset=\"lowdim\"",
            "model.trunk=\"none\"",
            "data.image_key=\"none\"",
        ],
    ];
    for (i, extra) in cases.iter().enumerate() {
        let lowdim = extra.iter().any(|e| e.contains("lowdim"));
        let mut cfg = small_config(&data, 3, extra);
        if lowdim {
            assert_eq!(cfg.data.image_key, None, "the lowdim preset takes no image");
            cfg.data.low_dim = vec![crossway_datasets::LowDimKey {
                key: "state".into(),
                take: None,
            }];
        }
        let run = tmp(&format!("design-{i}"));
        let s = train::train(&cfg, &TrainOptions::new(run.to_path_buf()))
            .unwrap_or_else(|e| panic!("{extra:?}: {e:#}"));
        assert_eq!(s.steps, 3, "{extra:?}");
        assert!(s.last.loss.is_finite(), "{extra:?}");
        let baseline = extra.iter().any(|e| e.contains("baseline")) || lowdim;
        assert_eq!(
            s.last.recon_image.is_some(),
            !baseline && !lowdim,
            "{extra:?}"
        );
        let bytes = crossway_train::export::export_run(&run).unwrap();
        Model::parse(&bytes).unwrap();
    }
}

#[test]
fn the_paper_preset_has_the_reference_sizes() {
    let cfg = Config::load(None, &["preset=\"paper\"".to_string()]).unwrap();
    let (unet, encoder) = cfg.core_configs(2, 2, 96).unwrap();
    assert_eq!(unet.global_cond_dim, 132);
    assert_eq!(unet.cond_dim(), 260);
    let u = crossway_core::params::unet_param_count(&unet);
    let mut e = 0u64;
    crossway_core::params::for_each_encoder_tensor(&encoder, &mut |_, s| {
        e += s.numel();
        Ok::<(), ()>(())
    })
    .unwrap();
    // torchvision's ResNet-18 has 11,689,512 parameters, 513,000 of them in the classifier;
    // GroupNorm has as many as BatchNorm. Then keypoints (512 -> 32), fc (64 -> 64), normalizer.
    assert_eq!(
        e,
        11_689_512 - 513_000 + (512 * 32 + 32) + (64 * 64 + 64) + 4
    );
    println!("paper preset: U-Net {u} values, encoder {e}");
    assert!((251_000_000..252_500_000).contains(&u), "{u}");
}
