//! The `crossway` binary end to end on the golden U-Net: import, inspect, sample with a trace.

use std::path::PathBuf;
use std::process::Command;

use crossway_test_support as support;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/golden/fixtures")
}

fn crossway(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_crossway"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// `crossway sample` on the window ending at `step` of `episode` of the dataset at `data`.
fn sample_from_dataset(
    model: &std::path::Path,
    data: &std::path::Path,
    episode: usize,
    step: usize,
) -> (bool, String, String) {
    let (episode, step) = (episode.to_string(), step.to_string());
    crossway(&[
        "sample",
        "--model",
        model.to_str().unwrap(),
        "--dataset",
        data.to_str().unwrap(),
        "--episode",
        &episode,
        "--step",
        &step,
    ])
}

#[test]
fn import_inspect_sample_trace() {
    let scratch = support::tmp_dir("cli", "scratch");
    let dir = scratch.path();
    let model = dir.join("a.crwy");
    let f = fixtures();
    let (ok, out, err) = crossway(&[
        "import",
        "--safetensors",
        f.join("unet_a.safetensors").to_str().unwrap(),
        "--config",
        f.join("unet_a.toml").to_str().unwrap(),
        "--out",
        model.to_str().unwrap(),
    ]);
    assert!(ok, "{out}{err}");
    let (ok, out, _) = crossway(&["inspect", model.to_str().unwrap()]);
    assert!(ok);
    assert!(out.contains("down_dims [8, 16, 32]"), "{out}");
    assert!(out.contains("parameters   93226"), "{out}");
    assert!(out.contains("MACs/step"), "{out}");

    let cond = dir.join("cond.json");
    let values: Vec<String> = (0..20)
        .map(|i| format!("{}", i as f32 * 0.1 - 1.0))
        .collect();
    std::fs::write(&cond, format!("{{\"cond\": [{}]}}", values.join(","))).unwrap();
    let trace = dir.join("trace.json");
    let (ok, out, err) = crossway(&[
        "sample",
        "--model",
        model.to_str().unwrap(),
        "--cond",
        cond.to_str().unwrap(),
        "--steps",
        "8",
        "--scheduler",
        "ddim",
        "--seed",
        "3",
        "--trace",
        trace.to_str().unwrap(),
    ]);
    assert!(ok, "{out}{err}");
    assert_eq!(
        out.lines()
            .filter(|l| l.trim_start().starts_with(char::is_numeric))
            .count(),
        16,
        "{out}"
    );
    let t: serde_json::Value = serde_json::from_slice(&std::fs::read(&trace).unwrap()).unwrap();
    assert_eq!(t["scheduler"], "ddim");
    let steps = t["steps"].as_array().unwrap();
    let ts: Vec<u64> = steps.iter().map(|s| s["t"].as_u64().unwrap()).collect();
    assert_eq!(ts, vec![84, 72, 60, 48, 36, 24, 12, 0]);
    for s in steps {
        for key in ["sample", "eps", "prev"] {
            assert_eq!(s[key].as_array().unwrap().len(), 32);
        }
    }
    // Each step's prev is the next step's sample.
    for w in steps.windows(2) {
        assert_eq!(w[0]["prev"], w[1]["sample"]);
    }

    // Bad inputs name what is wrong.
    std::fs::write(&cond, "{\"cond\": [1.0, 2.0]}").unwrap();
    let (ok, _, err) = crossway(&[
        "sample",
        "--model",
        model.to_str().unwrap(),
        "--cond",
        cond.to_str().unwrap(),
    ]);
    assert!(!ok);
    assert!(
        err.contains("cond.json") && err.contains("global_cond_dim is 20"),
        "{err}"
    );
    std::fs::write(&cond, format!("{{\"cond\": [{}]}}", values.join(","))).unwrap();
    let (ok, _, err) = crossway(&[
        "sample",
        "--model",
        model.to_str().unwrap(),
        "--cond",
        cond.to_str().unwrap(),
        "--steps",
        "101",
    ]);
    assert!(!ok);
    assert!(
        err.contains("101 inference steps exceed the 100 training timesteps"),
        "{err}"
    );
    let mut bytes = std::fs::read(&model).unwrap();
    let n = bytes.len();
    bytes[n - 3] ^= 0x40;
    let broken = dir.join("broken.crwy");
    std::fs::write(&broken, &bytes).unwrap();
    let (ok, _, err) = crossway(&["inspect", broken.to_str().unwrap()]);
    assert!(!ok);
    assert!(
        err.contains("broken.crwy") && err.contains("checksum mismatch"),
        "{err}"
    );
}

#[test]
fn train_export_and_sample_from_observations() {
    let scratch = support::tmp_dir("cli-train", "scratch");
    let dir = scratch.path();
    let data = fixtures().join("replay/pusht_like.zarr");
    let run = dir.join("run");
    let data_set = format!("data.path={:?}", data.to_str().unwrap());
    let mut args = vec!["train", "--out", run.to_str().unwrap(), "--set", &data_set];
    let sets = [
        "train.steps=2",
        "train.batch_size=4",
        "model.down_dims=[16, 32]",
        "model.step_embed_dim=16",
        "model.trunk_widths=[16]",
        "model.trunk_strides=[4]",
        "decoder.design=\"baseline\"",
    ];
    for s in &sets {
        args.extend(["--set", s]);
    }
    let (ok, out, err) = crossway(&args);
    assert!(ok, "{out}{err}");
    assert!(out.contains("trained 2 steps"), "{out}");
    let model = dir.join("m.crwy");
    let (ok, out, err) = crossway(&[
        "export",
        "--run",
        run.to_str().unwrap(),
        "--out",
        model.to_str().unwrap(),
    ]);
    assert!(ok, "{out}{err}");
    let (ok, out, _) = crossway(&["inspect", model.to_str().unwrap()]);
    assert!(
        ok && out.contains("encoder      low_dim 2, image 96x96 crop 84"),
        "{out}"
    );

    // The same observation given as a dataset window and as PNG frames + JSON.
    let m = model.to_str().unwrap();
    let (ok, from_dataset, err) = sample_from_dataset(&model, &data, 1, 4);
    assert!(ok, "{err}");
    let buf =
        crossway_datasets::ReplayBuffer::load(&data, "action", &["state".to_string()], Some("img"))
            .unwrap();
    let rows = buf.episode(1);
    let mut low = Vec::new();
    for (j, r) in [rows.start + 3, rows.start + 4].into_iter().enumerate() {
        let img = image::RgbImage::from_raw(96, 96, buf.images.as_ref().unwrap().row(r).to_vec())
            .unwrap();
        img.save(dir.join(format!("f{j}.png"))).unwrap();
        low.push(buf.low_dim[0].1.row(r)[..2].to_vec());
    }
    let obs = serde_json::json!({"low_dim": low, "images": ["f0.png", "f1.png"]});
    std::fs::write(dir.join("obs.json"), obs.to_string()).unwrap();
    let (ok, from_obs, err) = crossway(&[
        "sample",
        "--model",
        m,
        "--obs",
        dir.join("obs.json").to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    assert_eq!(from_obs, from_dataset);

    // Wrong inputs are named.
    std::fs::write(
        dir.join("bad.json"),
        r#"{"low_dim": [[1.0, 2.0]], "images": []}"#,
    )
    .unwrap();
    let (ok, _, err) = crossway(&[
        "sample",
        "--model",
        m,
        "--obs",
        dir.join("bad.json").to_str().unwrap(),
    ]);
    assert!(
        !ok && err.contains("bad.json") && err.contains("2 frames"),
        "{err}"
    );
    let (ok, _, err) = crossway(&["train", "--out", run.to_str().unwrap(), "--set", &data_set]);
    assert!(!ok && err.contains("--resume"), "{err}");

    // The model in closed loop on Push-T through the core, twice: the same seeds give the
    // same episodes.
    let eval_dir = dir.join("eval");
    let eval = |out: &std::path::Path| {
        crossway(&[
            "eval",
            "--model",
            m,
            "--episodes",
            "2",
            "--max-steps",
            "24",
            "--steps",
            "4",
            "--out",
            out.to_str().unwrap(),
            "--gifs",
            "1",
        ])
    };
    let (ok, out, err) = eval(&eval_dir);
    assert!(
        ok && out.contains("score") && out.contains("success rate"),
        "{out}{err}"
    );
    let csv = std::fs::read_to_string(eval_dir.join("episodes.csv")).unwrap();
    assert_eq!(csv.lines().count(), 3, "{csv}");
    assert!(
        csv.lines()
            .all(|l| !l.contains(",24,") || l.contains("false")),
        "{csv}"
    );
    let gif = std::fs::read(eval_dir.join("episode_100000.gif")).unwrap();
    assert_eq!(&gif[..6], b"GIF89a");
    assert!(!eval_dir.join("episode_100001.gif").exists());
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(eval_dir.join("eval.json")).unwrap())
            .unwrap();
    assert_eq!(json["summary"]["episodes"], 2);
    let (ok, _, err) = eval(&dir.join("eval2"));
    assert!(ok, "{err}");
    assert_eq!(
        std::fs::read_to_string(dir.join("eval2/episodes.csv")).unwrap(),
        csv
    );
    // The int8 export of the same run: calibrated on the run's data, smaller, and runs
    // through sample and eval like the f32 one.
    let m8 = dir.join("m8.crwy");
    let (ok, out, err) = crossway(&[
        "export",
        "--run",
        run.to_str().unwrap(),
        "--out",
        m8.to_str().unwrap(),
        "--quantize",
        "int8",
        "--calib",
        "4",
    ]);
    assert!(ok, "{out}{err}");
    let (ok, out, _) = crossway(&["inspect", m8.to_str().unwrap()]);
    assert!(
        ok && out.contains("U-Net, int8")
            && out.contains("bytes for Policy::act")
            && !out.contains(" 0 i8"),
        "{out}"
    );
    assert!(std::fs::metadata(&m8).unwrap().len() < std::fs::metadata(&model).unwrap().len());
    let (ok, from_int8, err) = sample_from_dataset(&m8, &data, 1, 4);
    assert!(ok && from_int8.contains("actions"), "{from_int8}{err}");
    let (ok, out, err) = crossway(&[
        "eval",
        "--model",
        m8.to_str().unwrap(),
        "--episodes",
        "1",
        "--max-steps",
        "8",
        "--steps",
        "2",
    ]);
    assert!(ok && out.contains("score"), "{out}{err}");

    // The controller is a model or the expert, not both.
    let (ok, _, err) = crossway(&["eval", "--expert", "--model", m]);
    assert!(!ok && err.contains("cannot be used with"), "{err}");
    let (ok, _, err) = crossway(&["eval"]);
    assert!(!ok && err.contains("exactly one"), "{err}");
}

/// The edge preset's config for LeRobot datasets (configs/edge-lerobot.toml), its model and
/// decoder as they are, on the committed LeRobot fixture: train, export, quantize on the
/// dataset and sample from one of its windows, the keys taken from the dataset's format.
#[test]
fn train_quantize_and_sample_on_a_lerobot_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let data = fixtures().join("lerobot/dataset-av1");
    let config = fixtures().join("../../../configs/edge-lerobot.toml");
    let run = dir.path().join("run");
    let data_set = format!("data.path={:?}", data.to_str().unwrap());
    let mut args = vec![
        "train",
        "--config",
        config.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
        "--set",
        &data_set,
    ];
    let sets = [
        "data.val_ratio=0.34",
        "train.steps=2",
        "train.batch_size=4",
        "train.val_batches=1",
    ];
    for s in &sets {
        args.extend(["--set", s]);
    }
    let (ok, out, err) = crossway(&args);
    assert!(ok, "{out}{err}");
    assert!(out.contains("trained 2 steps"), "{out}");
    let model = dir.path().join("m.crwy");
    let m = model.to_str().unwrap();
    let (ok, out, err) = crossway(&["export", "--run", run.to_str().unwrap(), "--out", m]);
    assert!(ok, "{out}{err}");
    let (ok, out, _) = crossway(&["inspect", m]);
    assert!(
        ok && out.contains("encoder      low_dim 2, image 96x96 crop 84") && out.contains("agent"),
        "{out}"
    );
    let int8 = dir.path().join("m-int8.crwy");
    let (ok, out, err) = crossway(&[
        "quantize",
        "--model",
        m,
        "--dataset",
        data.to_str().unwrap(),
        "--out",
        int8.to_str().unwrap(),
        "--calib",
        "8",
    ]);
    assert!(ok && out.contains("quantized"), "{out}{err}");
    let (ok, out, err) = sample_from_dataset(&int8, &data, 1, 4);
    assert!(ok && out.contains("actions"), "{out}{err}");
}

#[test]
fn gen_demos_then_replay() {
    let scratch = support::tmp_dir("cli-demos", "scratch");
    let dir = scratch.path();
    let out = dir.join("d.zarr");
    let (ok, text, err) = crossway(&[
        "gen-demos",
        "--episodes",
        "2",
        "--seed",
        "3",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        ok && text.contains("2 expert episodes from seed 3"),
        "{text}{err}"
    );
    let (ok, text, err) = crossway(&["replay", "--dataset", out.to_str().unwrap()]);
    assert!(
        ok && text.contains("2 episodes: worst agent"),
        "{text}{err}"
    );
    let (ok, _, err) = crossway(&[
        "replay",
        "--dataset",
        dir.join("none.zarr").to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("none.zarr"), "{err}");
}

/// The main job at toy size, the firmware included (QEMU): every stage runs, the report
/// holds the summary and its figures exist, and a rerun redoes nothing.
#[test]
fn quickstart_runs_every_stage_and_resumes() {
    // `--out` does not exist yet: quickstart creates it.
    let scratch = support::tmp_dir("quickstart", "scratch");
    let dir = scratch.path().join("out");
    let out = dir.to_str().unwrap();
    let args = [
        "quickstart",
        "--out",
        out,
        "--demos",
        "3",
        "--steps",
        "2",
        "--batch",
        "4",
        "--episodes",
        "1",
        "--sweep-episodes",
        "1",
        "--calib",
        "2",
    ];
    let (ok, stdout, stderr) = crossway(&args);
    assert!(ok, "{stdout}\n{stderr}");
    for f in [
        "report.md",
        "score_vs_steps.png",
        "run/loss.png",
        "run/reconstruction.png",
        "eval-f32/episode_100000.gif",
        "eval-int8/episode_100000.gif",
        "policy-f32.crwy",
        "policy-int8.crwy",
    ] {
        assert!(dir.join(f).is_file(), "{f} missing\n{stderr}");
    }
    let report = std::fs::read_to_string(dir.join("report.md")).unwrap();
    for needle in [
        "| Push-T score, 1 seeds from 100000, DDIM-10",
        "| action error vs f32",
        "Cortex-M7, QEMU mps2-an500",
        "Cortex-M4, QEMU mps2-an386",
        "| firmware vs the host's int8 policy | | bit-identical |",
        "| flash, stm32h743: model + firmware code | | ",
        "| RAM: statics (scratch included) + stack high-water | | ",
        "## Firmware (int8, QEMU)",
        "| DDIM-16 | 1 |",
    ] {
        assert!(report.contains(needle), "{needle:?} not in\n{report}");
    }
    let stages = std::fs::read_dir(dir.join("stages")).unwrap().count();
    assert_eq!(stages, 13, "{stderr}");

    // Rerun: every stage is recorded, none runs again.
    let (ok, stdout, stderr) = crossway(&args);
    assert!(ok, "{stdout}\n{stderr}");
    assert_eq!(stderr.matches("skipped").count(), 13, "{stderr}");
    assert!(!stderr.contains(" ...\n"), "{stderr}");
    // Other settings in the same directory are refused.
    let mut other = args.to_vec();
    other[6] = "3";
    let (ok, _, stderr) = crossway(&other);
    assert!(!ok && stderr.contains("other settings"), "{stderr}");
}

/// `bench --train --whole-run` trains its two runs on the data it is given and reports the
/// loop's time per step beside the bare step, with the loop's parts (the figures themselves
/// are measurements, not checked here).
#[test]
fn bench_whole_run_reports_the_loop_beside_the_bare_step() {
    let data = fixtures().join("replay/pusht_like.zarr");
    let mut args = vec![
        "bench",
        "--train",
        "edge",
        "--backend",
        "flex",
        "--design",
        "baseline",
        "--batch",
        "4",
        "--seconds",
        "0.01",
        "--whole-run",
        "--measure-steps",
        "2",
        "--data",
        data.to_str().unwrap(),
    ];
    let sets = [
        "model.down_dims=[16, 32]",
        "model.step_embed_dim=16",
        "model.trunk_widths=[16]",
        "model.trunk_strides=[4]",
        "train.val_batches=1",
    ];
    for s in &sets {
        args.extend(["--set", s]);
    }
    let (ok, out, err) = crossway(&args);
    assert!(ok, "{err}");
    let line = out
        .lines()
        .find(|l| l.starts_with("whole run edge   baseline flex     batch   4:"))
        .unwrap_or_else(|| panic!("no whole-run line in\n{out}"));
    assert!(
        line.contains("s/step") && line.contains("the bare step"),
        "{line}"
    );
    let parts = out
        .lines()
        .find(|l| l.trim_start().starts_with("per step:"))
        .unwrap_or_else(|| panic!("no per-step parts in\n{out}"));
    for part in [
        "batch wait",
        "forward",
        "backward",
        "optimizer",
        "ema",
        "checkpoints",
    ] {
        assert!(parts.contains(part), "{part} missing from {parts}");
    }
    assert!(
        out.lines().any(|l| l
            .trim_start()
            .starts_with("beside the loop: the batch thread")),
        "no batch-thread line in\n{out}"
    );
}

/// The trainer config of the tiny experiments below, `DIR/train.toml`: the edge preset, two
/// steps of batch 4, a checkpoint at each.
fn write_tiny_train_config(dir: &std::path::Path) {
    std::fs::write(
        dir.join("train.toml"),
        "preset = \"edge\"\n[data]\npath = \"demos.zarr\"\n\
         [train]\nbatch_size = 4\nsteps = 2\ncheckpoint_every = 1\nval_batches = 1\n",
    )
    .unwrap();
}

/// `experiment --only` trains the named run alone and leaves the others pending; a later
/// invocation trains the rest and takes the first from its records, training nothing twice.
#[test]
fn experiment_only_trains_the_named_runs_and_the_rest_later() {
    let dir = tempfile::tempdir().unwrap();
    write_tiny_train_config(dir.path());
    let config = dir.path().join("experiment.toml");
    std::fs::write(
        &config,
        "name = \"only\"\ntrain_config = \"train.toml\"\nseeds = [0]\n\
         [demos]\nepisodes = 3\nseed = 0\n\
         [[variant]]\nname = \"baseline\"\nset = ['decoder.design = \"baseline\"']\n\
         [[variant]]\nname = \"crossway\"\nset = ['decoder.design = \"a\"']\n\
         [eval]\nepisodes = 1\nseed = 100000\nscheduler = \"ddim\"\nsteps = 2\n",
    )
    .unwrap();
    let out = dir.path().join("out");
    let run = |extra: &[&str]| {
        let mut args = vec![
            "experiment",
            "--config",
            config.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend(extra);
        crossway(&args)
    };
    let results = || -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(out.join("results.json")).unwrap()).unwrap()
    };

    let (ok, _, stderr) = run(&["--only", "nobody-seed0"]);
    assert!(!ok, "{stderr}");
    assert!(
        stderr.contains("--only nobody-seed0") && stderr.contains("baseline-seed0, crossway-seed0"),
        "{stderr}"
    );

    let (ok, stdout, stderr) = run(&["--only", "crossway-seed0"]);
    assert!(ok, "{stdout}\n{stderr}");
    let r = results();
    assert_eq!(r["runs"].as_array().unwrap().len(), 1, "{stderr}");
    assert_eq!(r["runs"][0]["variant"], "crossway");
    assert_eq!(r["pending"], serde_json::json!(["baseline-seed0"]));
    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    assert!(md.contains("| baseline | not run yet |"), "{md}");
    assert!(md.contains("Not run yet (1 of 2 runs"), "{md}");
    // The run's host, from its provenance, which is kept beside the stage records.
    let live = out.join("runs/crossway-seed0/provenance.json");
    let prov: serde_json::Value = serde_json::from_slice(&std::fs::read(&live).unwrap()).unwrap();
    let host = &r["runs"][0]["trained_on"][0];
    assert_eq!(host["cpu"], prov["invocations"][0]["cpu"]);
    assert_eq!(host["simd"], prov["invocations"][0]["simd"]["gemm"]);
    assert_eq!(host["from_steps"], serde_json::json!([0]));
    let kept = out.join("stages/provenance-crossway-seed0.json");
    assert_eq!(std::fs::read(&kept).unwrap(), std::fs::read(&live).unwrap());
    let row = format!(
        "| crossway-seed0 | {} | {} |",
        host["cpu"].as_str().unwrap(),
        host["simd"].as_str().unwrap()
    );
    assert!(md.contains(&row), "{row:?} not in\n{md}");
    // Without its run directory (records copied elsewhere) the kept copy names the host.
    std::fs::remove_dir_all(out.join("runs/crossway-seed0")).unwrap();

    // Without --only: the baseline trains, the recorded run's three stages are read back.
    let (ok, stdout, stderr) = run(&[]);
    assert!(ok, "{stdout}\n{stderr}");
    assert!(
        stderr.contains("train baseline-seed0 (2 steps) ..."),
        "{stderr}"
    );
    for stage in [
        "train crossway-seed0",
        "export crossway-seed0",
        "evaluate crossway-seed0",
    ] {
        assert!(
            stderr
                .lines()
                .any(|l| l.contains(stage) && l.ends_with("skipped")),
            "{stage} was not skipped:\n{stderr}"
        );
    }
    let r2 = results();
    assert_eq!(r2["runs"].as_array().unwrap().len(), 2, "{stderr}");
    assert_eq!(r2["pending"], serde_json::json!([]));
    assert_eq!(r2["runs"][1]["variant"], "crossway");
    assert_eq!(r2["runs"][1]["trained_on"], r["runs"][0]["trained_on"]);
}

/// A variant with `demos` of its own trains on its own set of expert episodes, recorded once
/// as stage `demos-<episodes>`, and results.md gives the score against demonstrations.
#[test]
fn experiment_variants_train_on_their_own_demonstrations() {
    let dir = tempfile::tempdir().unwrap();
    write_tiny_train_config(dir.path());
    let config = dir.path().join("experiment.toml");
    std::fs::write(
        &config,
        "name = \"demos\"\ntrain_config = \"train.toml\"\nseeds = [0]\n\
         [demos]\nepisodes = 2\nseed = 0\n\
         [[variant]]\nname = \"d2\"\nset = ['decoder.design = \"baseline\"']\n\
         [[variant]]\nname = \"d3\"\nset = ['decoder.design = \"baseline\"']\ndemos = 3\n\
         [eval]\nepisodes = 1\nseed = 100000\nscheduler = \"ddim\"\nsteps = 2\n\
         [int8]\ncalib = 4\n",
    )
    .unwrap();
    let out = dir.path().join("out");
    let args = [
        "experiment",
        "--config",
        config.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    let (ok, stdout, stderr) = crossway(&args);
    assert!(ok, "{stdout}\n{stderr}");
    let r: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(r["demos"]["result"]["episodes"], 2);
    assert_eq!(r["variant_demos"][0]["result"]["episodes"], 3, "{r}");
    assert!(out.join("demos-3.zarr").is_dir() && out.join("stages/demos-3.json").is_file());
    // Each run's dataset is its variant's.
    for (run, data) in [("d2-seed0", "demos.zarr"), ("d3-seed0", "demos-3.zarr")] {
        let cfg = std::fs::read_to_string(out.join("runs").join(run).join("config.toml")).unwrap();
        let want = format!("path = \"{}\"", out.join(data).display());
        assert!(cfg.contains(&want), "{run}: {want} not in {cfg}");
    }
    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    assert!(md.contains("## Score against demonstrations"), "{md}");
    assert!(md.contains("| d3 | 3 | "), "{md}");
    assert!(out.join("score_vs_demos.png").is_file());
    // [int8]: the best run quantized, its file read back as int8 and evaluated.
    let best = r["best"].as_str().unwrap();
    assert_eq!(r["int8"]["run"], best, "{r}");
    let int8 = out.join("models").join(format!("{best}-int8-calib4.crwy"));
    let bytes = std::fs::read(&int8).unwrap();
    let model = crossway_core::model_file::Model::parse(&bytes).unwrap();
    assert!(model.int8_unet().is_ok(), "{} is not int8", int8.display());
    assert_eq!(r["int8"]["eval"]["result"]["summary"]["episodes"], 1);
    assert!(md.contains("## int8") && md.contains("| int8 | "), "{md}");
    // Run again: both sets are taken from their records.
    let (ok, stdout, stderr) = crossway(&args);
    assert!(ok, "{stdout}\n{stderr}");
    for set in ["record 2 expert", "record 3 expert"] {
        assert!(
            stderr
                .lines()
                .any(|l| l.contains(set) && l.ends_with("skipped")),
            "{set} was not skipped:\n{stderr}"
        );
    }
    // Another calibration count is another model: quantized and evaluated anew beside the
    // first, whose file and records stay.
    let text = std::fs::read_to_string(&config).unwrap();
    std::fs::write(&config, text.replace("calib = 4", "calib = 2")).unwrap();
    let (ok, stdout, stderr) = crossway(&args);
    assert!(ok, "{stdout}\n{stderr}");
    let r: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(r["int8"]["calib"], 2, "{r}");
    let quantize = format!("quantize {best} to int8 (2 calibration windows)");
    assert!(
        stderr
            .lines()
            .any(|l| l.contains(&quantize) && !l.ends_with("skipped")),
        "{quantize} did not run:\n{stderr}"
    );
    let int8_2 = out.join("models").join(format!("{best}-int8-calib2.crwy"));
    assert!(int8_2.is_file() && int8.is_file(), "{stderr}");
    assert!(std::fs::read_to_string(out.join("results.md"))
        .unwrap()
        .contains(&format!("`models/{best}-int8-calib2.crwy`")));
    // The experiment gains a variant after its last: only its run trains. A changed variant
    // is another experiment, refused before anything trains.
    let text = std::fs::read_to_string(&config).unwrap();
    let grown = text.replace(
        "[eval]",
        "[[variant]]\nname = \"d3b\"\nset = ['decoder.design = \"baseline\"']\ndemos = 3\n\
         seeds = [1]\n[eval]",
    );
    std::fs::write(&config, &grown).unwrap();
    let (ok, stdout, stderr) = crossway(&args);
    assert!(ok, "{stdout}\n{stderr}");
    assert!(stderr.contains("gains variant(s) d3b"), "{stderr}");
    let r: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(r["runs"].as_array().unwrap().len(), 3, "{r}");
    assert!(stderr.contains("train d2-seed0") && stderr.contains("skipped"));
    std::fs::write(&config, grown.replace("name = \"d2\"", "name = \"d2x\"")).unwrap();
    let (ok, _, stderr) = crossway(&args);
    assert!(
        !ok && stderr.contains("holds another experiment"),
        "{stderr}"
    );
}
