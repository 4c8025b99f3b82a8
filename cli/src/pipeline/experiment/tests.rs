use std::path::PathBuf;

use super::*;
use crossway_train::train::provenance::{Invocation, Simd};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
fn the_committed_experiment_resolves_every_run() {
    let path = repo().join("experiments/pusht-edge/experiment.toml");
    let (cfg, _) = ExperimentConfig::load(&path).unwrap();
    let base = path.parent().unwrap().join(&cfg.train_config);
    let demos = Path::new("x/demos.zarr");
    let designs: Vec<_> = cfg
        .variant
        .iter()
        .map(|v| {
            let rc = cfg.run_config(&base, v, 2, demos).unwrap();
            assert_eq!(rc.train.seed, 2);
            assert_eq!(rc.data.path, demos);
            assert_eq!(rc.preset, "edge");
            rc.decoder.design
        })
        .collect();
    assert_eq!(designs.len(), 2);
    assert_ne!(designs[0], designs[1], "the variants must differ");
    assert!(cfg.seeds.len() >= 3 && cfg.eval.episodes >= 50);
}

#[test]
fn every_committed_experiment_loads() {
    let mut n = 0;
    for entry in std::fs::read_dir(repo().join("experiments")).unwrap() {
        let path = entry.unwrap().path().join("experiment.toml");
        if path.is_file() {
            let (cfg, _) = ExperimentConfig::load(&path)
                .unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
            assert!(!cfg.plan().is_empty(), "{}", path.display());
            n += 1;
        }
    }
    assert!(n >= 4, "{n} experiments");
}

#[test]
fn bad_experiment_files_name_the_problem() {
    let dir = std::env::temp_dir().join(format!("crossway-exp-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("train.toml"), "preset = \"edge\"\n").unwrap();
    let good = "name = \"x\"\ntrain_config = \"train.toml\"\nseeds = [0]\n\
                [demos]\nepisodes = 2\nseed = 0\n\
                [[variant]]\nname = \"a\"\nset = ['decoder.design = \"a\"']\n\
                [eval]\nepisodes = 1\nseed = 0\nscheduler = \"ddim\"\nsteps = 4\n";
    let cases = [
        (good.replace("seeds = [0]", "seeds = []"), "seeds is empty"),
        (good.replace("name = \"a\"", "name = \"a b\""), "\"a b\""),
        (good.replace("\"ddim\"", "\"euler\""), "euler"),
        (
            good.replace("seeds = [0]", "seeds = [0]\ncolour = 1"),
            "colour",
        ),
        (good.replace("train.toml", "missing.toml"), "missing.toml"),
    ];
    for (text, needle) in cases {
        let p = dir.join("e.toml");
        std::fs::write(&p, &text).unwrap();
        let e = format!("{:#}", ExperimentConfig::load(&p).unwrap_err());
        assert!(e.contains(needle), "{needle:?} not in {e}");
    }
    // An override the trainer rejects fails when the file is read, before any run trains.
    let p = dir.join("e.toml");
    std::fs::write(&p, good.replace("decoder.design", "decoder.desing")).unwrap();
    let e = format!("{:#}", ExperimentConfig::load(&p).unwrap_err());
    assert!(e.contains("desing") && e.contains("variant a"), "{e}");
    // So does a sampler the schedule cannot take.
    std::fs::write(&p, good.replace("steps = 4", "steps = 500")).unwrap();
    let e = format!("{:#}", ExperimentConfig::load(&p).unwrap_err());
    assert!(e.contains("500 denoising steps"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

fn parse(text: &str) -> ExperimentConfig {
    toml::from_str(text).unwrap()
}

const TWO_VARIANTS: &str = "name = \"x\"\ntrain_config = \"train.toml\"\nseeds = [0, 1]\n\
    [demos]\nepisodes = 2\nseed = 0\n\
    [[variant]]\nname = \"base\"\n\
    [[variant]]\nname = \"extra\"\nseeds = [5]\n\
    [[variant]]\nname = \"a\"\n\
    [eval]\nepisodes = 1\nseed = 0\nscheduler = \"ddim\"\nsteps = 4\n";

#[test]
fn variants_with_their_own_seeds_train_after_the_grid() {
    let cfg = parse(TWO_VARIANTS);
    let plan: Vec<String> = cfg
        .plan()
        .iter()
        .map(|(v, seed)| run_name(&v.name, *seed))
        .collect();
    assert_eq!(
        plan,
        [
            "base-seed0",
            "a-seed0",
            "base-seed1",
            "a-seed1",
            "extra-seed5"
        ]
    );
    // An experiment stored before variants could have seeds reads back equal.
    let json = serde_json::to_string(&parse(&TWO_VARIANTS.replace("seeds = [5]\n", ""))).unwrap();
    assert!(
        !json.contains("\"seeds\":null") && !json.contains("curve"),
        "{json}"
    );
}

#[test]
fn curve_steps_and_variant_seeds_are_checked() {
    let dir = std::env::temp_dir().join(format!("crossway-exp-curve-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("train.toml"), "preset = \"edge\"\n").unwrap();
    let p = dir.join("e.toml");
    for (text, needle) in [
        (
            TWO_VARIANTS.replace("seeds = [5]", "seeds = []"),
            "variant \"extra\": seeds is empty",
        ),
        (
            TWO_VARIANTS.replace("[demos]", "curve = [200, 100]\n[demos]"),
            "curve = [200, 100]",
        ),
        (
            TWO_VARIANTS.replace("[demos]", "curve = [0]\n[demos]"),
            "curve = [0]",
        ),
        (
            TWO_VARIANTS.replace("seeds = [5]", "seeds = [5]\ndemos = 0"),
            "variant \"extra\": demos = 0 is outside",
        ),
        (
            TWO_VARIANTS
                .replace("seed = 0\n[[variant]]", "seed = 4294967000\n[[variant]]")
                .replace("seeds = [5]", "seeds = [5]\ndemos = 500"),
            "variant \"extra\": demos = 500 expert episodes from demos.seed = 4294967000",
        ),
    ] {
        std::fs::write(&p, text).unwrap();
        let e = format!("{:#}", ExperimentConfig::load(&p).unwrap_err());
        assert!(e.contains(needle), "{needle:?} not in {e}");
    }
    std::fs::write(
        &p,
        TWO_VARIANTS.replace("[demos]", "curve = [100, 200]\n[demos]"),
    )
    .unwrap();
    assert_eq!(ExperimentConfig::load(&p).unwrap().0.curve, [100, 200]);
    std::fs::remove_dir_all(&dir).unwrap();
}

fn run_result(variant: &str, seed: u64, scores: &[(usize, f64)]) -> RunResult {
    let eval = |score: f64| Record {
        wall_s: 1.0,
        result: EvalResult {
            model: PathBuf::from("m.crwy"),
            scheduler: "ddim".into(),
            steps: 10,
            seed: 0,
            summary: crossway_pusht::eval::Summary {
                episodes: 50,
                score,
                score_std: 0.1,
                score_ci95: 0.03,
                success_rate: 0.0,
                success_ci95: 0.0,
                mean_steps: 300.0,
            },
        },
    };
    let train = |steps: usize| Record {
        wall_s: 1.0,
        result: TrainStats {
            steps,
            train_wall_s: 1.0,
            first_loss: 1.0,
            last_loss: 0.1,
            last_diffusion: 0.1,
            last_recon_image: None,
            val_diffusion: None,
            val_recon_image: None,
            steps_per_epoch: Some(50),
        },
    };
    let (&(end, last), points) = scores.split_last().unwrap();
    RunResult {
        variant: variant.into(),
        seed,
        train: train(end),
        eval: eval(last),
        curve: points
            .iter()
            .map(|&(step, s)| CurvePoint {
                step,
                train: train(step),
                eval: eval(s),
            })
            .collect(),
        trained_on: vec![],
    }
}

/// The results of `runs` with no sweep.
fn results_of(config: ExperimentConfig, runs: Vec<RunResult>) -> Results {
    Results {
        config,
        host: "test".into(),
        demos: Record {
            wall_s: 1.0,
            result: DemoStats {
                episodes: 2,
                kept: 2,
                steps: 100,
                expert_score: 1.0,
                expert_successes: 2,
            },
        },
        variant_demos: vec![],
        runs,
        best: None,
        sweep: vec![],
        int8: None,
        pending: vec![],
        wall_s: 1.0,
    }
}

#[test]
fn the_results_compare_every_variant_with_the_first_and_draw_the_curve() {
    let mut cfg = parse(TWO_VARIANTS);
    cfg.curve = vec![100];
    // The SciPy case of stats::welch: a = 0.362, 0.386, 0.483 against 0.336, 0.412, 0.426.
    let runs = vec![
        run_result("base", 0, &[(100, 0.2), (200, 0.336)]),
        run_result("a", 0, &[(100, 0.3), (200, 0.362)]),
        run_result("base", 1, &[(100, 0.3), (200, 0.412)]),
        run_result("a", 1, &[(100, 0.3), (200, 0.386)]),
        run_result("base", 2, &[(100, 0.4), (200, 0.426)]),
        run_result("a", 2, &[(100, 0.3), (200, 0.483)]),
        run_result("extra", 5, &[(100, 0.1), (200, 0.5)]),
    ];
    let r = results_of(cfg, runs);
    let dir = std::env::temp_dir().join(format!("crossway-exp-md-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let md = results_markdown(&r, &dir).unwrap();
    assert!(
        md.contains("| a | 3 | **+0.019** | -0.114 to +0.152 | 0.70 |"),
        "{md}"
    );
    assert!(md.contains("| extra | 1 | +0.109 | - (one seed"), "{md}");
    assert!(
        md.contains("| variant | step 100 | step 200 | steps an epoch |"),
        "{md}"
    );
    assert!(
        md.contains("| base | 0.300 ± 0.100 | 0.391 ± 0.048 | 50 |"),
        "{md}"
    );
    assert!(md.contains("| extra | 0.100 | 0.500 | 50 |"), "{md}");
    let png = std::fs::read(dir.join("learning_curve.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    std::fs::remove_dir_all(&dir).unwrap();
}

fn reference(steps: &[usize], score: &[f64]) -> ReferenceCurve {
    ReferenceCurve {
        label: "torch".into(),
        source: "the same model in PyTorch, 30 episodes".into(),
        steps: steps.to_vec(),
        score: score.to_vec(),
    }
}

#[test]
fn reference_curves_join_the_learning_curve_and_epochs_are_given_where_recorded() {
    let mut cfg = parse(TWO_VARIANTS);
    cfg.curve = vec![100];
    cfg.reference = vec![reference(&[150, 200], &[0.25, 0.45])];
    let mut old = run_result("a", 0, &[(100, 0.3), (200, 0.362)]);
    // A record written before steps an epoch were recorded.
    old.train.result.steps_per_epoch = None;
    let runs = vec![
        run_result("base", 0, &[(100, 0.2), (200, 0.336)]),
        old,
        run_result("extra", 5, &[(100, 0.1), (200, 0.5)]),
    ];
    let r = results_of(cfg, runs);
    let dir = std::env::temp_dir().join(format!("crossway-exp-ref-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let md = results_markdown(&r, &dir).unwrap();
    for row in [
        "| variant | step 100 | step 150 | step 200 | steps an epoch |",
        "| base | 0.200 | - | 0.336 | 50 |",
        "| a | 0.300 | - | 0.362 | not recorded |",
        "| torch (reference) | - | 0.250 | 0.450 | |",
        "torch: the same model in PyTorch, 30 episodes",
    ] {
        assert!(md.contains(row), "{row:?} not in {md}");
    }
    let png = std::fs::read(dir.join("learning_curve.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn reference_curves_are_checked_and_change_no_run() {
    let dir = std::env::temp_dir().join(format!("crossway-exp-refs-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("train.toml"), "preset = \"edge\"\n").unwrap();
    let p = dir.join("e.toml");
    let with = |body: &str| format!("{TWO_VARIANTS}[[reference]]\nlabel = \"torch\"\n{body}");
    for (text, needle) in [
        (
            with("source = \"s\"\nsteps = [100, 200]\nscore = [0.5]\n"),
            "reference 0 (\"torch\"): 2 steps and 1 scores",
        ),
        (
            with("source = \"s\"\nsteps = [200, 100]\nscore = [0.5, 0.6]\n"),
            "steps = [200, 100]: steps must be positive and increasing",
        ),
        (
            with("source = \"s\"\nsteps = [100]\nscore = [79.0]\n"),
            "score 79 is outside [0, 1]",
        ),
        (
            with("source = \" \"\nsteps = [100]\nscore = [0.5]\n"),
            "label and source must not be empty",
        ),
    ] {
        std::fs::write(&p, text).unwrap();
        let e = format!("{:#}", ExperimentConfig::load(&p).unwrap_err());
        assert!(e.contains(needle), "{needle:?} not in {e}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
    // A directory made before a reference was added keeps its runs; other seeds do not.
    let before = parse(TWO_VARIANTS);
    let mut after = before.clone();
    after.reference = vec![reference(&[100], &[0.5])];
    assert!(before.same_runs(&after) && after.same_runs(&before));
    let mut reseeded = after.clone();
    reseeded.seeds = vec![7];
    assert!(!before.same_runs(&reseeded));
    // Records written before steps an epoch were recorded read back.
    let old = r#"{"steps": 10, "train_wall_s": 1.0, "first_loss": 1.0, "last_loss": 0.5,
        "last_diffusion": 0.5, "last_recon_image": null, "val_diffusion": null,
        "val_recon_image": null}"#;
    let t: TrainStats = serde_json::from_str(old).unwrap();
    assert_eq!(t.steps_per_epoch, None);
}

#[test]
fn the_best_run_in_int8_is_reported_beside_its_f32_score_with_its_firmware() {
    use crate::pipeline::stages::{
        ExportStats, FirmwareEstimate, FirmwareFigures, FirmwareInstructions, FirmwareMemory,
        FirmwareParity,
    };
    let mut cfg = parse(TWO_VARIANTS);
    cfg.int8 = Some(Int8Spec {
        calib: 64,
        firmware: true,
    });
    let runs = vec![
        run_result("base", 0, &[(200, 0.336)]),
        run_result("a", 0, &[(200, 0.362)]),
    ];
    let best = run_result("a", 0, &[(200, 0.31)]).eval;
    let mut r = results_of(cfg, runs);
    r.best = Some("a-seed0".into());
    r.int8 = Some(Int8Result {
        run: "a-seed0".into(),
        calib: 64,
        export: Record {
            wall_s: 1.0,
            result: ExportStats {
                path: PathBuf::from("models/a-seed0-int8-calib64.crwy"),
                bytes: 1_550_000,
            },
        },
        eval: best,
        firmware: Some(Record {
            wall_s: 1.0,
            result: FirmwareFigures {
                machine: "mps2-an500".into(),
                cpu: "Cortex-M7".into(),
                part: "STM32H743".into(),
                instructions: FirmwareInstructions {
                    encoder: 30.2e6,
                    unet_step: 6.6e6,
                    action_chunk: 96.0e6,
                },
                estimate: FirmwareEstimate {
                    clock_mhz: 480.0,
                    action_chunk_ms: 200.0,
                },
                memory: FirmwareMemory {
                    flash_code: 123_000,
                    flash_model: 1_550_000,
                    ram_static: 185_000,
                    stack_used: 23_600,
                },
                parity: FirmwareParity {
                    bit_identical: true,
                },
                f32_fit: "fits".into(),
                f32_model_bytes: 5_540_000,
            },
        }),
        firmware_missing: None,
    });
    let dir = std::env::temp_dir().join(format!("crossway-exp-int8-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let md = results_markdown(&r, &dir).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    for row in [
        "## int8",
        "The best run, `a-seed0`, quantized to int8 (activation ranges calibrated on 64",
        "`models/a-seed0-int8-calib64.crwy`, 1.55 MB",
        "| f32 | 0.362 ± 0.030 | 0.00 |",
        "| int8 | 0.310 ± 0.030 | 0.00 |",
        "bit-identical to the host's int8 policy; 96.0 M instructions per action chunk",
        "flash 1.67 MB (model 1.55 MB + code 123.0 KB); RAM 185.0 KB static + 23.6 KB stack",
    ] {
        assert!(md.contains(row), "{row:?} not in {md}");
    }
    // Without QEMU the int8 table stays and says why the firmware is missing.
    let q = r.int8.as_mut().unwrap();
    q.firmware = None;
    q.firmware_missing = Some("qemu-system-arm is not installed".into());
    let dir = std::env::temp_dir().join(format!("crossway-exp-int8q-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let md = results_markdown(&r, &dir).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(md.contains("| int8 | 0.310 ± 0.030 | 0.00 |"), "{md}");
    assert!(
        md.contains("The firmware did not run: qemu-system-arm is not installed"),
        "{md}"
    );
    // Adding [int8] to an experiment keeps its runs; a bad calibration fails on reading.
    assert!(parse(TWO_VARIANTS).same_runs(&r.config));
    let dir = std::env::temp_dir().join(format!("crossway-exp-int8c-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("train.toml"), "preset = \"edge\"\n").unwrap();
    let p = dir.join("e.toml");
    std::fs::write(&p, format!("{TWO_VARIANTS}[int8]\ncalib = 0\n")).unwrap();
    let e = format!("{:#}", ExperimentConfig::load(&p).unwrap_err());
    assert!(e.contains("int8.calib = 0 is outside"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn an_experiment_grows_only_by_variants_after_its_last() {
    let earlier = parse(TWO_VARIANTS);
    let mut grown = earlier.clone();
    grown.variant.push(Variant {
        name: "longer".into(),
        set: vec!["train.steps = 400".into()],
        seeds: Some(vec![0]),
        demos: Some(3),
    });
    grown.reference = vec![reference(&[100], &[0.5])];
    assert!(grown.extends(&earlier) && !earlier.extends(&grown));
    assert!(!earlier.extends(&earlier), "nothing added");
    // A variant put before the last one, or changed, or other seeds: another experiment.
    let mut inserted = earlier.clone();
    inserted.variant.insert(1, grown.variant[3].clone());
    assert!(!inserted.extends(&earlier));
    let mut changed = grown.clone();
    changed.variant[0].set = vec!["decoder.design = \"a\"".into()];
    assert!(!changed.extends(&earlier));
    let mut reseeded = grown.clone();
    reseeded.seeds = vec![0, 1, 2];
    assert!(!reseeded.extends(&earlier));
}

#[test]
fn a_runs_hosts_are_its_distinct_invocation_hosts() {
    let inv = |from_step: usize, simd: &str| Invocation {
        from_step,
        started_unix_s: 0,
        crossway: "0.1.0".into(),
        commit: "a614377a8da3".into(),
        computing_crates: vec![],
        cpu: "AMD EPYC (family 26, model 2, stepping 1)".into(),
        simd: Simd {
            gemm: simd.into(),
            trainer_kernels: simd.into(),
        },
        threads: 2,
        accelerator: None,
        os: "linux".into(),
        arch: "x86_64".into(),
    };
    let p = Provenance {
        invocations: vec![
            inv(0, "avx512f"),
            inv(2000, "avx512f"),
            inv(4000, "avx2+fma"),
        ],
    };
    let hosts = hosts_of(&p);
    assert_eq!(hosts.len(), 2, "{hosts:?}");
    assert_eq!(
        (hosts[0].simd.as_str(), &hosts[0].from_steps[..]),
        ("avx512f", &[0, 2000][..])
    );
    assert_eq!(
        (hosts[1].simd.as_str(), &hosts[1].from_steps[..]),
        ("avx2+fma", &[4000][..])
    );

    // A table over two extensions says so and names each run's.
    let mut a = run_result("base", 0, &[(200, 0.3)]);
    a.trained_on = hosts_of(&Provenance {
        invocations: vec![inv(0, "avx512f")],
    });
    let mut b = run_result("base", 1, &[(200, 0.4)]);
    b.trained_on = hosts_of(&Provenance {
        invocations: vec![inv(0, "avx2+fma")],
    });
    let c = run_result("base", 2, &[(200, 0.5)]);
    let r = results_of(parse(TWO_VARIANTS), vec![a, b, c]);
    let dir = std::env::temp_dir().join(format!("crossway-exp-hosts-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let md = results_markdown(&r, &dir).unwrap();
    for row in [
        "The runs come from more than one host",
        "| base-seed0 | AMD EPYC (family 26, model 2, stepping 1) | avx512f | a614377 | 0 |",
        "| base-seed1 | AMD EPYC (family 26, model 2, stepping 1) | avx2+fma | a614377 | 0 |",
        "| base-seed2 | not recorded (no provenance kept) |",
    ] {
        assert!(md.contains(row), "{row:?} not in\n{md}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

const DEMO_SETS: &str = "name = \"x\"\ntrain_config = \"train.toml\"\nseeds = [0, 1]\n\
    [demos]\nepisodes = 2\nseed = 7\n\
    [[variant]]\nname = \"base\"\n\
    [[variant]]\nname = \"base-d5\"\ndemos = 5\n\
    [[variant]]\nname = \"a-d5\"\nset = ['decoder.design = \"a\"']\ndemos = 5\n\
    [[variant]]\nname = \"base-d9\"\ndemos = 9\n\
    [eval]\nepisodes = 1\nseed = 0\nscheduler = \"ddim\"\nsteps = 4\n";

#[test]
fn variants_with_their_own_demonstrations_train_on_their_own_sets() {
    let cfg = parse(DEMO_SETS);
    assert_eq!(cfg.other_demo_sets(), [5, 9]);
    let out = Path::new("out");
    let paths: Vec<PathBuf> = cfg
        .variant
        .iter()
        .map(|v| demo_set_path(&cfg, out, cfg.episodes_of(v)))
        .collect();
    assert_eq!(
        paths,
        [
            out.join("demos.zarr"),
            out.join("demos-5.zarr"),
            out.join("demos-5.zarr"),
            out.join("demos-9.zarr")
        ]
    );
    // An experiment stored before variants could have their own demonstrations reads back
    // equal: the field is left out when unset.
    let json = serde_json::to_string(&parse(TWO_VARIANTS)).unwrap();
    assert!(!json.contains("demos\":null"), "{json}");
}

#[test]
fn the_results_draw_the_score_against_demonstrations() {
    let cfg = parse(DEMO_SETS);
    let demo_set = |episodes: usize, kept: usize| Record {
        wall_s: 1.0,
        result: DemoStats {
            episodes,
            kept,
            steps: 100 * kept,
            expert_score: 1.0,
            expert_successes: kept,
        },
    };
    let runs = vec![
        run_result("base", 0, &[(100, 0.4)]),
        run_result("base-d5", 0, &[(100, 0.6)]),
        run_result("a-d5", 0, &[(100, 0.5)]),
        run_result("base", 1, &[(100, 0.5)]),
        run_result("base-d5", 1, &[(100, 0.7)]),
        run_result("a-d5", 1, &[(100, 0.6)]),
    ];
    let mut r = results_of(cfg, runs);
    r.variant_demos = vec![demo_set(5, 4)];
    let dir = std::env::temp_dir().join(format!("crossway-exp-demos-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let md = results_markdown(&r, &dir).unwrap();
    assert!(md.contains("5 episodes (4 kept)"), "{md}");
    assert!(
        md.contains("- `base-d5`: the file as it is; 5 expert episodes"),
        "{md}"
    );
    let section = &md[md
        .find("## Score against demonstrations")
        .expect("no section")..];
    assert!(section.contains("from seed 7"), "{section}");
    // Each variant's set and mean ± std over its seeds; base-d9 was not run.
    for row in [
        "| base | 2 | 2 | 2 | 0.450 ± 0.071 | 0.00 ± 0.00 |",
        "| base-d5 | 5 | 4 | 2 | 0.650 ± 0.071 | 0.00 ± 0.00 |",
        "| a-d5 | 5 | 4 | 2 | 0.550 ± 0.071 | 0.00 ± 0.00 |",
        "| base-d9 | 9 | | | not run yet | |",
    ] {
        assert!(section.contains(row), "{row:?} not in {section}");
    }
    let png = std::fs::read(dir.join("score_vs_demos.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    // One seed has no spread to show.
    let one = results_of(
        parse(DEMO_SETS),
        vec![run_result("base-d5", 0, &[(100, 0.6)])],
    );
    let md = results_markdown(&one, &dir).unwrap();
    assert!(
        md.contains("| base-d5 | **0.600** (1 seed) | 0.00 |"),
        "{md}"
    );
    assert!(
        md.contains("| base-d5 | 5 | not recorded | 1 | 0.600 | 0.00 |"),
        "{md}"
    );
    // Without variants of their own sets there is no such section.
    let plain = results_of(
        parse(TWO_VARIANTS),
        vec![run_result("base", 0, &[(100, 0.4)])],
    );
    assert!(!results_markdown(&plain, &dir)
        .unwrap()
        .contains("against demonstrations"));
    std::fs::remove_dir_all(&dir).unwrap();
}
