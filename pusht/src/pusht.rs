//! The Push-T environment (gym-pusht 0.1.8 / diffusion_policy's `PushTEnv`): a kinematic agent
//! under a PD law pushes a T block towards a goal pose; reward is the goal coverage.
//!
//! Semantics follow docs/pusht.md (the task) and docs/pusht-physics.md (the physics step): 10 Hz
//! actions, 10 physics sub-steps of 0.01 s each, success at coverage > 0.95, 300 steps per
//! episode.

use super::geometry::{self, Pose};
use super::np_random::RandomState;
use super::physics::{v, Space, AGENT, BLOCK};

/// Physics sub-step length (100 Hz).
pub const DT: f64 = 0.01;
/// Sub-steps per action (10 Hz control).
pub const SUBSTEPS: usize = 10;
/// The PD gains of the agent.
pub const K_P: f64 = 100.0;
pub const K_V: f64 = 20.0;
/// Coverage above which an episode succeeds; reward is coverage / this, clipped to 1.
pub const SUCCESS_COVERAGE: f64 = 0.95;
/// Steps (actions) per episode in the reference evaluation.
pub const MAX_STEPS: usize = 300;

/// How a state's block pose is applied; it matters because pymunk's position setter keeps the
/// centre of gravity where the current rotation puts it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PoseOrder {
    /// Position, then angle: gym-pusht 0.1.8's `_set_state` on every path, and diffusion_policy's
    /// `legacy=True` (its evaluation runner). Seeds use this, so they give the reference starts.
    /// The body origin ends up at `(x, y) + (0, 45) - R(angle) (0, 45)`, not at `(x, y)`.
    PositionThenAngle,
    /// Angle, then position: the body origin is exactly `(x, y)`. diffusion_policy's default
    /// (`legacy=False`); restoring a recorded state (replay) uses this.
    AngleThenPosition,
}

/// A state vector as the reference reports it: `[agent_x, agent_y, block_x, block_y, angle]`,
/// the block position being its body origin.
pub type State = [f64; 5];

/// What one action did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepInfo {
    pub coverage: f64,
    pub reward: f64,
    pub success: bool,
    /// Contact points solved, summed over the sub-steps (what the reference's post-solve
    /// handler counts).
    pub contact_points: usize,
    /// diffusion_policy's `n_contacts`: `contact_points` over the sub-steps, rounded up.
    /// (gym-pusht 0.1.8 divides by 1000 instead, an operator-precedence slip, so its value is
    /// 0 or 1.)
    pub n_contacts: usize,
}

/// A Push-T episode in progress.
#[derive(Clone, Debug)]
pub struct PushT {
    space: Space,
    /// Actions taken since the reset.
    pub steps: usize,
    /// diffusion_policy's `n_contacts` of the last step (the reset's physics step at first).
    pub n_contacts: usize,
}

impl PushT {
    /// diffusion_policy's seeded reset: `RandomState(seed)` draws the agent's integer position in
    /// [50, 450)², the block's in [100, 400)² and its angle `randn * 2 pi - pi`; then the state is
    /// set position-first and one physics step runs.
    pub fn from_seed(seed: u32) -> PushT {
        let mut rs = RandomState::new(seed);
        let state = [
            rs.randint(50, 450) as f64,
            rs.randint(50, 450) as f64,
            rs.randint(100, 400) as f64,
            rs.randint(100, 400) as f64,
            rs.randn() * 2.0 * std::f64::consts::PI - std::f64::consts::PI,
        ];
        PushT::from_state(&state, PoseOrder::PositionThenAngle)
    }

    /// A fresh scene with the agent and block set from `state` in `order`, then one physics step
    /// (as the reference's `_set_state`). The agent starts at rest.
    pub fn from_state(state: &State, order: PoseOrder) -> PushT {
        let mut space = Space::new();
        space.bodies[AGENT].set_position(v(state[0], state[1]));
        let block = &mut space.bodies[BLOCK];
        match order {
            PoseOrder::PositionThenAngle => {
                block.set_position(v(state[2], state[3]));
                block.set_angle(state[4]);
            }
            PoseOrder::AngleThenPosition => {
                block.set_angle(state[4]);
                block.set_position(v(state[2], state[3]));
            }
        }
        let contacts = space.step(DT);
        PushT {
            space,
            steps: 0,
            n_contacts: contacts.div_ceil(SUBSTEPS),
        }
    }

    /// Moves the agent towards `target` (pixels) for one control period.
    pub fn step(&mut self, target: [f64; 2]) -> StepInfo {
        let contacts: usize = (0..SUBSTEPS).map(|_| self.substep(target)).sum();
        self.steps += 1;
        self.n_contacts = contacts.div_ceil(SUBSTEPS);
        let coverage = self.coverage();
        StepInfo {
            coverage,
            reward: reward(coverage),
            success: coverage > SUCCESS_COVERAGE,
            contact_points: contacts,
            n_contacts: contacts.div_ceil(SUBSTEPS),
        }
    }

    /// One physics sub-step of [`PushT::step`]: the PD law sets the agent's velocity (in the
    /// reference's operation order), then the space steps. Returns the contact points solved.
    pub fn substep(&mut self, target: [f64; 2]) -> usize {
        let agent = &mut self.space.bodies[AGENT];
        let (p, vel) = (agent.position(), agent.v);
        agent.v = v(
            vel.x + (K_P * (target[0] - p.x) + K_V * (0.0 - vel.x)) * DT,
            vel.y + (K_P * (target[1] - p.y) + K_V * (0.0 - vel.y)) * DT,
        );
        self.space.step(DT)
    }

    /// The agent's position.
    pub fn agent(&self) -> [f64; 2] {
        let p = self.space.bodies[AGENT].position();
        [p.x, p.y]
    }

    /// The agent's velocity.
    pub fn agent_velocity(&self) -> [f64; 2] {
        let b = &self.space.bodies[AGENT];
        [b.v.x, b.v.y]
    }

    /// The block's pose: body origin and raw (unwrapped) angle.
    pub fn block(&self) -> Pose {
        let b = &self.space.bodies[BLOCK];
        let p = b.position();
        Pose {
            x: p.x,
            y: p.y,
            angle: b.a,
        }
    }

    /// The block's velocity and angular velocity (left by the last solve; it moves the block in
    /// the next sub-step's position update).
    pub fn block_velocity(&self) -> ([f64; 2], f64) {
        let b = &self.space.bodies[BLOCK];
        ([b.v.x, b.v.y], b.w)
    }

    /// The reference's state observation: the angle wrapped into [0, 2 pi) as Python's `%` does.
    pub fn state(&self) -> State {
        let (a, b) = (self.agent(), self.block());
        [
            a[0],
            a[1],
            b.x,
            b.y,
            py_mod(b.angle, 2.0 * std::f64::consts::PI),
        ]
    }

    /// The contacts of the last physics step as the reference's renderer draws them: red
    /// segments from `point_a - 2 n` to `point_b + 2 n`.
    pub fn contact_segments(&self) -> Vec<[[f64; 2]; 2]> {
        self.space
            .contacts()
            .into_iter()
            .map(|(a, b, n)| {
                [
                    [a.x - 2.0 * n.x, a.y - 2.0 * n.y],
                    [b.x + 2.0 * n.x, b.y + 2.0 * n.y],
                ]
            })
            .collect()
    }

    /// Goal coverage of the block now.
    pub fn coverage(&self) -> f64 {
        geometry::coverage(&self.block())
    }

    /// The physics, for tests that compare solver internals.
    pub fn space(&self) -> &Space {
        &self.space
    }
}

/// `clip(coverage / 0.95, 0, 1)`.
pub fn reward(coverage: f64) -> f64 {
    (coverage / SUCCESS_COVERAGE).clamp(0.0, 1.0)
}

/// Python's float `%`: the result takes the divisor's sign.
fn py_mod(x: f64, y: f64) -> f64 {
    let m = x % y;
    if m != 0.0 {
        if (y < 0.0) != (m < 0.0) {
            m + y
        } else {
            m
        }
    } else {
        0.0f64.copysign(y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// pymunk's own output for the stem push of docs/pusht-physics.md §12: agent under the stem,
    /// pushing up; substeps counted after the reset's step.
    #[test]
    fn stem_push_matches_pymunk_trace() {
        let mut env = PushT::from_state(
            &[256.0, 450.0, 256.0, 300.0, 0.0],
            PoseOrder::PositionThenAngle,
        );
        let sub = |env: &mut PushT| env.substep([256.0, 300.0]);
        for _ in 0..4 {
            assert_eq!(sub(&mut env), 0);
        }
        assert_eq!(env.agent(), [256.0, 437.9018415]);
        assert_eq!(sub(&mut env), 1);
        assert_eq!(env.agent(), [256.0, 433.07721628499996]);
        assert_eq!(env.block_velocity(), ([0.0, -482.4625215], 0.0));
        assert_eq!(sub(&mut env), 1);
        assert_eq!(env.agent(), [256.0, 427.88674395015]);
        let b = env.block();
        assert_eq!([b.x, b.y, b.angle], [256.0, 295.06371174452227, 0.0]);
        assert_eq!(env.block_velocity(), ([0.0, -519.0472334849999], 0.0));
    }

    #[test]
    fn inner_corner_two_arbiters_match_pymunk_trace() {
        let mut env = PushT::from_state(
            &[290.0, 360.0, 256.0, 300.0, 0.0],
            PoseOrder::PositionThenAngle,
        );
        // Substep 9 is inside the first action.
        for _ in 0..9 {
            env.substep([240.0, 300.0]);
        }
        assert_eq!(env.agent(), [277.0871489834883, 344.50457878018597]);
        let b = env.block();
        assert_eq!(
            [b.x, b.y, b.angle],
            [248.22107158517346, 299.93136433204927, 0.015525494074224287]
        );
        assert_eq!(
            env.block_velocity(),
            (
                [-186.75134520735034, -173.61931702589615],
                -1.7372307968795553
            )
        );
        let arbs = env.space().arbiters();
        assert_eq!(arbs.len(), 2);
        assert_eq!(arbs[0].shapes, (4, 6));
        assert_eq!(arbs[1].shapes, (4, 5));
    }

    #[test]
    fn seed_zero_is_the_reference_start() {
        let env = PushT::from_seed(0);
        assert_eq!(env.agent(), [222.0, 97.0]);
        let b = env.block();
        assert!(
            (b.x - 222.994).abs() < 1e-3 && (b.y - 381.599).abs() < 1e-3,
            "{b:?}"
        );
        assert!((b.angle - 3.0079995).abs() < 1e-6);
    }

    #[test]
    fn python_modulo() {
        assert_eq!(py_mod(-1.0, 4.0), 3.0);
        assert_eq!(py_mod(5.0, 4.0), 1.0);
        assert_eq!(py_mod(-4.0, 4.0), 0.0);
    }
}
