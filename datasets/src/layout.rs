//! What a dataset's low-dim observation keys mean, recorded in the model so that evaluation
//! and controllers assemble the same values (docs/pusht.md, "Low-dim observations and
//! keypoint conventions").
//!
//! Two Push-T layouts are known: `state[:2]` alone (the agent's position; in a LeRobot
//! dataset, a 2-value `observation.state`) and `keypoint` then `state[:2]`. Keypoints differ
//! between datasets (ours are the T's corners and centre of gravity, diffusion_policy's are
//! sampled points), so they are not assumed: they are fitted in the block's frame from the
//! dataset's own `keypoint` rows and the block pose in `state`.

use anyhow::{bail, ensure, Result};
use crossway_core::observation::{BlockKeypoints, LowDimLayout, MAX_KEYPOINTS};

use super::{Column, DataConfig, ReplayBuffer};

/// Largest distance, in pixels, between a recorded keypoint and its fitted rigid position
/// (f32 rounding of coordinates up to about 600 and of the angle is far below it).
pub const RIGID_TOLERANCE_PX: f64 = 0.01;

/// The layout of `cfg.data.low_dim` over `buffer` (loaded with those keys, in that order).
pub fn low_dim_layout(cfg: &DataConfig, buffer: &ReplayBuffer) -> Result<LowDimLayout> {
    let keys: Vec<(&str, Option<usize>)> = cfg
        .low_dim
        .iter()
        .map(|k| (k.key.as_str(), k.take))
        .collect();
    Ok(match keys.as_slice() {
        [("state", Some(2))] => LowDimLayout::AgentPos,
        // LeRobot's Push-T datasets: observation.state is the agent's position, as the
        // LeRobot policy import assumes (docs/lerobot.md).
        [("observation.state", take)] if take.unwrap_or(buffer.low_dim[0].1.row_len()) == 2 => {
            LowDimLayout::AgentPos
        }
        [("keypoint", None), ("state", Some(2))] => {
            let (kp, state) = (&buffer.low_dim[0].1, &buffer.low_dim[1].1);
            LowDimLayout::KeypointsThenAgentPos(fit_block_keypoints(cfg, kp, state)?)
        }
        _ => LowDimLayout::Unrecorded,
    })
}

/// The keypoints in the block's frame: the mean over rows of each recorded keypoint moved
/// back by the row's block pose (`state[2..5]`), checked to be rigid on every row.
fn fit_block_keypoints(
    cfg: &DataConfig,
    kp: &Column<f32>,
    state: &Column<f32>,
) -> Result<BlockKeypoints> {
    let path = cfg.path.display();
    let n = kp.row_len() / 2;
    ensure!(
        kp.row_len() % 2 == 0 && (1..=MAX_KEYPOINTS).contains(&n),
        "{path}: data/keypoint has {} values a row; keypoints are (x, y) pairs, 1 to {MAX_KEYPOINTS} of them",
        kp.row_len()
    );
    ensure!(
        state.row_len() >= 5,
        "{path}: data/state has {} values a row; the keypoints are fitted to its block pose (columns 2 to 4)",
        state.row_len()
    );
    let pose = |r: usize| {
        let s = state.row(r);
        (s[2] as f64, s[3] as f64, s[4] as f64)
    };
    let mut local = vec![[0.0f64; 2]; n];
    let rows = kp.rows();
    for r in 0..rows {
        let (x, y, a) = pose(r);
        let (s, c) = a.sin_cos();
        for (l, p) in local.iter_mut().zip(kp.row(r).chunks_exact(2)) {
            let (dx, dy) = (p[0] as f64 - x, p[1] as f64 - y);
            l[0] += c * dx + s * dy;
            l[1] += -s * dx + c * dy;
        }
    }
    for l in &mut local {
        l[0] /= rows as f64;
        l[1] /= rows as f64;
    }
    let mut worst = (0.0f64, 0, 0);
    for r in 0..rows {
        let (x, y, a) = pose(r);
        let (s, c) = a.sin_cos();
        for (k, (l, p)) in local.iter().zip(kp.row(r).chunks_exact(2)).enumerate() {
            let wx = x + c * l[0] - s * l[1];
            let wy = y + s * l[0] + c * l[1];
            let d = (wx - p[0] as f64).hypot(wy - p[1] as f64);
            if d.is_nan() || d > worst.0 {
                worst = (d, r, k);
            }
        }
    }
    if worst.0.is_nan() || worst.0 > RIGID_TOLERANCE_PX {
        bail!(
            "{path}: data/keypoint does not move with the block pose of data/state: keypoint {} of row {} is {:.3} px from its fitted place (tolerance {RIGID_TOLERANCE_PX} px)",
            worst.2,
            worst.1,
            worst.0
        );
    }
    let mut out = BlockKeypoints {
        local: heapless::Vec::new(),
    };
    for l in local {
        // Cannot fail: n <= MAX_KEYPOINTS was checked above.
        let _ = out.local.push([l[0] as f32, l[1] as f32]);
    }
    Ok(out)
}
