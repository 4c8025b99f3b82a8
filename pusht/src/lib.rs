//! `crossway-pusht`: the Push-T task of the reference (`docs/pusht.md`), bit-identical to
//! gym-pusht: geometry, physics, rendering, the seeded resets, the scripted expert, the
//! demonstrations it records, and the closed-loop evaluation of model files. It runs
//! policies through `crossway-core` only; nothing here links the trainer.

pub mod demos;
pub mod eval;
pub mod expert;
pub mod geometry;
pub mod np_random;
pub mod physics;
pub mod pusht;
pub mod render;
