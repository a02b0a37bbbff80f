//! The load test's analysis, pure: the tracking error over the scenario's window from the
//! daemon's trace, the recording's ticks, the I/O side's held and predicted ticks from the
//! daemon's `runs.csv`, and the pairing of each tick's error with its end-to-end latency. Reads
//! the files it is given; starts nothing, writes nothing.

use anyhow::{Context, bail};
use galfenol_trace::{TraceRow, WINDOW_EPS_S, in_window};
use std::collections::HashMap;
use std::path::Path;

/// One tick of the daemon's trace inside the error window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct WindowTick {
    /// Tick index in the run.
    pub(super) k: u64,
    pub(super) reference_m: f64,
    pub(super) measured_m: f64,
    /// x_d − y_meas, m.
    pub(super) error_m: f64,
    /// x_d − y_true, m; NaN on ticks without a true position (stale samples, hardware).
    pub(super) error_true_m: f64,
}

/// The tracking error of one run over its scenario's error window.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct WindowError {
    /// max |x_d − y_meas| over the window, µm ([`galfenol_experiment::metrics`]).
    pub(super) max_error_um: f64,
    /// max |x_d − y_true| over the window, µm; None if no tick in it has a true position.
    pub(super) max_error_true_um: Option<f64>,
    /// The ticks in the window, in trace order.
    pub(super) ticks: Vec<WindowTick>,
    /// Ticks of the window absent from the trace (records the daemon's queue dropped).
    pub(super) ticks_missing: u64,
}

/// The error window of a run of `ticks` ticks at `period_s` from its trace `rows` (read from
/// `path`, named in every error). A trace that stops before the window's last tick is refused.
pub(super) fn window_error(rows: &[TraceRow], path: &Path, period_s: f64, ticks: u64, window_s: [f64; 2]) -> anyhow::Result<WindowError> {
    let k_of = |t_s: f64| (t_s / period_s).round().max(0.0) as u64;
    // The window's first and last tick of the run (a window ending at the run's end has its last
    // tick one period before it).
    let first_k = ((window_s[0] - WINDOW_EPS_S) / period_s).ceil().max(0.0) as u64;
    let last_k = (((window_s[1] + WINDOW_EPS_S) / period_s).floor().max(0.0) as u64).min(ticks.saturating_sub(1));
    let Some(end_k) = rows.iter().map(|r| k_of(r.t_s)).max() else {
        bail!("{}: the trace has no ticks (the run was cut short before its first tick)", path.display());
    };
    if end_k < last_k || first_k > last_k {
        bail!(
            "{}: the trace ends at tick {end_k} (t = {:.4} s), before the end of the error window [{}, {}] s (tick {last_k}); the run was cut short",
            path.display(),
            end_k as f64 * period_s,
            window_s[0],
            window_s[1]
        );
    }
    let ticks_in: Vec<WindowTick> = rows
        .iter()
        .filter(|r| in_window(r.t_s, window_s))
        .map(|r| WindowTick {
            k: k_of(r.t_s),
            reference_m: r.signals.reference_m,
            measured_m: r.signals.measured_m,
            error_m: r.signals.error_m(),
            error_true_m: r.signals.true_error_m(),
        })
        .collect();
    let m = galfenol_experiment::metrics(rows, None, window_s);
    let has_true = ticks_in.iter().any(|t| t.error_true_m.is_finite());
    Ok(WindowError {
        max_error_um: m.max_error_um,
        max_error_true_um: has_true.then_some(m.max_error_true_um),
        ticks_missing: (last_k - first_k + 1).saturating_sub(ticks_in.len() as u64),
        ticks: ticks_in,
    })
}

/// [`window_error`] of the trace file the daemon wrote at `path`.
pub(super) fn read_window_error(path: &Path, period_s: f64, ticks: u64, window_s: [f64; 2]) -> anyhow::Result<WindowError> {
    if !path.exists() {
        bail!(
            "{}: galfenold wrote no trace there (it was run with --trace-dir {})",
            path.display(),
            path.parent().unwrap_or(path).display()
        );
    }
    let rows = galfenol_experiment::output::read_trace(path).with_context(|| format!("reading the daemon's trace {}", path.display()))?;
    window_error(&rows, path, period_s, ticks, window_s)
}

/// One tick of a recording (`galfenol record` CSV).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct RecordedTick {
    pub(super) k: u64,
    /// sent − release, ns (0 if unknown).
    pub(super) end_to_end_ns: u64,
    pub(super) reference_m: f64,
    pub(super) measured_m: f64,
}

/// What the load test takes from a recording.
#[derive(Debug, Clone, PartialEq, Default)]
pub(super) struct Recording {
    /// Over every tick recorded.
    pub(super) overruns: u64,
    /// Ticks with a stale sample, over every tick recorded.
    pub(super) late_samples: u64,
    /// The ticks of the last run recorded (a run repeats its tick indices, so a new one starts
    /// where k goes back or the run id changes).
    pub(super) last_run: Vec<RecordedTick>,
}

/// Read a `galfenol record` CSV; columns are found by name and every error names the file.
pub(super) fn read_recording(csv_path: &Path) -> anyhow::Result<Recording> {
    use galfenol_bus::telemetry::TraceFlags;
    let mut r = csv::Reader::from_path(csv_path).with_context(|| format!("reading {}", csv_path.display()))?;
    let header = r.headers().with_context(|| format!("reading {}", csv_path.display()))?.clone();
    let column = |name: &str| {
        header.iter().position(|h| h == name).with_context(|| format!("{}: no column {name} (header: {header:?})", csv_path.display()))
    };
    let [run_c, k_c, e2e_c, flags_c, x_d_c, y_c] =
        [column("run_id")?, column("k")?, column("end_to_end_ns")?, column("flags")?, column("x_d_m")?, column("y_meas_m")?];
    let mut out = Recording::default();
    let mut last: Option<(u32, u64)> = None;
    for (i, rec) in r.records().enumerate() {
        let rec = rec.with_context(|| format!("reading {}", csv_path.display()))?;
        let line = i + 2;
        fn field<T: std::str::FromStr>(rec: &csv::StringRecord, c: usize, name: &str, path: &Path, line: usize) -> anyhow::Result<T> {
            rec.get(c).and_then(|v| v.parse().ok()).with_context(|| format!("{} line {line}: {name} is not a number", path.display()))
        }
        let run_id: u32 = field(&rec, run_c, "run_id", csv_path, line)?;
        let tick = RecordedTick {
            k: field(&rec, k_c, "k", csv_path, line)?,
            end_to_end_ns: field(&rec, e2e_c, "end_to_end_ns", csv_path, line)?,
            reference_m: field(&rec, x_d_c, "x_d_m", csv_path, line)?,
            measured_m: field(&rec, y_c, "y_meas_m", csv_path, line)?,
        };
        let flags: u32 = field(&rec, flags_c, "flags", csv_path, line)?;
        out.overruns += u64::from(flags & TraceFlags::OVERRUN != 0);
        out.late_samples += u64::from(flags & TraceFlags::STALE_SAMPLE != 0);
        if last.is_some_and(|(run, k)| run != run_id || tick.k <= k) {
            out.last_run.clear();
        }
        last = Some((run_id, tick.k));
        out.last_run.push(tick);
    }
    Ok(out)
}

/// What the I/O side reported over a daemon's runs, from its `runs.csv`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(super) struct IoTicks {
    /// The runs (rows) summed.
    pub(super) runs: usize,
    /// Ticks it played a predicted command over (the controller was late).
    pub(super) predicted: u64,
    /// Ticks it held an older command over (nothing came for the tick).
    pub(super) held: u64,
}

/// Sum `io_predicted_ticks` and `io_held_ticks` over every row of the daemon's `runs.csv`; columns
/// are found by name and every error names the file (and the line).
pub(super) fn read_io_ticks(path: &Path) -> anyhow::Result<IoTicks> {
    let mut r = csv::Reader::from_path(path).with_context(|| format!("reading {}", path.display()))?;
    let header = r.headers().with_context(|| format!("reading {}", path.display()))?.clone();
    let column = |name: &str| header.iter().position(|h| h == name).with_context(|| format!("{}: no column {name}", path.display()));
    let (predicted_c, held_c) = (column("io_predicted_ticks")?, column("io_held_ticks")?);
    let mut out = IoTicks::default();
    for (i, rec) in r.records().enumerate() {
        let rec = rec.with_context(|| format!("reading {}", path.display()))?;
        let count = |c: usize, name: &str| -> anyhow::Result<u64> {
            rec.get(c).and_then(|v| v.parse().ok()).with_context(|| format!("{} line {}: {name} is not a count", path.display(), i + 2))
        };
        out.predicted += count(predicted_c, "io_predicted_ticks")?;
        out.held += count(held_c, "io_held_ticks")?;
        out.runs += 1;
    }
    Ok(out)
}

/// Which error the error-against-latency figure shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum ErrorKind {
    /// x_d − y_true.
    True,
    /// x_d − y_meas.
    Measured,
}

impl ErrorKind {
    pub(super) fn axis_label(self) -> &'static str {
        match self {
            Self::True => "per-tick |x_d − y_true| [µm]",
            Self::Measured => "per-tick |x_d − y_meas| [µm]",
        }
    }
}

/// The window's ticks paired with their latency.
#[derive(Debug, Clone, PartialEq, Default)]
pub(super) struct Pairing {
    /// (end-to-end latency µs, |error| µm), one per paired tick, in trace order.
    pub(super) points: Vec<(f64, f64)>,
    /// Window ticks with no recorded latency for the same tick of the same run.
    pub(super) unpaired: usize,
    /// Window ticks without the error asked for (no true position on that tick).
    pub(super) no_error: usize,
}

/// Pair each tick of the window with the recorded tick of the same index, if that is the same
/// tick of the same run: the recording's x_d and y_meas equal the trace's to the bit (both are the
/// daemon's own values), which tells the run apart from an earlier run of the same scenario.
pub(super) fn pair(window: &[WindowTick], recorded: &[RecordedTick], kind: ErrorKind) -> Pairing {
    let by_k: HashMap<u64, &RecordedTick> = recorded.iter().map(|r| (r.k, r)).collect();
    let mut out = Pairing::default();
    for t in window {
        let error_m = match kind {
            ErrorKind::True => t.error_true_m,
            ErrorKind::Measured => t.error_m,
        };
        if !error_m.is_finite() {
            out.no_error += 1;
            continue;
        }
        match by_k.get(&t.k) {
            Some(r)
                if r.end_to_end_ns > 0
                    && r.reference_m.to_bits() == t.reference_m.to_bits()
                    && r.measured_m.to_bits() == t.measured_m.to_bits() =>
            {
                out.points.push((r.end_to_end_ns as f64 / 1e3, error_m.abs() * 1e6));
            }
            _ => out.unpaired += 1,
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use galfenol_trace::TickSignals;

    const T: f64 = 1e-4;

    /// A trace row as the daemon writes it: t = k·T, x_d, y_meas, y_true.
    fn row(k: u64, x_d_m: f64, y_meas_m: f64, y_true_m: f64) -> TraceRow {
        TraceRow {
            t_s: k as f64 * T,
            signals: TickSignals { reference_m: x_d_m, measured_m: y_meas_m, true_m: y_true_m, ..Default::default() },
            clamped: false,
        }
    }

    /// A 3 s run at 10 kHz (the lab 1hz scenario: 30 000 ticks) with error 1 nm measured and
    /// 0.5 nm true everywhere, and the given (k, measured error m, true error m) put in.
    fn run_1hz(special: &[(u64, f64, f64)]) -> Vec<TraceRow> {
        (0..30_000)
            .map(|k| {
                let x_d = 1.5e-6 * (k as f64 * T * std::f64::consts::TAU).sin();
                let (e, e_true) = special.iter().find(|s| s.0 == k).map_or((1e-9, 0.5e-9), |s| (s.1, s.2));
                row(k, x_d, x_d - e, x_d - e_true)
            })
            .collect()
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-9 * b.abs().max(1e-12)
    }

    #[test]
    fn window_error_takes_the_scenario_window_and_nothing_outside_it() {
        // Big errors just outside [1, 3] s (ticks 9999 and before) must not count; the window's
        // edge tick 10 000 (t = 1 s up to rounding) and its last tick 29 999 must.
        let rows = run_1hz(&[(9_999, 9e-6, 9e-6), (0, 7e-6, 7e-6), (10_000, 2e-9, -3e-9), (29_999, -4e-9, 1e-9), (20_000, 1e-9, f64::NAN)]);
        let w = window_error(&rows, Path::new("t.csv"), T, 30_000, [1.0, 3.0]).unwrap();
        assert_eq!(w.ticks.len(), 20_000);
        assert_eq!((w.ticks[0].k, w.ticks.last().unwrap().k), (10_000, 29_999));
        assert_eq!(w.ticks_missing, 0);
        assert!(close(w.max_error_um, 0.004), "{}", w.max_error_um);
        assert!(close(w.max_error_true_um.unwrap(), 0.003), "{:?}", w.max_error_true_um);
        // The per-tick errors are the ones the metric maximised over.
        let max_tick_um = w.ticks.iter().map(|t| t.error_m.abs()).fold(0.0, f64::max) * 1e6;
        assert_eq!(max_tick_um.to_bits(), w.max_error_um.to_bits());
        assert!(w.ticks.iter().find(|t| t.k == 20_000).unwrap().error_true_m.is_nan(), "a tick without y_true stays NaN");
    }

    #[test]
    fn window_error_without_true_position_has_none_and_counts_dropped_ticks() {
        let mut rows: Vec<TraceRow> = run_1hz(&[])
            .into_iter()
            .map(|mut r| {
                r.signals.true_m = f64::NAN;
                r
            })
            .collect();
        rows.retain(|r| ![15_000, 15_001].contains(&((r.t_s / T).round() as u64)));
        let w = window_error(&rows, Path::new("t.csv"), T, 30_000, [1.0, 3.0]).unwrap();
        assert_eq!(w.max_error_true_um, None);
        assert!(close(w.max_error_um, 0.001));
        assert_eq!((w.ticks.len(), w.ticks_missing), (19_998, 2));
    }

    #[test]
    fn a_short_or_empty_trace_is_an_error_naming_the_file() {
        let path = Path::new("out/idle-trace/lab-1hz-hobdob.csv");
        let mut rows = run_1hz(&[]);
        rows.truncate(25_000); // stopped at 2.5 s
        let e = window_error(&rows, path, T, 30_000, [1.0, 3.0]).unwrap_err().to_string();
        assert!(e.contains("out/idle-trace/lab-1hz-hobdob.csv") && e.contains("cut short") && e.contains("tick 24999"), "{e}");
        // One tick short of the end is still short.
        let mut rows = run_1hz(&[]);
        rows.pop();
        assert!(window_error(&rows, path, T, 30_000, [1.0, 3.0]).is_err());
        let e = window_error(&[], path, T, 30_000, [1.0, 3.0]).unwrap_err().to_string();
        assert!(e.contains("lab-1hz-hobdob.csv") && e.contains("no ticks"), "{e}");
    }

    #[test]
    fn read_window_error_reads_the_daemons_file_and_names_a_missing_or_broken_one() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("lab-1hz-hobdob.csv");
        let e = format!("{:#}", read_window_error(&path, T, 30_000, [1.0, 3.0]).unwrap_err());
        assert!(e.contains(&path.display().to_string()) && e.contains("no trace"), "{e}");
        galfenol_experiment::output::write_trace(&path, &run_1hz(&[(12_345, -6e-9, 2.5e-9)])).unwrap();
        let w = read_window_error(&path, T, 30_000, [1.0, 3.0]).unwrap();
        assert!(close(w.max_error_um, 0.006) && close(w.max_error_true_um.unwrap(), 0.0025), "{w:?}");
        std::fs::write(&path, "t_s,x_d_m\n0,1\n").unwrap();
        let e = format!("{:#}", read_window_error(&path, T, 30_000, [1.0, 3.0]).unwrap_err());
        assert!(e.contains(&path.display().to_string()), "{e}");
        std::fs::write(&path, galfenol_experiment::output::TRACE_HEADER.join(",") + "\n").unwrap();
        let e = format!("{:#}", read_window_error(&path, T, 30_000, [1.0, 3.0]).unwrap_err());
        assert!(e.contains(&path.display().to_string()) && e.contains("no ticks"), "{e}");
    }

    /// A recording line: run, k, end-to-end ns, flags, x_d, y_meas (generation 0).
    fn rec_line(run: u32, k: u64, e2e_ns: u64, flags: u32, x_d: f64, y: f64) -> String {
        format!("{run},{k},{},{},1000,{e2e_ns},0,{flags},{x_d},{y},{},{y},0,0,0,0,0,,,0", k as f64 * T, e2e_ns / 2, x_d - y)
    }

    #[test]
    fn read_recording_counts_everything_and_keeps_the_last_run() {
        use galfenol_bus::telemetry::TraceFlags;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("idle-galfenold.csv");
        let mut text = crate::command::record::record_header().join(",") + "\n";
        // A first run (k 0..4, one overrun and one stale sample), then the same scenario again.
        for k in 0..5 {
            let flags = match k {
                1 => TraceFlags::OVERRUN,
                3 => TraceFlags::STALE_SAMPLE | TraceFlags::LATE,
                _ => 0,
            };
            text += &(rec_line(0, k, 20_000, flags, 1e-6, 0.9e-6) + "\n");
        }
        for k in [0, 1, 3] {
            text += &(rec_line(0, k, 30_000 + k, TraceFlags::STALE_SAMPLE, 2e-6, 1.9e-6) + "\n");
        }
        std::fs::write(&path, &text).unwrap();
        let r = read_recording(&path).unwrap();
        assert_eq!((r.overruns, r.late_samples), (1, 4));
        assert_eq!(r.last_run.iter().map(|t| (t.k, t.end_to_end_ns)).collect::<Vec<_>>(), [(0, 30_000), (1, 30_001), (3, 30_003)]);
        assert_eq!((r.last_run[0].reference_m, r.last_run[0].measured_m), (2e-6, 1.9e-6));
        // A line that does not parse is named by file and line.
        std::fs::write(&path, text + "0,x,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,,,0\n").unwrap();
        let e = format!("{:#}", read_recording(&path).unwrap_err());
        assert!(e.contains("idle-galfenold.csv line 10") && e.contains(" k "), "{e}");
    }

    #[test]
    fn read_io_ticks_sums_every_run_and_names_a_bad_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("runs.csv");
        std::fs::write(&path, "scenario,skipped,io_predicted_ticks,io_held_ticks\n1hz,30,29,1\n1hz,0,0,0\n1hz,5,0,5\n").unwrap();
        assert_eq!(read_io_ticks(&path).unwrap(), IoTicks { runs: 3, predicted: 29, held: 6 });
        std::fs::write(&path, "scenario,io_held_ticks\n1hz,3\n").unwrap();
        let e = format!("{:#}", read_io_ticks(&path).unwrap_err());
        assert!(e.contains("runs.csv") && e.contains("no column io_predicted_ticks"), "{e}");
        std::fs::write(&path, "io_predicted_ticks,io_held_ticks\n1,2\n-1,2\n").unwrap();
        let e = format!("{:#}", read_io_ticks(&path).unwrap_err());
        assert!(e.contains("runs.csv line 3") && e.contains("io_predicted_ticks is not a count"), "{e}");
        let e = format!("{:#}", read_io_ticks(&dir.path().join("none.csv")).unwrap_err());
        assert!(e.contains("none.csv"), "{e}");
    }

    fn tick(k: u64, x_d: f64, y: f64, y_true: f64) -> WindowTick {
        WindowTick { k, reference_m: x_d, measured_m: y, error_m: x_d - y, error_true_m: x_d - y_true }
    }

    fn rec(k: u64, e2e_ns: u64, x_d: f64, y: f64) -> RecordedTick {
        RecordedTick { k, end_to_end_ns: e2e_ns, reference_m: x_d, measured_m: y }
    }

    #[test]
    fn pairing_joins_the_same_tick_of_the_same_run_only() {
        let window = [
            tick(3, 1e-6, 0.999e-6, 1.0005e-6),
            tick(4, 1e-6, 1.002e-6, f64::NAN),
            tick(5, 1e-6, 1.0e-6, 1.0e-6),
            tick(6, 2e-6, 1.996e-6, 1.999e-6),
            tick(7, 2e-6, 2.0e-6, 2.0e-6),
        ];
        let recorded = [
            rec(3, 15_300, 1e-6, 0.999e-6),
            rec(4, 52_000, 1e-6, 1.002e-6),
            // k 5 not recorded (a batch lost); k 6 from another run (its y_meas differs); k 7
            // with no latency (lockstep).
            rec(6, 90_000, 2e-6, 1.997e-6),
            rec(7, 0, 2e-6, 2.0e-6),
        ];
        let m = pair(&window, &recorded, ErrorKind::Measured);
        assert_eq!((m.unpaired, m.no_error), (3, 0));
        assert_eq!(m.points.len(), 2);
        assert_eq!(m.points[0].0, 15.3);
        assert!(close(m.points[0].1, 0.001) && m.points[1].0 == 52.0 && close(m.points[1].1, 0.002), "{:?}", m.points);
        let t = pair(&window, &recorded, ErrorKind::True);
        // k 4 has no true position: counted apart, not plotted.
        assert_eq!((t.unpaired, t.no_error), (3, 1));
        assert_eq!(t.points.len(), 1);
        assert!(t.points[0].0 == 15.3 && close(t.points[0].1, 0.0005), "{:?}", t.points);
    }
}
