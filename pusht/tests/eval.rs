//! The Push-T expert, demonstrations and closed-loop evaluation.

use crossway_host_common::rng::SplitRng;
use crossway_pusht::demos::{gen_demos, record_demo, replay_dataset};
use crossway_pusht::eval::{evaluate, summarize, Controller, ExpertController, RandomController};
use crossway_pusht::expert::Expert;
use crossway_pusht::pusht::MAX_STEPS;

fn seeds(n: u32) -> Vec<u32> {
    (100000..100000 + n).collect()
}

#[test]
fn expert_scores_high_and_random_scores_low() {
    let expert = |seed: u32| -> anyhow::Result<Box<dyn Controller>> {
        Ok(Box::new(ExpertController {
            expert: Expert::new(seed as u64),
            chunk: 8,
        }))
    };
    let random = |seed: u32| -> anyhow::Result<Box<dyn Controller>> {
        Ok(Box::new(RandomController {
            rng: SplitRng::new(seed as u64),
            chunk: 8,
        }))
    };
    let s = seeds(12);
    let e = summarize(&evaluate(&expert, &s, MAX_STEPS, &|_| false, None).unwrap());
    let r = summarize(&evaluate(&random, &s, MAX_STEPS, &|_| false, None).unwrap());
    println!(
        "12 reference seeds: expert score {:.3} (success {:.2}), random {:.3} (success {:.2})",
        e.score, e.success_rate, r.score, r.success_rate
    );
    assert!(e.score >= 0.9 && e.success_rate >= 0.8, "{e:?}");
    assert!(r.score < 0.3 && r.success_rate <= 0.1, "{r:?}");
}

#[test]
fn demonstrations_round_trip_and_replay_exactly() {
    // Removed when the guard drops, pass or panic.
    let scratch = tempfile::Builder::new()
        .prefix("crossway-demos-")
        .tempdir()
        .unwrap();
    let dir = scratch.path();
    let out = dir.join("demos.zarr");
    let s = gen_demos(&out, 3, 0, false, None).unwrap();
    assert_eq!(s.episodes, 3);
    assert!(s.kept >= 2, "{s:?}");
    assert!(!dir.join("demos.zarr.partial").exists());
    // An existing dataset is never overwritten.
    let err = gen_demos(&out, 1, 0, false, None).unwrap_err();
    assert!(format!("{err:#}").contains("already exists"), "{err:#}");

    // The trainer's reader sees the layout of pusht.md.
    let buf = crossway_datasets::ReplayBuffer::load(
        &out,
        "action",
        &["state".into(), "keypoint".into(), "n_contacts".into()],
        Some("img"),
    )
    .unwrap();
    assert_eq!(buf.episodes(), s.kept);
    assert_eq!(buf.action.rows(), s.steps);
    assert_eq!(buf.low_dim[0].1.row_len(), 5);
    assert_eq!(buf.low_dim[1].1.row_len(), 18);
    assert_eq!(buf.images.as_ref().unwrap().row_len(), 96 * 96 * 3);
    let first = record_demo(0, MAX_STEPS);
    let rows = buf.episode(0);
    assert_eq!(rows.len(), first.len());
    assert_eq!(
        buf.images.as_ref().unwrap().row(rows.start).len(),
        96 * 96 * 3
    );

    // Replaying the recorded actions from the first recorded state reproduces the episode:
    // every later state within its f32 rounding.
    let r = replay_dataset(&out, None).unwrap();
    assert_eq!(r.len(), s.kept);
    for e in &r {
        assert!(e.success, "{e:?}");
        assert!(
            e.agent < 1e-4 && e.block_pos < 1e-4 && e.block_angle < 1e-6,
            "{e:?}"
        );
    }
}
