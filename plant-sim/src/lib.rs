//! The plant simulator process: the digital twin behind the I/O contract (README "The I/O
//! contract"), exactly as a hardware I/O process would sit behind it.
//!
//! It answers ARM with sample 0 of a fresh twin, each actuation k with sample k+1, and applies the
//! safe state when actuation stops arriving. It never decides control and never blocks the daemon.

pub mod inject;
pub mod serve;

pub use serve::{ServeOptions, ServeSummary, serve};
