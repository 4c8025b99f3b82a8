//! The trained models committed in `models/` (models/README.md): each evaluates on Push-T
//! episode for episode as its committed evaluation recorded, and the int8 ones run in the
//! Cortex-M firmware under QEMU bit for bit like the host core.

use std::path::{Path, PathBuf};
use std::time::Duration;

use crossway_core::model_file::Model;
use crossway_core::sampler::SamplerConfig;
use crossway_core::schedule::SchedulerKind;
use crossway_firmware_sim::parts::Machine;
use crossway_firmware_sim::{build, run, BuildOptions};
use crossway_pusht::eval::evaluate_model;
use crossway_pusht::pusht::MAX_STEPS;

fn models() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models")
}

/// A model file and its committed DDIM-10 evaluation on seeds 100000-100049.
const EVALUATED: [(&str, &str); 4] = [
    ("edge-baseline.crwy", "edge-baseline/eval-f32/eval.json"),
    (
        "edge-baseline-int8.crwy",
        "edge-baseline/eval-int8/eval.json",
    ),
    ("lowdim.crwy", "lowdim/eval-f32/eval.json"),
    ("lowdim-int8.crwy", "lowdim/eval-int8/eval.json"),
];

/// Episodes replayed per model (the first seeds of the committed evaluation).
const REPLAYED: usize = 2;

#[derive(serde::Deserialize)]
struct Recorded {
    episodes: Vec<RecordedEpisode>,
}

#[derive(serde::Deserialize)]
struct RecordedEpisode {
    seed: u32,
    max_reward: f64,
    success: bool,
    steps: usize,
}

#[test]
fn committed_models_replay_their_recorded_episodes() {
    let sampler = SamplerConfig {
        kind: SchedulerKind::Ddim,
        steps: 10,
    };
    for (file, eval) in EVALUATED {
        let bytes = std::fs::read(models().join(file)).unwrap_or_else(|e| panic!("{file}: {e}"));
        let model = Model::parse(&bytes).unwrap_or_else(|e| panic!("{file}: {e}"));
        let recorded: Recorded =
            serde_json::from_slice(&std::fs::read(models().join(eval)).unwrap()).unwrap();
        let first = &recorded.episodes[..REPLAYED];
        let seeds: Vec<u32> = first.iter().map(|e| e.seed).collect();
        let got = evaluate_model(&model, sampler, &seeds, MAX_STEPS, &|_| false, None).unwrap();
        for (g, r) in got.iter().zip(first) {
            println!(
                "{file} seed {}: best reward {:.4} in {} steps (recorded {:.4} in {})",
                g.seed, g.max_reward, g.steps, r.max_reward, r.steps
            );
            assert_eq!(
                (g.seed, g.steps, g.success),
                (r.seed, r.steps, r.success),
                "{file}"
            );
            assert!((g.max_reward - r.max_reward).abs() < 1e-9, "{file}");
        }
    }
}

#[test]
fn committed_int8_models_run_bit_exactly_in_the_firmware() {
    for (int8, f32) in [
        ("edge-baseline-int8.crwy", "edge-baseline.crwy"),
        ("lowdim-int8.crwy", "lowdim.crwy"),
    ] {
        let mut opts = BuildOptions::new(models().join(int8));
        opts.inputs = 1;
        opts.steps = 10;
        opts.f32_reference = Some(models().join(f32));
        let fw = build(&opts).unwrap_or_else(|e| panic!("{int8}: {e:#}"));
        let report = run(&fw, Machine::ALL[0], Duration::from_secs(600), None, 1.0)
            .unwrap_or_else(|e| panic!("{int8}: {e:#}"));
        println!("{int8}\n{}", report.table());
        assert!(
            report.bit_identical,
            "{int8}: the firmware differs from the host"
        );
    }
}
