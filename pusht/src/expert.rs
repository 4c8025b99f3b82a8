//! A scripted Push-T expert: sampling-based model-predictive control over push primitives.
//!
//! A primitive is "go around the block to a point behind an edge, then push through that point
//! in a direction near the edge's inward normal". Each decision samples a few hundred primitives
//! (edge, point on it, direction, length, speed), simulates each on a copy of the environment
//! (the simulator is deterministic, so the copy predicts exactly what will happen), truncates
//! it where the block came closest to the goal, and executes the best one. The cost is the mean
//! distance of the T's eight corners to the goal's corners, which is zero only at the goal pose.

use std::collections::VecDeque;

use super::geometry::{Pose, GOAL};
use super::pusht::PushT;
use crossway_host_common::rng::SplitRng;

/// The T's outline in body coordinates, walked so that `(d.y, -d.x)` is the outward normal.
const OUTLINE: [[f64; 2]; 8] = [
    [-60.0, 0.0],
    [60.0, 0.0],
    [60.0, 30.0],
    [15.0, 30.0],
    [15.0, 120.0],
    [-15.0, 120.0],
    [-15.0, 30.0],
    [-60.0, 30.0],
];
/// The block's centre of gravity in body coordinates (the orbit centre for approaches).
const COG: [f64; 2] = [0.0, 45.0];
/// Clearance radius around the centre of gravity that an approach keeps: the T's farthest
/// corner (76.5 px) plus the agent (15) plus a margin.
const ORBIT: f64 = 102.0;
const AGENT_RADIUS: f64 = 15.0;

/// Search settings.
#[derive(Clone, Copy, Debug)]
pub struct ExpertConfig {
    /// Random primitives sampled per decision.
    pub candidates: usize,
    /// Of those, the best few are perturbed this many times each.
    pub refine: usize,
    /// Target spacing while approaching, pixels per action.
    pub approach_speed: f64,
    /// Cost added per action, pixels (prefers short plans among equal outcomes).
    pub step_cost: f64,
}

impl Default for ExpertConfig {
    fn default() -> Self {
        ExpertConfig {
            candidates: 160,
            refine: 6,
            approach_speed: 16.0,
            step_cost: 0.01,
        }
    }
}

/// Mean distance of the T's corners to the goal's corners, pixels.
pub fn pose_cost(p: &Pose) -> f64 {
    let (k, g) = (p.keypoints(), GOAL.keypoints());
    k.iter()
        .zip(&g)
        .map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt())
        .sum::<f64>()
        / 8.0
}

#[derive(Clone, Copy, Debug)]
struct Primitive {
    edge: usize,
    at: f64,
    angle: f64,
    length: f64,
    speed: f64,
}

/// The expert. Deterministic for a given seed and start state.
#[derive(Clone, Debug)]
pub struct Expert {
    cfg: ExpertConfig,
    rng: SplitRng,
    plan: VecDeque<[f64; 2]>,
}

impl Expert {
    pub fn new(seed: u64) -> Expert {
        Expert::with_config(seed, ExpertConfig::default())
    }

    pub fn with_config(seed: u64, cfg: ExpertConfig) -> Expert {
        Expert {
            cfg,
            rng: SplitRng::new(seed),
            plan: VecDeque::new(),
        }
    }

    /// The next action (agent target) for `env`.
    pub fn act(&mut self, env: &PushT) -> [f64; 2] {
        if self.plan.is_empty() {
            self.plan = self.replan(env).into();
        }
        self.plan.pop_front().unwrap_or_else(|| env.agent())
    }

    fn sample(&mut self) -> Primitive {
        let lengths: [f64; 8] = std::array::from_fn(|i| {
            let (a, b) = (OUTLINE[i], OUTLINE[(i + 1) % 8]);
            (b[0] - a[0]).hypot(b[1] - a[1])
        });
        let total: f64 = lengths.iter().sum();
        let mut u = self.rng.uniform() * total;
        let mut edge = 7;
        for (i, l) in lengths.iter().enumerate() {
            if u < *l {
                edge = i;
                break;
            }
            u -= l;
        }
        Primitive {
            edge,
            at: self.rng.uniform(),
            angle: (self.rng.uniform() - 0.5) * 1.2,
            length: 4.0 + self.rng.uniform() * 70.0,
            speed: 2.0 + self.rng.uniform() * 8.0,
        }
    }

    fn perturb(&mut self, p: &Primitive) -> Primitive {
        let mut g = || self.rng.gaussian() as f64;
        Primitive {
            edge: p.edge,
            at: (p.at + 0.08 * g()).clamp(0.0, 1.0),
            angle: (p.angle + 0.1 * g()).clamp(-0.8, 0.8),
            length: (p.length * (1.0 + 0.2 * g())).clamp(2.0, 90.0),
            speed: (p.speed * (1.0 + 0.2 * g())).clamp(1.5, 12.0),
        }
    }

    /// Simulates `targets` from `env`; returns (score, how many actions to keep).
    fn evaluate(&self, env: &PushT, targets: &[[f64; 2]]) -> (f64, usize) {
        let mut sim = env.clone();
        let start = pose_cost(&sim.block());
        let (mut best, mut keep) = (f64::INFINITY, 0);
        for (i, t) in targets.iter().enumerate() {
            let info = sim.step(*t);
            let c = pose_cost(&sim.block()) + self.cfg.step_cost * (i + 1) as f64;
            if info.success {
                // Reaching success ends the episode: nothing beats it but reaching it sooner.
                return (-1e6 + i as f64, i + 1);
            }
            if c < best {
                best = c;
                keep = i + 1;
            }
        }
        if best >= start - 0.05 {
            return (f64::INFINITY, 0);
        }
        (best, keep)
    }

    fn replan(&mut self, env: &PushT) -> Vec<[f64; 2]> {
        let mut scored: Vec<(f64, Primitive, Vec<[f64; 2]>)> = Vec::new();
        for _ in 0..self.cfg.candidates {
            let p = self.sample();
            let t = self.targets(env, &p);
            let (s, keep) = self.evaluate(env, &t);
            if s.is_finite() {
                scored.push((s, p, t[..keep].to_vec()));
            }
        }
        scored.sort_by(|a, b| a.0.total_cmp(&b.0));
        let elite: Vec<Primitive> = scored.iter().take(4).map(|s| s.1).collect();
        for e in &elite {
            for _ in 0..self.cfg.refine {
                let p = self.perturb(e);
                let t = self.targets(env, &p);
                let (s, keep) = self.evaluate(env, &t);
                if s.is_finite() {
                    scored.push((s, p, t[..keep].to_vec()));
                }
            }
        }
        match scored.into_iter().min_by(|a, b| a.0.total_cmp(&b.0)) {
            Some(best) => best.2,
            // Nothing improves: take a random primitive whole, to get out of a dead end.
            None => {
                let p = self.sample();
                self.targets(env, &p)
            }
        }
    }

    /// The agent targets of a primitive from the current state: around the block if needed, to
    /// a stand-off point behind the contact, then through it.
    fn targets(&self, env: &PushT, p: &Primitive) -> Vec<[f64; 2]> {
        let pose = env.block();
        let (a, b) = (OUTLINE[p.edge], OUTLINE[(p.edge + 1) % 8]);
        let d = [b[0] - a[0], b[1] - a[1]];
        let len = d[0].hypot(d[1]);
        let n_body = [d[1] / len, -d[0] / len];
        let contact = pose.apply([a[0] + p.at * d[0], a[1] + p.at * d[1]]);
        let (s, c) = pose.angle.sin_cos();
        let n = [c * n_body[0] - s * n_body[1], s * n_body[0] + c * n_body[1]];
        // Push direction: the inward normal turned by `angle`.
        let (s2, c2) = p.angle.sin_cos();
        let dir = [-(c2 * n[0] - s2 * n[1]), -(s2 * n[0] + c2 * n[1])];
        let at = |k: f64| [contact[0] + dir[0] * k, contact[1] + dir[1] * k];
        let pre = at(-(AGENT_RADIUS + 12.0));
        let end = at(p.length);

        let mut path = vec![env.agent()];
        if !clear(&pose, env.agent(), pre) {
            let o = pose.apply(COG);
            let ang = |q: [f64; 2]| (q[1] - o[1]).atan2(q[0] - o[0]);
            let (a0, a1) = (ang(env.agent()), ang(pre));
            let mut delta = a1 - a0;
            while delta > std::f64::consts::PI {
                delta -= 2.0 * std::f64::consts::PI;
            }
            while delta < -std::f64::consts::PI {
                delta += 2.0 * std::f64::consts::PI;
            }
            let arcs = (delta.abs() / 0.35).ceil().max(1.0) as usize;
            for k in 0..=arcs {
                let t = a0 + delta * k as f64 / arcs as f64;
                path.push([o[0] + ORBIT * t.cos(), o[1] + ORBIT * t.sin()]);
            }
        }
        path.push(pre);
        let mut out = Vec::new();
        polyline(&path, self.cfg.approach_speed, &mut out);
        polyline(&[pre, end], p.speed, &mut out);
        out.push(end);
        for t in &mut out {
            t[0] = t[0].clamp(0.0, 512.0);
            t[1] = t[1].clamp(0.0, 512.0);
        }
        out
    }
}

/// Targets every `step` pixels along a polyline, excluding its first point, including its last.
fn polyline(path: &[[f64; 2]], step: f64, out: &mut Vec<[f64; 2]>) {
    for w in path.windows(2) {
        let (a, b) = (w[0], w[1]);
        let l = (b[0] - a[0]).hypot(b[1] - a[1]);
        let k = (l / step).ceil().max(1.0) as usize;
        for i in 1..=k {
            let t = i as f64 / k as f64;
            out.push([a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t]);
        }
    }
}

/// Distance from a world point to the T at `pose` (0 inside).
fn distance_to_t(pose: &Pose, q: [f64; 2]) -> f64 {
    let (s, c) = pose.angle.sin_cos();
    let (dx, dy) = (q[0] - pose.x, q[1] - pose.y);
    let b = [c * dx + s * dy, -s * dx + c * dy];
    let to_box = |x0: f64, x1: f64, y0: f64, y1: f64| {
        let ex = (x0 - b[0]).max(b[0] - x1).max(0.0);
        let ey = (y0 - b[1]).max(b[1] - y1).max(0.0);
        ex.hypot(ey)
    };
    to_box(-60.0, 60.0, 0.0, 30.0).min(to_box(-15.0, 15.0, 30.0, 120.0))
}

/// Whether the agent can move straight from `a` to `b` without touching the block.
fn clear(pose: &Pose, a: [f64; 2], b: [f64; 2]) -> bool {
    let l = (b[0] - a[0]).hypot(b[1] - a[1]);
    let k = (l / 4.0).ceil().max(1.0) as usize;
    (0..=k).all(|i| {
        let t = i as f64 / k as f64;
        let q = [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t];
        distance_to_t(pose, q) > AGENT_RADIUS + 3.0
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn goal_pose_costs_nothing() {
        assert!(pose_cost(&GOAL) < 1e-12);
        let off = Pose {
            x: GOAL.x + 10.0,
            ..GOAL
        };
        assert!((pose_cost(&off) - 10.0).abs() < 1e-9);
    }

    #[test]
    fn distance_to_the_t() {
        let p = Pose {
            x: 100.0,
            y: 100.0,
            angle: 0.0,
        };
        assert_eq!(distance_to_t(&p, [100.0, 110.0]), 0.0);
        assert!((distance_to_t(&p, [100.0, 230.0]) - 10.0).abs() < 1e-12);
        assert!((distance_to_t(&p, [170.0, 110.0]) - 10.0).abs() < 1e-12);
    }
}
