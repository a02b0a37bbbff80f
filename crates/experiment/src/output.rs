//! Files an experiment writes: one CSV trace per run and `summary.csv`.
//!
//! Numbers are written with Rust's shortest round-trip formatting, so the same run gives
//! byte-identical files. Only writes into the directory it is given. Each file is written whole
//! ([`galfenol_trace::durable::write_atomically_with`]): it appears, or replaces the old one, only
//! once complete; a failure (a full disk, a read-only directory) names the file and the OS error
//! and leaves the old file as it was, never part of a new one.

use crate::plan::RunResult;
use galfenol_trace::durable::{csv_row, write_atomically_with};
use std::path::{Path, PathBuf};

/// The exact header of `summary.csv`.
pub const SUMMARY_HEADER: [&str; 8] =
    ["family", "scenario", "controller", "max_error_um", "max_error_true_um", "command_noise_v_rms", "peak_command_v", "clamped_samples"];

pub use galfenol_trace::csv_file::{OutputError, TRACE_HEADER, read_trace, trace_file_name, write_trace};

/// Write `summary.csv` with [`SUMMARY_HEADER`].
pub fn write_summary(path: &Path, results: &[RunResult]) -> Result<(), OutputError> {
    let mut text = Vec::new();
    csv_row(&mut text, SUMMARY_HEADER);
    for r in results {
        let m = &r.metrics;
        csv_row(
            &mut text,
            [
                r.family.clone(),
                r.scenario.clone(),
                r.controller.name().to_owned(),
                m.max_error_um.to_string(),
                m.max_error_true_um.to_string(),
                m.command_noise_v_rms.to_string(),
                m.peak_command_v.to_string(),
                m.clamped_samples.to_string(),
            ],
        );
    }
    Ok(write_atomically_with(path, |w| w.write_all(&text))?)
}

/// The exact header of `learning.csv`: every complete learned period of every run that learned.
pub const LEARNING_HEADER: [&str; 10] = [
    "family",
    "scenario",
    "controller",
    "period",
    "start_s",
    "max_error_um",
    "rms_error_um",
    "max_error_true_um",
    "clamped_samples",
    "period_samples",
];

/// Write `learning.csv` with [`LEARNING_HEADER`].
pub fn write_learning(path: &Path, results: &[RunResult]) -> Result<(), OutputError> {
    let mut text = Vec::new();
    csv_row(&mut text, LEARNING_HEADER);
    for r in results {
        let Some(l) = &r.learning else { continue };
        for p in &l.periods {
            csv_row(
                &mut text,
                [
                    r.family.clone(),
                    r.scenario.clone(),
                    r.controller.name().to_owned(),
                    p.index.to_string(),
                    p.start_s.to_string(),
                    (p.max_error_m * 1e6).to_string(),
                    (p.rms_error_m * 1e6).to_string(),
                    (p.max_error_true_m * 1e6).to_string(),
                    p.clamped.to_string(),
                    l.period_samples.to_string(),
                ],
            );
        }
    }
    Ok(write_atomically_with(path, |w| w.write_all(&text))?)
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
    if results.iter().any(|r| r.learning.is_some()) {
        let learning = dir.join("learning.csv");
        write_learning(&learning, results)?;
        written.push(learning);
    }
    Ok(written)
}
