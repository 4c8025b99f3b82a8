//! Environments: the Push-T task of the reference (`docs/pusht.md`): geometry, physics,
//! rendering, the seeded resets, the scripted expert and demonstrations.

pub mod demos;
pub mod expert;
pub mod geometry;
pub mod np_random;
pub mod physics;
pub mod pusht;
pub mod render;
