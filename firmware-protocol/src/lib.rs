//! `crossway-firmware-protocol`: what the firmware (`firmware/`) and the host say to each other,
//! defined once for both sides.
//!
//! - [`input`]: the blob the runner writes and the firmware embeds: a header ("CWIN", version,
//!   precision, sampler, sizes) and one record per test input.
//! - [`output`]: the lines the firmware prints over semihosting, written by its `write_*`
//!   functions and read back by [`output::Line::parse`]; the first line names the protocol
//!   [`output::VERSION`], which the runner checks.
//! - [`pattern`]: the test observation of a board's boot self-check, which its build script
//!   runs on the host core.
//!
//! `no_std` and allocation-free: the firmware links it as it is.
#![cfg_attr(not(test), no_std)]
#![deny(unsafe_code)]

pub mod input;
pub mod output;
pub mod pattern;
