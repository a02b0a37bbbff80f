//! A finished run as the daemon reports it: the text it prints, and its row of `runs.csv`.
//!
//! `runs.csv` is written from one table of (column, value) pairs ([`RUNS_COLUMNS`]): the header
//! and every row come from the same list, in the same order. The file is appended across
//! restarts, one whole row per write, fsynced as each run ends ([`RunsCsv`]). Never on the
//! real-time thread.

use crate::record::{Counters, RunEnd};
use galfenol_trace::durable::{AppendFile, FileError, csv_row};
use hdrhistogram::Histogram;
use std::path::{Path, PathBuf};

pub use galfenol_bus::histogram::Percentiles;

/// One finished run as the telemetry thread saw it.
#[derive(Debug, Clone)]
pub struct RunReport {
    pub run_id: u32,
    pub family: String,
    pub scenario: String,
    pub controller: String,
    /// The scenario's error window, s.
    pub error_window_s: [f64; 2],
    pub period_ns: u64,
    /// Real-time mode (lateness and end-to-end times are meaningful).
    pub realtime: bool,
    /// The real-time set-up was incomplete.
    pub degraded: bool,
    pub end: RunEnd,
    /// The loop's counters at the run's end.
    pub counters: Counters,
    /// Records received for this run's ticks (equals `counters.ticks` unless dropped).
    pub records: u64,
    pub wake_lateness: Percentiles,
    pub compute: Percentiles,
    pub end_to_end: Percentiles,
    /// Full histograms (for benchmarks and logs).
    pub wake_lateness_hist: Histogram<u64>,
    pub end_to_end_hist: Histogram<u64>,
    /// max |x_d − y_meas| and max |x_d − y_true| over the window, µm (NaN if no true position).
    pub max_error_um: f64,
    pub max_error_true_um: f64,
    pub trace_file: Option<PathBuf>,
    /// Learning control at the run's end (phase 0: the law did not learn).
    pub learning: LearningReport,
}

/// Learning control over a run, as the telemetry thread saw it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LearningReport {
    pub last: galfenol_bus::telemetry::LearningSummary,
    /// max |x_d − y_true| over the last complete period, m (NaN without a true position).
    pub last_period_true_max_m: f64,
    /// The tick learning froze at, if it did.
    pub frozen_at_tick: Option<u64>,
}

impl LearningReport {
    pub fn phase_name(&self) -> &'static str {
        galfenol_control::learning::LearningPhase::from_code(self.last.phase).map_or("off", |p| p.name())
    }
}

/// What ended a lockstep run as `Faulted` (lockstep has no recovery: its one fault).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LockstepFault {
    FollowingError,
    Clamped,
    BadSamples,
}

/// The fault that ended a lockstep run, from its counters.
pub fn lockstep_fault(c: &galfenol_bus::telemetry::Counters) -> LockstepFault {
    if c.faults_following_error > 0 {
        LockstepFault::FollowingError
    } else if c.faults_clamped > 0 {
        LockstepFault::Clamped
    } else {
        LockstepFault::BadSamples
    }
}

impl std::fmt::Display for RunReport {
    /// The run's summary as galfenold prints it (several lines, no trailing newline).
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let c = &self.counters;
        let end = match self.end {
            RunEnd::Completed => "",
            RunEnd::Interrupted => " [INTERRUPTED]",
            RunEnd::IoTimeout => " [ABORTED: the I/O process did not answer]",
            RunEnd::Faulted => match lockstep_fault(c) {
                LockstepFault::FollowingError => " [ABORTED: following error beyond the limit]",
                LockstepFault::Clamped => " [ABORTED: command held at the limit]",
                LockstepFault::BadSamples => " [ABORTED: bad samples in a row]",
            },
        };
        write!(
            f,
            "{}/{} {}{}{end}\n    max |error| {:.5} µm (true {:.5} µm) over [{}, {}] s",
            self.family,
            self.scenario,
            self.controller,
            if self.degraded { " [DEGRADED real time]" } else { "" },
            self.max_error_um,
            self.max_error_true_um,
            self.error_window_s[0],
            self.error_window_s[1]
        )?;
        if self.realtime {
            write!(f, "\n    wake lateness {}\n    end-to-end     {}", self.wake_lateness, self.end_to_end)?;
        }
        write!(f, "\n    compute        {}", self.compute)?;
        write!(
            f,
            "\n    ticks {}: {} on time, {} late, {} overruns, {} releases skipped; {} stale samples, {} discarded; {} clamped; {} records dropped",
            c.ticks, c.on_time, c.late, c.overruns, c.skipped, c.stale_samples, c.discarded_samples, c.clamped, c.records_dropped
        )?;
        if c.io_held_ticks > 0 || c.io_predicted_ticks > 0 {
            write!(
                f,
                "\n    the I/O side held the last command over {} ticks and played a predicted one over {} (the controller was late)",
                c.io_held_ticks, c.io_predicted_ticks
            )?;
        }
        if c.rejected_total() > 0 || c.duplicate_samples > 0 || c.faults > 0 {
            write!(
                f,
                "\n    samples rejected: {} non-finite, {} out of range, {} time not advancing, {} sequence ahead; {} duplicates",
                c.rejected[0], c.rejected[1], c.rejected[2], c.rejected[3], c.duplicate_samples
            )?;
        }
        let l = &self.learning;
        if l.last.phase != 0 {
            let um = |m: f64| m * 1e6;
            write!(
                f,
                "\n    learning ({}): iteration {} after {} periods of {} ticks; last period max |error| {:.5} µm (true {:.5} µm), rms {:.5} µm; max |Δ| {:.5} µm; {} resets, {} late updates, {} periods skipped",
                l.phase_name(),
                l.last.iteration,
                l.last.periods,
                l.last.period_ticks,
                um(l.last.last_max_error_m),
                um(l.last_period_true_max_m),
                um(l.last.last_rms_error_m),
                um(l.last.correction_max_m),
                l.last.resets,
                l.last.late_updates,
                l.last.skipped_periods
            )?;
            if let Some(t) = l.frozen_at_tick {
                write!(f, "\n    LEARNING FROZE at tick {t}: the correction was withdrawn, the law ran without it from then on")?;
            }
        }
        if c.faults > 0 {
            write!(
                f,
                "\n    FAULTS {} ({} I/O lost, {} bad samples, {} following error, {} clamped): first at tick {}, {} ticks in safe state (0 V), {} recoveries",
                c.faults,
                c.faults_io_lost,
                c.faults_bad_samples,
                c.faults_following_error,
                c.faults_clamped,
                c.first_fault_tick,
                c.fault_ticks,
                c.recoveries
            )?;
        }
        Ok(())
    }
}

/// One column of `runs.csv`: its name and how a report fills it.
pub type RunsColumn = (&'static str, fn(&RunReport) -> String);

fn n(v: u64) -> String {
    v.to_string()
}

/// The columns of `runs.csv`, in order: the header is their names, each row their values.
pub const RUNS_COLUMNS: &[RunsColumn] = &[
    ("family", |r| r.family.clone()),
    ("scenario", |r| r.scenario.clone()),
    ("controller", |r| r.controller.clone()),
    ("end", |r| r.end.name().to_owned()),
    ("ticks", |r| n(r.counters.ticks)),
    ("on_time", |r| n(r.counters.on_time)),
    ("late", |r| n(r.counters.late)),
    ("overruns", |r| n(r.counters.overruns)),
    ("skipped", |r| n(r.counters.skipped)),
    ("stale_samples", |r| n(r.counters.stale_samples)),
    ("discarded_samples", |r| n(r.counters.discarded_samples)),
    ("duplicate_samples", |r| n(r.counters.duplicate_samples)),
    ("rejected_non_finite", |r| n(r.counters.rejected[0])),
    ("rejected_out_of_range", |r| n(r.counters.rejected[1])),
    ("rejected_time", |r| n(r.counters.rejected[2])),
    ("rejected_sequence", |r| n(r.counters.rejected[3])),
    ("faults", |r| n(r.counters.faults)),
    ("faults_io_lost", |r| n(r.counters.faults_io_lost)),
    ("faults_bad_samples", |r| n(r.counters.faults_bad_samples)),
    ("faults_following_error", |r| n(r.counters.faults_following_error)),
    ("faults_clamped", |r| n(r.counters.faults_clamped)),
    ("fault_ticks", |r| n(r.counters.fault_ticks)),
    ("recoveries", |r| n(r.counters.recoveries)),
    ("first_fault_tick", |r| if r.counters.first_fault_tick == u64::MAX { String::new() } else { n(r.counters.first_fault_tick) }),
    ("clamped", |r| n(r.counters.clamped)),
    ("records_dropped", |r| n(r.counters.records_dropped)),
    ("notifications", |r| n(r.counters.notifications)),
    ("io_predicted_ticks", |r| n(r.counters.io_predicted_ticks)),
    ("io_held_ticks", |r| n(r.counters.io_held_ticks)),
    ("records", |r| n(r.records)),
    ("first_release_ns", |r| n(r.counters.first_release_ns)),
    ("last_release_ns", |r| n(r.counters.last_release_ns)),
    ("period_ns", |r| n(r.period_ns)),
    ("elapsed_ns", |r| n(r.counters.elapsed_ns)),
    ("lateness_p50_ns", |r| n(r.wake_lateness.p50)),
    ("lateness_p99_ns", |r| n(r.wake_lateness.p99)),
    ("lateness_p999_ns", |r| n(r.wake_lateness.p999)),
    ("lateness_max_ns", |r| n(r.wake_lateness.max)),
    ("end_to_end_p50_ns", |r| n(r.end_to_end.p50)),
    ("end_to_end_p99_ns", |r| n(r.end_to_end.p99)),
    ("end_to_end_p999_ns", |r| n(r.end_to_end.p999)),
    ("end_to_end_max_ns", |r| n(r.end_to_end.max)),
    ("compute_p50_ns", |r| n(r.compute.p50)),
    ("compute_p99_ns", |r| n(r.compute.p99)),
    ("parameter_generation_at_start", |r| n(r.counters.parameter_generation_at_start)),
    ("parameter_generation", |r| n(r.counters.parameter_generation)),
    ("parameter_changes", |r| n(r.counters.parameter_changes)),
    ("max_error_um", |r| r.max_error_um.to_string()),
    ("max_error_true_um", |r| r.max_error_true_um.to_string()),
    ("learning", |r| if r.learning.last.phase == 0 { String::new() } else { r.learning.phase_name().to_owned() }),
    ("learning_iteration", |r| n(r.learning.last.iteration)),
    ("learning_last_max_error_um", |r| (r.learning.last.last_max_error_m * 1e6).to_string()),
    ("learning_last_true_max_error_um", |r| (r.learning.last_period_true_max_m * 1e6).to_string()),
    ("learning_resets", |r| n(r.learning.last.resets)),
    ("learning_late_updates", |r| n(r.learning.last.late_updates)),
    ("learning_periods", |r| n(r.learning.last.periods)),
    ("learning_skipped_periods", |r| n(r.learning.last.skipped_periods)),
];

/// Why `runs.csv` could not be opened or a row of it written (the file, the OS error, what is left).
#[derive(Debug, thiserror::Error)]
#[error(transparent)]
pub struct RunsCsvError(#[from] pub FileError);

/// `runs.csv`: one row per finished run, appended across restarts. Each row is built in memory
/// and handed to the file in one write, then fsynced; a failed write cuts the file back to its
/// last whole row (see [`galfenol_trace::durable::AppendFile`]). A file whose header is not
/// [`RUNS_COLUMNS`] (another version's columns) is moved aside to `runs.<unix-time>.csv`, never
/// mixed with this layout.
pub struct RunsCsv {
    file: AppendFile,
}

/// What [`RunsCsv::open`] found, for the log.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RunsCsvOpened {
    /// A new file (its header written).
    New,
    /// An existing file of these columns, appended to; `torn_bytes` of a torn last row were cut.
    Appending { rows: u64, torn_bytes: u64 },
    /// An existing file of other columns, moved to this path; a new file started.
    Rotated { old: PathBuf },
}

/// The header line of `runs.csv`.
fn header_line() -> Vec<u8> {
    let mut line = Vec::new();
    csv_row(&mut line, RUNS_COLUMNS.iter().map(|(name, _)| *name));
    line
}

impl RunsCsv {
    /// Open `path` to append to it (created with its header if missing or empty; moved aside
    /// first if its header is another layout's).
    pub fn open(path: &Path) -> Result<(Self, RunsCsvOpened), RunsCsvError> {
        let header = header_line();
        let existing = match std::fs::File::open(path) {
            Ok(f) => {
                let mut first = Vec::new();
                std::io::BufRead::read_until(&mut std::io::BufReader::new(f), b'\n', &mut first).map_err(|e| FileError {
                    path: path.to_owned(),
                    action: "read",
                    cause: e,
                    left: String::new(),
                })?;
                Some(first)
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(e) => return Err(FileError { path: path.to_owned(), action: "read", cause: e, left: String::new() }.into()),
        };
        let mut opened = RunsCsvOpened::New;
        if let Some(first) = &existing
            && !first.is_empty()
            && *first != header
        {
            let old = rotated_name(path);
            std::fs::rename(path, &old).map_err(|e| FileError {
                path: path.to_owned(),
                action: "move aside (its columns differ)",
                cause: e,
                left: format!(" to {}", old.display()),
            })?;
            galfenol_trace::durable::sync_dir(path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new(".")))?;
            opened = RunsCsvOpened::Rotated { old };
        }
        let (mut file, torn_bytes) = AppendFile::open_append(path, "row")?;
        if file.committed_bytes() == 0 {
            file.staged().extend_from_slice(&header);
            file.commit_and_sync()?;
        } else if opened == RunsCsvOpened::New {
            let rows = std::fs::read(path).map_or(0, |b| b.iter().filter(|&&c| c == b'\n').count() as u64).saturating_sub(1);
            opened = RunsCsvOpened::Appending { rows, torn_bytes };
        }
        Ok((Self { file }, opened))
    }

    /// Append `r`'s row in one write and fsync it. On failure the file ends on its last whole
    /// row, and the error says so.
    pub fn append(&mut self, r: &RunReport) -> Result<(), RunsCsvError> {
        self.file.stage_row(RUNS_COLUMNS.iter().map(|(_, value)| value(r)));
        Ok(self.file.commit_and_sync()?)
    }

    pub fn path(&self) -> &Path {
        self.file.path()
    }
}

/// `runs.<unix-time>.csv` beside `path` (with a counter if that exists too).
fn rotated_name(path: &Path) -> PathBuf {
    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let stem = path.file_stem().map_or_else(|| "runs".into(), |s| s.to_string_lossy().into_owned());
    (0u32..)
        .map(|i| path.with_file_name(if i == 0 { format!("{stem}.{now}.csv") } else { format!("{stem}.{now}-{i}.csv") }))
        .find(|p| !p.exists())
        .expect("a free name")
}

#[cfg(test)]
mod tests {
    use super::*;
    use galfenol_bus::histogram::latency_histogram;
    use std::io::Write;

    fn report() -> RunReport {
        let mut counters =
            Counters { ticks: 10, on_time: 9, late: 1, faults: 1, faults_io_lost: 1, first_fault_tick: 4, ..Counters::default() };
        counters.rejected[2] = 3;
        RunReport {
            run_id: 0,
            family: "lab".into(),
            scenario: "1hz".into(),
            controller: "hobdob".into(),
            error_window_s: [0.5, 1.0],
            period_ns: 100_000,
            realtime: true,
            degraded: false,
            end: RunEnd::Completed,
            counters,
            records: 10,
            wake_lateness: Percentiles { p50: 1500, ..Default::default() },
            compute: Percentiles::default(),
            end_to_end: Percentiles::default(),
            wake_lateness_hist: latency_histogram(),
            end_to_end_hist: latency_histogram(),
            max_error_um: 0.0125,
            max_error_true_um: f64::NAN,
            trace_file: None,
            learning: LearningReport::default(),
        }
    }

    #[test]
    fn runs_csv_header_and_row_come_from_one_table() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("runs.csv");
        let (mut w, opened) = RunsCsv::open(&path).unwrap();
        assert_eq!(opened, RunsCsvOpened::New);
        w.append(&report()).unwrap();
        let mut r = csv::Reader::from_path(&path).unwrap();
        let header = r.headers().unwrap().clone();
        let row = r.records().next().unwrap().unwrap();
        assert_eq!(header.len(), RUNS_COLUMNS.len());
        assert_eq!(row.len(), header.len());
        let get = |name: &str| row.get(header.iter().position(|h| h == name).unwrap()).unwrap().to_owned();
        assert_eq!(get("rejected_time"), "3");
        assert_eq!(get("first_fault_tick"), "4");
        assert_eq!(get("lateness_p50_ns"), "1500");
        assert_eq!(get("end"), "Completed");
        assert_eq!(get("max_error_true_um"), "NaN");
        let mut names: Vec<_> = RUNS_COLUMNS.iter().map(|(n, _)| *n).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), RUNS_COLUMNS.len(), "column names are unique");
    }

    #[test]
    fn runs_csv_is_appended_across_restarts_and_another_layout_is_moved_aside() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("runs.csv");
        let mut odd = report();
        odd.scenario = "a, \"quoted\"\nname".into();
        RunsCsv::open(&path).unwrap().0.append(&report()).unwrap();
        // A restart appends; a torn last row (a power cut in a write) is cut first.
        std::fs::OpenOptions::new().append(true).open(&path).unwrap().write_all(b"lab,1hz,hob").unwrap();
        let (mut w, opened) = RunsCsv::open(&path).unwrap();
        assert_eq!(opened, RunsCsvOpened::Appending { rows: 1, torn_bytes: 11 });
        w.append(&odd).unwrap();
        let mut r = csv::Reader::from_path(&path).unwrap();
        let rows: Vec<csv::StringRecord> = r.records().map(Result::unwrap).collect();
        assert_eq!(rows.len(), 2);
        assert!(rows.iter().all(|row| row.len() == RUNS_COLUMNS.len()), "whole rows");
        assert_eq!(&rows[1][1], "a, \"quoted\"\nname", "a scenario's name stays one field");
        // Another version's columns: moved aside, never mixed.
        std::fs::write(&path, "family,scenario\nlab,1hz\n").unwrap();
        let (mut w, opened) = RunsCsv::open(&path).unwrap();
        let RunsCsvOpened::Rotated { old } = opened else { panic!("{opened:?}") };
        assert_eq!(std::fs::read_to_string(&old).unwrap(), "family,scenario\nlab,1hz\n");
        assert!(old.file_name().unwrap().to_str().unwrap().starts_with("runs.") && old != path);
        w.append(&report()).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.lines().count(), 2);
        assert_eq!(text.as_bytes()[..super::header_line().len()], super::header_line()[..]);
    }

    #[test]
    fn the_report_text_says_what_happened() {
        let text = report().to_string();
        assert!(text.starts_with("lab/1hz hobdob\n    max |error| 0.01250 µm"), "{text}");
        assert!(text.contains("wake lateness p50 1.5 µs"), "{text}");
        assert!(text.contains("ticks 10: 9 on time, 1 late"), "{text}");
        assert!(text.contains("3 time not advancing"), "{text}");
        assert!(text.contains("FAULTS 1 (1 I/O lost, 0 bad samples, 0 following error, 0 clamped): first at tick 4"), "{text}");
        let mut lockstep = report();
        lockstep.realtime = false;
        lockstep.counters = Counters::default();
        let text = lockstep.to_string();
        assert!(!text.contains("wake lateness") && !text.contains("FAULTS") && !text.contains("rejected"), "{text}");
        assert!(!text.contains("learning"), "{text}");
        let mut learning = report();
        learning.learning = LearningReport {
            last: galfenol_bus::telemetry::LearningSummary {
                phase: 4,
                period_ticks: 100,
                iteration: 7,
                periods: 12,
                last_max_error_m: 0.0085e-6,
                ..Default::default()
            },
            last_period_true_max_m: 0.002e-6,
            frozen_at_tick: Some(1299),
        };
        let text = learning.to_string();
        assert!(
            text.contains("learning (frozen (divergence)): iteration 7 after 12 periods of 100 ticks; last period max |error| 0.00850 µm (true 0.00200 µm)"),
            "{text}"
        );
        assert!(text.contains("LEARNING FROZE at tick 1299"), "{text}");
    }
}
