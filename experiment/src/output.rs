//! Files an experiment writes: one CSV trace per run and `summary.csv`.
//!
//! Numbers are written with Rust's shortest round-trip formatting, so the same run gives
//! byte-identical files. Only writes into the directory it is given.

use crate::plan::RunResult;
use galfenol_trace::csv_file::csv_error;
use std::path::{Path, PathBuf};

/// The exact header of `summary.csv`.
pub const SUMMARY_HEADER: [&str; 8] =
    ["family", "scenario", "controller", "max_error_um", "max_error_true_um", "command_noise_v_rms", "peak_command_v", "clamped_samples"];

pub use galfenol_trace::csv_file::{OutputError, TRACE_HEADER, read_trace, trace_file_name, write_trace};

/// Write `summary.csv` with [`SUMMARY_HEADER`].
pub fn write_summary(path: &Path, results: &[RunResult]) -> Result<(), OutputError> {
    let mut w = csv::Writer::from_path(path).map_err(csv_error(path))?;
    w.write_record(SUMMARY_HEADER).map_err(csv_error(path))?;
    for r in results {
        let m = &r.metrics;
        w.write_record([
            r.family.clone(),
            r.scenario.clone(),
            r.controller.name().to_owned(),
            m.max_error_um.to_string(),
            m.max_error_true_um.to_string(),
            m.command_noise_v_rms.to_string(),
            m.peak_command_v.to_string(),
            m.clamped_samples.to_string(),
        ])
        .map_err(csv_error(path))?;
    }
    w.flush().map_err(|source| OutputError::Io { path: path.to_path_buf(), source })
}

/// Write every trace and the summary into `dir` (created if missing); returns the files written.
pub fn write_all(dir: &Path, results: &[RunResult]) -> Result<Vec<PathBuf>, OutputError> {
    std::fs::create_dir_all(dir).map_err(|source| OutputError::Io { path: dir.to_path_buf(), source })?;
    let mut written = Vec::new();
    for r in results {
        let path = dir.join(trace_file_name(&r.family, &r.scenario, r.controller.name()));
        write_trace(&path, &r.trace)?;
        written.push(path);
    }
    let summary = dir.join("summary.csv");
    write_summary(&summary, results)?;
    written.push(summary);
    Ok(written)
}
