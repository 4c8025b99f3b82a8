//! What a policy's low-dim observation values are. The model file records it, so that a
//! controller assembles each frame's values as the training data did (`docs/pusht.md`,
//! "Low-dim observations and keypoint conventions").

use serde::{Deserialize, Serialize};

use crate::error::ConfigError;

/// Most block keypoints a layout records.
pub const MAX_KEYPOINTS: usize = 16;

/// The meaning of the `low_dim` values of one observation frame.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub enum LowDimLayout {
    /// Not recorded: files before format version 5, imported U-Nets, datasets of other keys.
    #[default]
    Unrecorded,
    /// The agent's position (x, y): Push-T's `state[:2]`.
    AgentPos,
    /// The block's keypoints (x, y each), then the agent's position: Push-T's low-dim
    /// observation (`keypoint`, then `state[:2]`).
    KeypointsThenAgentPos(BlockKeypoints),
}

/// Keypoints fixed to the block: keypoint `k` of a block at position `p` turned by `angle` is
/// `p + R(angle) local[k]`, the rigid transform of the block's body.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BlockKeypoints {
    /// Each keypoint's `(x, y)` in the block's body frame, in the units of the pose.
    pub local: heapless::Vec<[f32; 2], MAX_KEYPOINTS>,
}

/// A block pose: position and angle (radians), as Push-T's `state[2..5]` stores it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BlockPose {
    /// Body position x (`state[2]`).
    pub x: f32,
    /// Body position y (`state[3]`).
    pub y: f32,
    /// Rotation of the body in radians (`state[4]`).
    pub angle: f32,
}

impl BlockKeypoints {
    /// Writes the keypoints of a block at `pose` as x, y pairs into `out[..2 * len]`.
    pub fn world(&self, pose: BlockPose, out: &mut [f32]) {
        let (s, c) = (libm::sinf(pose.angle), libm::cosf(pose.angle));
        for (o, [lx, ly]) in out.chunks_exact_mut(2).zip(&self.local) {
            o[0] = pose.x + c * lx - s * ly;
            o[1] = pose.y + s * lx + c * ly;
        }
    }
}

impl LowDimLayout {
    /// Values per frame, `None` when unrecorded.
    pub fn width(&self) -> Option<usize> {
        match self {
            LowDimLayout::Unrecorded => None,
            LowDimLayout::AgentPos => Some(2),
            LowDimLayout::KeypointsThenAgentPos(k) => Some(2 * k.local.len() + 2),
        }
    }

    /// Checks that the layout has keypoints if it names them, and describes the `low_dim`
    /// values the encoder takes (an unrecorded layout fits any).
    pub fn validate(&self, low_dim: u32) -> Result<(), ConfigError> {
        if let LowDimLayout::KeypointsThenAgentPos(k) = self {
            if k.local.is_empty() {
                return Err(ConfigError::Zero {
                    field: "low-dim layout keypoints",
                });
            }
        }
        match self.width() {
            Some(w) if w != low_dim as usize => Err(ConfigError::LowDimLayout {
                layout: w,
                encoder: low_dim,
            }),
            _ => Ok(()),
        }
    }

    /// Writes one frame's values for the agent at `agent` and the block at `block` into `out`,
    /// which must hold [`LowDimLayout::width`] values. Returns `false` when unrecorded or
    /// `out` has another length.
    pub fn fill(&self, agent: [f32; 2], block: BlockPose, out: &mut [f32]) -> bool {
        if self.width() != Some(out.len()) {
            return false;
        }
        let (kps, pos) = out.split_at_mut(out.len() - 2);
        if let LowDimLayout::KeypointsThenAgentPos(k) = self {
            k.world(block, kps);
        }
        pos.copy_from_slice(&agent);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layout(local: &[[f32; 2]]) -> LowDimLayout {
        LowDimLayout::KeypointsThenAgentPos(BlockKeypoints {
            local: heapless::Vec::from_slice(local).unwrap(),
        })
    }

    #[test]
    fn keypoints_turn_with_the_block_then_agent_pos_follows() {
        let l = layout(&[[10.0, 0.0], [0.0, 20.0]]);
        let pose = BlockPose {
            x: 100.0,
            y: 200.0,
            angle: core::f32::consts::FRAC_PI_2,
        };
        let mut out = [0.0; 6];
        assert!(l.fill([3.0, 4.0], pose, &mut out));
        // A quarter turn maps (10, 0) to (0, 10) and (0, 20) to (-20, 0).
        let want = [100.0, 210.0, 80.0, 200.0, 3.0, 4.0];
        for (o, w) in out.iter().zip(want) {
            assert!((o - w).abs() < 1e-4, "{out:?}");
        }
    }

    #[test]
    fn fill_refuses_another_width_and_an_unrecorded_layout() {
        let pose = BlockPose {
            x: 0.0,
            y: 0.0,
            angle: 0.0,
        };
        assert!(!layout(&[[1.0, 1.0]]).fill([0.0; 2], pose, &mut [0.0; 2]));
        assert!(!LowDimLayout::Unrecorded.fill([0.0; 2], pose, &mut [0.0; 2]));
        let mut out = [9.0; 2];
        assert!(LowDimLayout::AgentPos.fill([5.0, 6.0], pose, &mut out));
        assert_eq!(out, [5.0, 6.0]);
    }

    #[test]
    fn validate_names_the_mismatch() {
        assert_eq!(
            layout(&[[1.0, 1.0]; 9]).validate(2),
            Err(ConfigError::LowDimLayout {
                layout: 20,
                encoder: 2
            })
        );
        assert_eq!(layout(&[[1.0, 1.0]; 9]).validate(20), Ok(()));
        assert!(layout(&[]).validate(2).is_err());
        assert_eq!(LowDimLayout::Unrecorded.validate(7), Ok(()));
    }
}
