//! Configurations stored in the model file, their validation, the sizes derived from them, and
//! each network's topology: [`unet_steps`] and [`trunk_steps`] list the graphs' steps once, and
//! the graphs, the parameter layout ([`crate::params`]), the counts and the trainer walk them.

mod encoder;
mod policy;
mod schedule;
mod unet;

pub use encoder::*;
pub use policy::*;
pub use schedule::*;
pub use unet::*;
