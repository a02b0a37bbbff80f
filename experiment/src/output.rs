//! Files an experiment writes: one CSV trace per run and `summary.csv`.
//!
//! Numbers are written with Rust's shortest round-trip formatting, so the same run gives
//! byte-identical files. Only writes into the directory it is given.

use crate::lockstep::TraceRow;
use crate::plan::RunResult;
use std::path::{Path, PathBuf};

/// The exact header of `summary.csv`.
pub const SUMMARY_HEADER: [&str; 8] =
    ["family", "scenario", "controller", "max_error_um", "max_error_true_um", "command_noise_v_rms", "peak_command_v", "clamped_samples"];

/// The header of a trace CSV.
pub const TRACE_HEADER: [&str; 8] = ["t_s", "x_d_m", "y_meas_m", "y_true_m", "u_v", "d_hat_n", "h_hat_a", "i_hat_a"];

/// Why an output file could not be written.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    #[error("cannot write {}: {source}", path.display())]
    Csv { path: PathBuf, source: csv::Error },
    #[error("cannot write {}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
}

/// `{family}-{scenario}-{controller}.csv`.
pub fn trace_file_name(family: &str, scenario: &str, controller: &str) -> String {
    format!("{family}-{scenario}-{controller}.csv")
}

fn csv_err(path: &Path) -> impl FnOnce(csv::Error) -> OutputError + '_ {
    move |source| OutputError::Csv { path: path.to_path_buf(), source }
}

/// Write one trace.
pub fn write_trace(path: &Path, rows: &[TraceRow]) -> Result<(), OutputError> {
    let mut w = csv::Writer::from_path(path).map_err(csv_err(path))?;
    w.write_record(TRACE_HEADER).map_err(csv_err(path))?;
    for r in rows {
        w.write_record([
            r.t_s.to_string(),
            r.reference_m.to_string(),
            r.measured_m.to_string(),
            r.true_m.to_string(),
            r.command_v.to_string(),
            r.disturbance_estimate_n.to_string(),
            r.hysteresis_state_a.to_string(),
            r.current_estimate_a.to_string(),
        ])
        .map_err(csv_err(path))?;
    }
    w.flush().map_err(|source| OutputError::Io { path: path.to_path_buf(), source })
}

/// Read a trace written by [`write_trace`] (the `clamped` flag is not in the file: false).
pub fn read_trace(path: &Path) -> Result<Vec<TraceRow>, OutputError> {
    let bad =
        |reason: String| OutputError::Io { path: path.to_path_buf(), source: std::io::Error::new(std::io::ErrorKind::InvalidData, reason) };
    let mut r = csv::Reader::from_path(path).map_err(csv_err(path))?;
    let header: Vec<String> = r.headers().map_err(csv_err(path))?.iter().map(str::to_owned).collect();
    if header != TRACE_HEADER {
        return Err(bad(format!("header {header:?} is not {TRACE_HEADER:?}")));
    }
    let mut rows = Vec::new();
    for (line, rec) in r.records().enumerate() {
        let rec = rec.map_err(csv_err(path))?;
        let f = |i: usize| {
            rec.get(i)
                .and_then(|v| v.parse::<f64>().ok())
                .ok_or_else(|| bad(format!("line {}: column {} is not a number", line + 2, TRACE_HEADER[i])))
        };
        rows.push(TraceRow {
            t_s: f(0)?,
            reference_m: f(1)?,
            measured_m: f(2)?,
            true_m: f(3)?,
            command_v: f(4)?,
            disturbance_estimate_n: f(5)?,
            hysteresis_state_a: f(6)?,
            current_estimate_a: f(7)?,
            clamped: false,
        });
    }
    Ok(rows)
}

/// Write `summary.csv` with [`SUMMARY_HEADER`].
pub fn write_summary(path: &Path, results: &[RunResult]) -> Result<(), OutputError> {
    let mut w = csv::Writer::from_path(path).map_err(csv_err(path))?;
    w.write_record(SUMMARY_HEADER).map_err(csv_err(path))?;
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
        .map_err(csv_err(path))?;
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn traces_round_trip_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let rows: Vec<TraceRow> = (0..100)
            .map(|k| TraceRow {
                t_s: k as f64 * 1e-4,
                reference_m: (k as f64 * 0.1).sin() * 1e-6,
                measured_m: 1.0 / 3.0 * k as f64 * 1e-9,
                true_m: f64::NAN,
                command_v: -2.5e-300,
                disturbance_estimate_n: 1e300,
                hysteresis_state_a: -0.0,
                current_estimate_a: 0.1 + 0.2,
                clamped: false,
            })
            .collect();
        let path = dir.path().join("t.csv");
        write_trace(&path, &rows).unwrap();
        let back = read_trace(&path).unwrap();
        assert_eq!(back.len(), rows.len());
        for (a, b) in rows.iter().zip(&back) {
            assert_eq!(a.measured_m.to_bits(), b.measured_m.to_bits());
            assert_eq!(a.current_estimate_a.to_bits(), b.current_estimate_a.to_bits());
            assert!(b.true_m.is_nan());
        }
    }
}
