//! Push-T pieces against fixtures from the reference tools (tests/golden/generate_pusht.py).

use crossway_pusht::np_random::RandomState;
use serde::Deserialize;

#[derive(Deserialize)]
struct Stream {
    seed: u32,
    u32: Vec<u32>,
    random_sample: Vec<f64>,
    randint_0_7: Vec<i64>,
    randint_100_400: Vec<i64>,
    randn: Vec<f64>,
}

#[derive(Deserialize)]
struct Reset {
    seed: u32,
    state: (i64, i64, i64, i64, f64),
}

#[derive(Deserialize)]
struct NpRandom {
    streams: Vec<Stream>,
    dp_resets: Vec<Reset>,
}

fn fixture() -> NpRandom {
    let p = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../tests/golden/fixtures/pusht/np_random.json"
    );
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

#[test]
fn legacy_random_state_matches_numpy() {
    for s in fixture().streams {
        let mut rs = RandomState::new(s.seed);
        let u: Vec<u32> = (0..8).map(|_| rs.randint(0, 1 << 32) as u32).collect();
        assert_eq!(u, s.u32, "seed {}", s.seed);
        let r: Vec<f64> = (0..5).map(|_| rs.random_sample()).collect();
        assert_eq!(r, s.random_sample, "seed {}", s.seed);
        let a: Vec<i64> = (0..20).map(|_| rs.randint(0, 7)).collect();
        assert_eq!(a, s.randint_0_7);
        let b: Vec<i64> = (0..20).map(|_| rs.randint(100, 400)).collect();
        assert_eq!(b, s.randint_100_400);
        for (i, &g) in s.randn.iter().enumerate() {
            let v = rs.randn();
            assert!(
                (v - g).abs() <= 1e-15 * g.abs().max(1.0),
                "seed {} randn {i}: {v} vs {g}",
                s.seed
            );
        }
    }
}

#[test]
fn reset_states_of_the_reference_evaluation_seeds() {
    let resets = fixture().dp_resets;
    assert_eq!(resets.len(), 56);
    for r in resets {
        let mut rs = RandomState::new(r.seed);
        let s = (
            rs.randint(50, 450),
            rs.randint(50, 450),
            rs.randint(100, 400),
            rs.randint(100, 400),
            rs.randn() * 2.0 * std::f64::consts::PI - std::f64::consts::PI,
        );
        assert_eq!(
            (s.0, s.1, s.2, s.3),
            (r.state.0, r.state.1, r.state.2, r.state.3),
            "seed {}",
            r.seed
        );
        assert!(
            (s.4 - r.state.4).abs() < 1e-12,
            "seed {}: angle {} vs {}",
            r.seed,
            s.4,
            r.state.4
        );
    }
}

#[derive(Deserialize)]
struct CoverageCase {
    pose: [f64; 3],
    coverage: f64,
    keypoints: Vec<f64>,
}

#[derive(Deserialize)]
struct Coverage {
    cases: Vec<CoverageCase>,
}

#[test]
fn coverage_and_keypoints_match_gym_pusht() {
    use crossway_pusht::geometry::{coverage, Pose};
    let p = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../tests/golden/fixtures/pusht/coverage.json"
    );
    let cases: Coverage = serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap();
    let mut worst: f64 = 0.0;
    for c in &cases.cases {
        let pose = Pose {
            x: c.pose[0],
            y: c.pose[1],
            angle: c.pose[2],
        };
        let got = coverage(&pose);
        worst = worst.max((got - c.coverage).abs());
        assert!(
            (got - c.coverage).abs() < 1e-6,
            "pose {:?}: {got} vs {}",
            c.pose,
            c.coverage
        );
        let kp: Vec<f64> = pose.keypoints().iter().flatten().copied().collect();
        for (a, b) in kp.iter().zip(&c.keypoints) {
            assert!(
                (a - b).abs() < 1e-9,
                "pose {:?}: keypoint {a} vs {b}",
                c.pose
            );
        }
    }
    println!(
        "{} poses, coverage max |diff| {worst:.1e}",
        cases.cases.len()
    );
}
