//! The Push-T simulator against trajectories recorded from gym-pusht 0.1.8 itself (pymunk
//! 6.11.1; tests/golden/generate_pusht.py): the same start states and actions must give the
//! same agent and block, sub-step by sub-step where the fixture has them.

use crossway_pusht::pusht::{PoseOrder, PushT};
use serde::Deserialize;

#[derive(Deserialize)]
struct Recorded {
    agent: [f64; 2],
    agent_vel: [f64; 2],
    block: [f64; 3],
    block_vel: [f64; 2],
    block_w: f64,
    #[serde(default)]
    coverage: f64,
    #[serde(default)]
    n_contact_points: usize,
}

#[derive(Deserialize)]
struct Episode {
    name: String,
    reset_state: [f64; 5],
    actions: Vec<[f64; 2]>,
    states: Vec<Recorded>,
    #[serde(default)]
    substeps: Vec<Recorded>,
}

#[derive(Deserialize)]
struct Fixture {
    episodes: Vec<Episode>,
}

fn fixture() -> Fixture {
    let p = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../tests/golden/fixtures/pusht/trajectories.json"
    );
    serde_json::from_str(&std::fs::read_to_string(p).expect("trajectories fixture"))
        .expect("trajectories.json parses")
}

/// Largest differences between the simulator and a recorded state.
#[derive(Default, Debug, Clone, Copy)]
struct Err {
    agent: f64,
    block_pos: f64,
    block_angle: f64,
    velocity: f64,
}

impl Err {
    fn of(env: &PushT, r: &Recorded) -> Err {
        let (a, av, b) = (env.agent(), env.agent_velocity(), env.block());
        let (bv, bw) = env.block_velocity();
        let d = |x: f64, y: f64| (x - y).abs();
        Err {
            agent: d(a[0], r.agent[0]).max(d(a[1], r.agent[1])),
            block_pos: d(b.x, r.block[0]).max(d(b.y, r.block[1])),
            block_angle: d(b.angle, r.block[2]),
            velocity: d(av[0], r.agent_vel[0])
                .max(d(av[1], r.agent_vel[1]))
                .max(d(bv[0], r.block_vel[0]))
                .max(d(bv[1], r.block_vel[1]))
                .max(d(bw, r.block_w)),
        }
    }
    fn max(self, o: Err) -> Err {
        Err {
            agent: self.agent.max(o.agent),
            block_pos: self.block_pos.max(o.block_pos),
            block_angle: self.block_angle.max(o.block_angle),
            velocity: self.velocity.max(o.velocity),
        }
    }
    fn is_zero(&self) -> bool {
        self.agent == 0.0
            && self.block_pos == 0.0
            && self.block_angle == 0.0
            && self.velocity == 0.0
    }
}

#[test]
fn trajectories_match_gym_pusht() {
    let fx = fixture();
    assert!(fx.episodes.len() >= 50, "{} episodes", fx.episodes.len());
    let (mut worst, mut worst10, mut cov) = (Err::default(), Err::default(), 0.0f64);
    let (mut exact, mut steps, mut contact_steps) = (0, 0, 0);
    for ep in &fx.episodes {
        let mut env = PushT::from_state(&ep.reset_state, PoseOrder::PositionThenAngle);
        let mut ep_err = Err::of(&env, &ep.states[0]);
        for (i, (a, rec)) in ep.actions.iter().zip(&ep.states[1..]).enumerate() {
            let info = env.step(*a);
            let e = Err::of(&env, rec);
            ep_err = ep_err.max(e);
            if i < 10 {
                worst10 = worst10.max(e);
            }
            // gym-pusht's coverage comes from shapely on the recorded pose.
            cov = cov.max((info.coverage - rec.coverage).abs());
            assert_eq!(
                info.contact_points, rec.n_contact_points,
                "{} action {i}: contact points",
                ep.name
            );
            contact_steps += usize::from(rec.n_contact_points > 0);
            steps += 1;
        }
        exact += usize::from(ep_err.is_zero());
        worst = worst.max(ep_err);
    }
    println!(
        "{} episodes, {steps} actions ({contact_steps} with contact): {exact} bit-identical; \
         after 10 actions max |agent| {:.1e}, |block| {:.1e} px, {:.1e} rad; over all actions \
         |agent| {:.1e}, |block| {:.1e} px, {:.1e} rad, |velocity| {:.1e}; coverage {cov:.1e}",
        fx.episodes.len(),
        worst10.agent,
        worst10.block_pos,
        worst10.block_angle,
        worst.agent,
        worst.block_pos,
        worst.block_angle,
        worst.velocity
    );
    assert!(worst10.agent <= 1e-9, "{worst10:?}");
    assert!(
        worst10.block_pos <= 1e-3 && worst10.block_angle <= 1e-4,
        "{worst10:?}"
    );
    assert!(worst.agent <= 1e-9 && worst.block_pos <= 1e-3, "{worst:?}");
    assert!(cov <= 1e-6, "coverage differs by {cov}");
}

#[test]
fn substep_traces_match_gym_pusht() {
    let fx = fixture();
    let traced: Vec<&Episode> = fx
        .episodes
        .iter()
        .filter(|e| !e.substeps.is_empty())
        .collect();
    assert!(!traced.is_empty());
    for ep in traced {
        let mut env = PushT::from_state(&ep.reset_state, PoseOrder::PositionThenAngle);
        for (k, rec) in ep.substeps.iter().enumerate() {
            env.substep(ep.actions[k / 10]);
            let e = Err::of(&env, rec);
            assert!(e.is_zero(), "{} sub-step {k}: {e:?}", ep.name);
        }
    }
}

#[test]
fn seeded_resets_are_the_recorded_reference_starts() {
    // The fixture's dp<seed>_push episodes start from diffusion_policy's RandomState(seed)
    // reset state, set by gym-pusht: the seeded reset must land on exactly that state.
    let fx = fixture();
    let mut n = 0;
    for ep in &fx.episodes {
        let Some(seed) = ep
            .name
            .strip_prefix("dp")
            .and_then(|s| s.strip_suffix("_push"))
        else {
            continue;
        };
        let env = PushT::from_seed(seed.parse().unwrap());
        let e = Err::of(&env, &ep.states[0]);
        assert!(e.is_zero(), "{}: {e:?}", ep.name);
        n += 1;
    }
    assert!(n >= 10, "{n} seeded episodes");
}
