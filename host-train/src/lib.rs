//! `crossway-train`: host tools for Crossway policies: the `crossway` command line, the
//! safetensors importer and model-file writing. Training with burn comes with the trainer.

pub mod cli;
pub mod config_file;
pub mod import;
pub mod model_io;
