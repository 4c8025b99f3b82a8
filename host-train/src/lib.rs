//! `crossway-train`: host tools for Crossway policies: the `crossway` command line, the
//! safetensors importer, model-file writing, and the burn trainer (model, data, training,
//! export).

pub mod cli;
pub mod config_file;
pub mod data;
pub mod envs;
pub mod eval;
pub mod export;
pub mod import;
pub mod model;
pub mod model_io;
pub mod par;
pub mod pipeline;
pub mod progress;
pub mod quantize;
pub mod rng;
pub mod train;
