//! The Push-T scene's physics: a port of Chipmunk 7.0.3's `cpSpaceStep` (what pymunk 6.11.1, and
//! so gym-pusht, runs), restricted to the shapes of this scene: four static wall segments, the
//! kinematic agent circle and the two boxes of the T block.
//!
//! It follows docs/pusht-physics.md operation for operation, in f64, so that it reproduces the
//! reference bit for bit: the arbiter (solver) order comes from Chipmunk's bounding-box tree,
//! contact impulses persist by hash across steps, and every vector helper keeps Chipmunk's
//! rounding (`cpvnormalize` divides by `len + DBL_MIN`). Nothing here is tuned; a deviation from
//! the reference is a bug.

mod body;
mod broad;
mod narrow;
mod space;
mod vect;

pub use body::*;
pub use space::*;
pub use vect::*;
