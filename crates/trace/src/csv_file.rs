//! The trace CSV: its header, its file name, writing it (all at once or row by row as a run goes)
//! and reading it back.
//!
//! Numbers are written with Rust's shortest round-trip formatting, so the same run gives
//! byte-identical files whichever process wrote them. Only writes the file it is given: a trace
//! written whole replaces the old file only once complete ([`crate::durable::AtomicFile`]); a
//! trace written row by row never ends in part of a row ([`crate::durable::AppendFile`]).

use crate::durable::{AppendFile, FileError, csv_row, write_atomically_with};
use crate::row::TraceRow;
use galfenol_bus::telemetry::TickSignals;
use std::path::{Path, PathBuf};

/// The header of a trace CSV.
pub const TRACE_HEADER: [&str; 9] = ["t_s", "x_d_m", "y_meas_m", "y_true_m", "u_v", "d_hat_n", "h_hat_a", "i_hat_a", "i_meas_a"];

/// Why a trace file could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    #[error("cannot write {}: {source}", path.display())]
    Csv { path: PathBuf, source: csv::Error },
    #[error("cannot write {}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    /// What was not written and what is left.
    #[error(transparent)]
    File(#[from] FileError),
}

/// `{family}-{scenario}-{controller}.csv`.
pub fn trace_file_name(family: &str, scenario: &str, controller: &str) -> String {
    format!("{family}-{scenario}-{controller}.csv")
}

/// Map a csv error on `path`.
pub fn csv_error(path: &Path) -> impl FnOnce(csv::Error) -> OutputError + '_ {
    move |source| OutputError::Csv { path: path.to_path_buf(), source }
}

fn fields(r: &TraceRow) -> [String; 9] {
    let s = &r.signals;
    [
        r.t_s.to_string(),
        s.reference_m.to_string(),
        s.measured_m.to_string(),
        s.true_m.to_string(),
        s.command_v.to_string(),
        s.disturbance_estimate_n.to_string(),
        s.hysteresis_state_a.to_string(),
        s.current_estimate_a.to_string(),
        s.measured_current_a.to_string(),
    ]
}

/// Rows staged before a [`TraceWriter`] hands them to its file, bytes.
const TRACE_COMMIT_BYTES: usize = 256 * 1024;

/// A trace file written row by row, for a run whose rows are not kept in memory. Rows are staged
/// and committed whole (every 256 KiB and at the end): a failed write (a full disk) cuts the file
/// back to its last whole row and says so.
pub struct TraceWriter {
    file: AppendFile,
}

impl TraceWriter {
    /// Create `path` and write the header.
    pub fn create(path: &Path) -> Result<Self, OutputError> {
        let mut file = AppendFile::create(path, "row")?;
        file.stage_row(TRACE_HEADER);
        file.commit()?;
        Ok(Self { file })
    }

    pub fn push(&mut self, r: &TraceRow) -> Result<(), OutputError> {
        self.file.stage_row(fields(r));
        if self.file.staged_bytes() >= TRACE_COMMIT_BYTES {
            self.file.commit()?;
        }
        Ok(())
    }

    /// Commit every row and fsync the file.
    pub fn finish(mut self) -> Result<PathBuf, OutputError> {
        self.file.commit_and_sync()?;
        Ok(self.file.path().to_owned())
    }
}

/// Write one trace whole: the file appears (or replaces the old one) only once complete.
pub fn write_trace(path: &Path, rows: &[TraceRow]) -> Result<(), OutputError> {
    let mut line = Vec::with_capacity(256);
    write_atomically_with(path, |w| {
        csv_row(&mut line, TRACE_HEADER);
        for r in rows {
            csv_row(&mut line, fields(r));
            if line.len() >= 64 * 1024 {
                w.write_all(&line)?;
                line.clear();
            }
        }
        w.write_all(&line)
    })?;
    Ok(())
}

/// Read a trace written by [`write_trace`] (the `clamped` flag is not in the file: false).
pub fn read_trace(path: &Path) -> Result<Vec<TraceRow>, OutputError> {
    let bad =
        |reason: String| OutputError::Io { path: path.to_path_buf(), source: std::io::Error::new(std::io::ErrorKind::InvalidData, reason) };
    let mut r = csv::Reader::from_path(path).map_err(csv_error(path))?;
    let header: Vec<String> = r.headers().map_err(csv_error(path))?.iter().map(str::to_owned).collect();
    if header != TRACE_HEADER {
        return Err(bad(format!("header {header:?} is not {TRACE_HEADER:?}")));
    }
    let mut rows = Vec::new();
    for (line, rec) in r.records().enumerate() {
        let rec = rec.map_err(csv_error(path))?;
        let f = |i: usize| {
            rec.get(i)
                .and_then(|v| v.parse::<f64>().ok())
                .ok_or_else(|| bad(format!("line {}: column {} is not a number", line + 2, TRACE_HEADER[i])))
        };
        rows.push(TraceRow {
            t_s: f(0)?,
            signals: TickSignals {
                reference_m: f(1)?,
                measured_m: f(2)?,
                true_m: f(3)?,
                command_v: f(4)?,
                disturbance_estimate_n: f(5)?,
                hysteresis_state_a: f(6)?,
                current_estimate_a: f(7)?,
                measured_current_a: f(8)?,
            },
            clamped: false,
        });
    }
    Ok(rows)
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
                signals: TickSignals {
                    reference_m: (k as f64 * 0.1).sin() * 1e-6,
                    measured_m: 1.0 / 3.0 * k as f64 * 1e-9,
                    true_m: f64::NAN,
                    command_v: -2.5e-300,
                    disturbance_estimate_n: 1e300,
                    hysteresis_state_a: -0.0,
                    current_estimate_a: 0.1 + 0.2,
                    measured_current_a: 0.25,
                },
                clamped: false,
            })
            .collect();
        let path = dir.path().join("t.csv");
        write_trace(&path, &rows).unwrap();
        let back = read_trace(&path).unwrap();
        assert_eq!(back.len(), rows.len());
        for (a, b) in rows.iter().zip(&back) {
            assert_eq!(a.signals.measured_m.to_bits(), b.signals.measured_m.to_bits());
            assert_eq!(a.signals.current_estimate_a.to_bits(), b.signals.current_estimate_a.to_bits());
            assert_eq!(a.signals.hysteresis_state_a.to_bits(), b.signals.hysteresis_state_a.to_bits());
            assert!(b.signals.true_m.is_nan());
        }
        // Row by row gives the same bytes as all at once.
        let streamed = dir.path().join("s.csv");
        let mut w = TraceWriter::create(&streamed).unwrap();
        rows.iter().for_each(|r| w.push(r).unwrap());
        w.finish().unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), std::fs::read(&streamed).unwrap());
    }
}
