//! `crossway-train`: host tools for Crossway policies: the `crossway` command line, the
//! safetensors importer, model-file writing, and the burn trainer (model, data, training,
//! export).

pub mod cli;
pub mod config_file;
pub mod export;
pub mod import;
pub mod model;
pub mod model_io;
pub mod pipeline;
pub mod quantize;
pub mod train;
