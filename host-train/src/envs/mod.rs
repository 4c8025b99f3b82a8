//! Environments: the Push-T task of the reference (issue 4, in progress).

pub mod demos;
pub mod expert;
pub mod geometry;
pub mod np_random;
pub mod physics;
pub mod pusht;
pub mod render;
