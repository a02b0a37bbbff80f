//! `galfenol record`: a running daemon's trace to CSV and its latency histograms to an
//! HdrHistogram interval log (.hlog, V2 deflate, one tag per histogram), readable by the
//! HdrHistogram log processors. Gapless, or every gap counted and reported at exit; never silent.
//! Both files are flushed every second, so a recorder killed mid-run leaves readable files up to
//! its last flush. Each file only ever receives whole rows (CSV), whole lines (.hlog) or whole
//! chunks (MCAP), staged in memory and written in one write ([`galfenol_trace::durable`]): a
//! write that fails (a full disk) cuts the file back to its last whole row, line or chunk, and
//! the recorder stops with an error naming the file, the OS error and what is left (exit 1).
//!
//! This module is the command: its arguments, attaching, the output files, the stdin control and
//! the poll loop, wiring the pure parts together: [`trigger`] says which ticks a triggered
//! recording writes, [`tally`] counts what was written and missed. It never affects the daemon.

mod tally;
mod trigger;

use crate::cli::{RecordArgs, RecordFormat};
use crate::exit::BadInput;
use crate::telemetry::{Client, decode};
use anyhow::Context;
use galfenol_bus::telemetry::{HISTOGRAMS, StatusSnapshot, TraceBatch, TraceSample, unpack_events};
use galfenol_trace::durable::{AppendFile, LineFile, StagedFile};
use galfenol_viewers::mcap_file::McapRecording;
use hdrhistogram::serialization::interval_log::{IntervalLogWriter, IntervalLogWriterBuilder, IntervalLogWriterError, Tag};
use hdrhistogram::serialization::{Serializer, V2DeflateSerializer};
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use tally::Tally;
use trigger::{Take, Trigger, TriggerWindow};

/// One tick as a recording row is made from it.
pub struct RowIn<'a> {
    pub run_id: u32,
    pub period_s: f64,
    pub s: &'a TraceSample,
}

/// A column of a recording: its name and how a tick fills it.
pub type RecordColumn = (&'static str, fn(&RowIn<'_>) -> String);

/// The columns of a recording, in order: the header is their names, each row their values.
pub const RECORD_COLUMNS: &[RecordColumn] = &[
    ("run_id", |r| r.run_id.to_string()),
    ("k", |r| r.s.sequence.to_string()),
    ("t_s", |r| (r.s.sequence as f64 * r.period_s).to_string()),
    ("lateness_ns", |r| r.s.lateness_ns.to_string()),
    ("compute_ns", |r| r.s.compute_ns.to_string()),
    ("end_to_end_ns", |r| r.s.end_to_end_ns.to_string()),
    ("io_round_trip_ns", |r| r.s.io_round_trip_ns.to_string()),
    ("flags", |r| r.s.flags.to_string()),
    ("x_d_m", |r| r.s.signals.reference_m.to_string()),
    ("y_meas_m", |r| r.s.signals.measured_m.to_string()),
    ("error_m", |r| r.s.signals.error_m().to_string()),
    ("y_true_m", |r| r.s.signals.true_m.to_string()),
    ("u_v", |r| r.s.signals.command_v.to_string()),
    ("d_hat_n", |r| r.s.signals.disturbance_estimate_n.to_string()),
    ("h_hat_a", |r| r.s.signals.hysteresis_state_a.to_string()),
    ("i_hat_a", |r| r.s.signals.current_estimate_a.to_string()),
    ("i_meas_a", |r| r.s.signals.measured_current_a.to_string()),
    ("rejected", |r| unpack_events(r.s.events).0.map_or(String::new(), |x| x.name().to_owned())),
    ("fault", |r| unpack_events(r.s.events).1.map_or(String::new(), |f| f.name().to_owned())),
    ("generation", |r| r.s.generation.to_string()),
];

/// The CSV header of a recording.
pub fn record_header() -> Vec<&'static str> {
    RECORD_COLUMNS.iter().map(|(name, _)| *name).collect()
}

const PAUSED: u8 = 0;
const RECORDING: u8 = 1;
const QUIT: u8 = 2;

/// CSV rows staged before they are written (besides the flush every second), bytes.
const CSV_COMMIT_BYTES: usize = 64 * 1024;

/// MCAP message bytes after which a chunk ends and is written (besides the flush every second):
/// at most this much more than a second's worth is lost to a failed write, and memory stays small.
const MCAP_CHUNK_BYTES: usize = 256 * 1024;

fn row(run_id: u32, period_s: f64, s: &TraceSample) -> impl Iterator<Item = String> + '_ {
    let input = RowIn { run_id, period_s, s };
    RECORD_COLUMNS.iter().map(move |(_, value)| value(&input))
}

/// Where a recording goes: CSV + .hlog (the default) or one MCAP file.
trait Sink {
    /// One tick of run `run_id` (period `period_ns`).
    fn tick(&mut self, run_id: u32, period_ns: u32, s: &TraceSample) -> anyhow::Result<()>;
    /// One status snapshot (its histograms).
    fn status(&mut self, s: &StatusSnapshot) -> anyhow::Result<()>;
    /// Everything so far onto the disk (a recorder killed later keeps it).
    fn flush(&mut self) -> anyhow::Result<()>;
}

/// CSV rows and .hlog intervals.
struct CsvSink<'a> {
    csv: AppendFile,
    hlog: IntervalLogWriter<'a, 'a, LineFile, V2DeflateSerializer>,
    hlog_path: &'a Path,
    log_start_ms: u64,
}

/// A .hlog write error: the file's own message (path, OS error, what is left) for an I/O error.
fn hlog_error<E: std::fmt::Display>(path: &Path, e: IntervalLogWriterError<E>) -> anyhow::Error {
    match e {
        IntervalLogWriterError::IoError(e) => anyhow::anyhow!("{e}"),
        IntervalLogWriterError::SerializeError(e) => anyhow::anyhow!("{}: serializing a histogram: {e}", path.display()),
    }
}

impl Sink for CsvSink<'_> {
    fn tick(&mut self, run_id: u32, period_ns: u32, s: &TraceSample) -> anyhow::Result<()> {
        self.csv.stage_row(row(run_id, period_ns as f64 * 1e-9, s));
        if self.csv.staged_bytes() >= CSV_COMMIT_BYTES {
            self.csv.commit()?;
        }
        Ok(())
    }

    fn status(&mut self, s: &StatusSnapshot) -> anyhow::Result<()> {
        write_intervals(&mut self.hlog, s, self.log_start_ms).map_err(|e| hlog_error(self.hlog_path, e))
    }

    fn flush(&mut self) -> anyhow::Result<()> {
        Ok(self.csv.commit()?)
    }
}

/// One MCAP file (`--format mcap`).
struct McapSink<'a> {
    mcap: Option<McapRecording<StagedFile>>,
    path: &'a Path,
}

impl Sink for McapSink<'_> {
    fn tick(&mut self, run_id: u32, period_ns: u32, s: &TraceSample) -> anyhow::Result<()> {
        let now = galfenol_viewers::channels::now_unix_ns();
        let Some(m) = self.mcap.as_mut() else { return Ok(()) };
        m.tick(run_id, period_ns, s, now).with_context(|| format!("writing {}", self.path.display()))?;
        if m.unflushed_bytes() >= MCAP_CHUNK_BYTES {
            m.flush().with_context(|| format!("writing {}", self.path.display()))?;
        }
        Ok(())
    }

    fn status(&mut self, s: &StatusSnapshot) -> anyhow::Result<()> {
        self.mcap.as_mut().map_or(Ok(()), |m| m.status(s)).with_context(|| format!("writing {}", self.path.display()))
    }

    fn flush(&mut self) -> anyhow::Result<()> {
        self.mcap.as_mut().map_or(Ok(()), McapRecording::flush).with_context(|| format!("flushing {}", self.path.display()))
    }
}

/// What a reader gets of an MCAP recording whose write failed.
const MCAP_LEFT: &str = "the file ends on its last whole chunk (every message up to the last flush, at most a second or 256 KiB of messages before the failure), without a summary: a streaming reader reads it (`mcap cat`), `mcap recover` indexes it";

pub fn run(args: RecordArgs) -> anyhow::Result<()> {
    let trigger = checked(&args)?;
    let format = args.format;
    let mut client = attach(&args.daemon.instance, args.wait_s)?;
    let paths = output_paths(&args.out, format)?;
    let (tally, files) = match format {
        RecordFormat::Csv => {
            let (csv_path, hlog_path) = (&paths[0], &paths[1]);
            let mut csv = AppendFile::create(csv_path, "row")?;
            csv.stage_row(record_header());
            csv.commit()?;
            let mut hlog_file = LineFile(AppendFile::create(hlog_path, "histogram line")?);
            let mut serializer = V2DeflateSerializer::new();
            let log_start = SystemTime::now();
            let log_start_ms = log_start.duration_since(UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64);
            let hlog = IntervalLogWriterBuilder::new()
                .add_comment(
                    "galfenol record: interval histograms of the daemon, values in ns; tags: wake_lateness, compute, end_to_end, io_round_trip",
                )
                .with_start_time(log_start)
                .with_base_time(log_start)
                .begin_log_with(&mut hlog_file, &mut serializer)
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            let mut sink = CsvSink { csv, hlog, hlog_path, log_start_ms };
            let tally = record_loop(&args, trigger, &mut client, &mut sink);
            // Every way out commits and fsyncs what can be written of both files; the first
            // error is the one reported.
            let CsvSink { mut csv, hlog, .. } = sink;
            drop(hlog);
            let csv_done = csv.commit_and_sync();
            let hlog_done = hlog_file.finish();
            let tally = tally?;
            csv_done?;
            hlog_done?;
            (tally, format!("{} and {}", csv_path.display(), hlog_path.display()))
        }
        RecordFormat::Mcap => {
            let path = &paths[0];
            let file = StagedFile::create(path)?;
            let metadata = std::collections::BTreeMap::from([
                ("instance".to_owned(), args.daemon.instance.clone()),
                ("recorder".to_owned(), format!("galfenol record {}", env!("CARGO_PKG_VERSION"))),
            ]);
            let mcap = McapRecording::new(file, &metadata).with_context(|| format!("writing {}", path.display()))?;
            let mut sink = McapSink { mcap: Some(mcap), path };
            let tally = record_loop(&args, trigger, &mut client, &mut sink);
            // Finished (summary and footer) on every way out, unless a write failed: then the file
            // ends on its last whole chunk (a summary would index a chunk that is not there).
            let finished = sink.mcap.take().map(McapRecording::finish).transpose().map_err(anyhow::Error::from).and_then(|f| {
                f.map(|(_, mut file)| file.commit_and_sync()).transpose()?;
                Ok(())
            });
            if let Err(finishing) = finished {
                // The first error (the failed write) is the one reported.
                let e = tally.err().unwrap_or_else(|| finishing.context(format!("finishing {}", path.display())));
                return Err(e.context(format!("{} is not complete: {MCAP_LEFT}", path.display())));
            }
            (tally?, path.display().to_string())
        }
    };
    let (tally, fired_at) = tally;
    println!("{}", tally.summary(&files, fired_at, client.rejected));
    Ok(())
}

/// Attach, then take every tick and snapshot into `sink` until the end (Ctrl-C, `quit`, the
/// duration, the trigger's window, or an error). Returns what was written and where the trigger fired.
fn record_loop(
    args: &RecordArgs,
    trigger: Option<Trigger>,
    client: &mut Client,
    sink: &mut dyn Sink,
) -> anyhow::Result<(Tally, Option<(u32, u64)>)> {
    let state = control(args.paused, trigger.is_some());
    let interrupted = galfenol_edge::stop_on_signals()?;

    let started = Instant::now();
    let mut last_flush = Instant::now();
    let mut window = trigger.map(|t| TriggerWindow::new(t, args.pre_s, args.post_s));
    let mut tally = Tally::default();
    let mut error: Option<anyhow::Error> = None;
    // Both callbacks write to the one sink (never at the same time).
    let sink = std::cell::RefCell::new(sink);
    loop {
        if interrupted.load(Ordering::Relaxed)
            || state.load(Ordering::Relaxed) == QUIT
            || args.duration_s.is_some_and(|d| started.elapsed().as_secs_f64() >= d)
        {
            break;
        }
        let recording = state.load(Ordering::Relaxed) == RECORDING;
        let mut done = false;
        let mut status_error = None;
        let mut batch_error = None;
        let result = client.poll(
            |s, _| {
                if state_recording(&state)
                    && let Err(e) = sink.borrow_mut().status(s)
                {
                    status_error.get_or_insert(e);
                }
            },
            |b, lost| {
                if recording || window.is_some() {
                    tally.batches_lost += lost;
                }
                tally.daemon_dropped = b.records_dropped_total;
                if let Err(e) = write_batch(b, window.as_mut(), &state, &mut **sink.borrow_mut(), &mut tally, args.ticks, &mut done) {
                    batch_error.get_or_insert(e);
                }
            },
        );
        for e in [result.err(), status_error, batch_error].into_iter().flatten() {
            error.get_or_insert(e);
        }
        if error.is_some() || done {
            break;
        }
        if last_flush.elapsed() >= Duration::from_secs(1) {
            sink.borrow_mut().flush()?;
            last_flush = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    if let Some(e) = error {
        return Err(e);
    }
    Ok((tally, window.as_ref().and_then(TriggerWindow::fired_at)))
}

/// The arguments the parser cannot check: the trigger, the windows, the duration.
fn checked(args: &RecordArgs) -> anyhow::Result<Option<Trigger>> {
    let trigger = args.trigger.as_deref().map(Trigger::parse).transpose()?;
    for (name, v) in [("--pre-s", args.pre_s), ("--post-s", args.post_s)] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(BadInput(format!("{name} must be a number of seconds >= 0, got {v}")).into());
        }
    }
    if let Some(d) = args.duration_s
        && !(d.is_finite() && d > 0.0)
    {
        return Err(BadInput(format!("--duration-s must be a positive number of seconds, got {d}")).into());
    }
    if args.ticks == Some(0) {
        return Err(BadInput("--ticks must be at least 1".into()).into());
    }
    Ok(trigger)
}

/// Attach to `instance`, waiting up to `wait_s` for its daemon to appear.
fn attach(instance: &str, wait_s: Option<f64>) -> anyhow::Result<Client> {
    let deadline = Instant::now() + Duration::from_secs_f64(wait_s.unwrap_or(0.0).max(0.0));
    loop {
        match Client::attach(instance, "galfenol-record")? {
            Some(c) => return Ok(c),
            None if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(50)),
            None => {
                return Err(BadInput(format!(
                    "no daemon is running for instance \"{instance}\" (it has no telemetry services); start one first, or pass --wait-s"
                ))
                .into());
            }
        }
    }
}

/// PREFIX.csv and PREFIX.hlog, or PREFIX.mcap, their directory created.
fn output_paths(out: &Path, format: RecordFormat) -> anyhow::Result<Vec<PathBuf>> {
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| BadInput(format!("--out: cannot create {}: {e}", dir.display())))?;
    }
    Ok(match format {
        RecordFormat::Csv => vec![out.with_extension("csv"), out.with_extension("hlog")],
        RecordFormat::Mcap => vec![out.with_extension("mcap")],
    })
}

/// Whether the recording runs (RECORDING), waits (PAUSED: `--paused`, or a trigger that has not
/// fired) or ends (QUIT). With `--paused`, a thread takes `start`, `stop` and `quit` from stdin.
fn control(paused: bool, triggered: bool) -> Arc<AtomicU8> {
    let state = Arc::new(AtomicU8::new(if paused || triggered { PAUSED } else { RECORDING }));
    if paused {
        let state = Arc::clone(&state);
        std::thread::spawn(move || {
            for line in std::io::stdin().lock().lines().map_while(Result::ok) {
                match line.trim() {
                    "start" => state.store(RECORDING, Ordering::Relaxed),
                    "stop" => state.store(PAUSED, Ordering::Relaxed),
                    "quit" => {
                        state.store(QUIT, Ordering::Relaxed);
                        return;
                    }
                    other => eprintln!("galfenol record: unknown command \"{other}\" (start, stop, quit)"),
                }
            }
            state.store(QUIT, Ordering::Relaxed);
        });
        eprintln!("galfenol record: paused; type start, stop or quit");
    }
    state
}

fn state_recording(state: &AtomicU8) -> bool {
    state.load(Ordering::Relaxed) == RECORDING
}

/// Each histogram of snapshot `s` as one interval of its tag (all are tried; the first error is
/// returned).
fn write_intervals<W: Write, S: Serializer>(
    hlog: &mut IntervalLogWriter<'_, '_, W, S>,
    s: &StatusSnapshot,
    log_start_ms: u64,
) -> Result<(), IntervalLogWriterError<S::SerializeError>> {
    let start = Duration::from_millis(s.interval_start_unix_ms.saturating_sub(log_start_ms));
    let duration = Duration::from_nanos(s.interval_ns);
    let mut first_error = Ok(());
    for (i, tag) in HISTOGRAMS.iter().enumerate() {
        if let Some(h) = decode(&s.histograms[i])
            && let Err(e) = hlog.write_histogram(&h, start, duration, Tag::new(tag))
            && first_error.is_ok()
        {
            first_error = Err(e);
        }
    }
    first_error
}

/// The rows of batch `b` that the recording takes: all of them while recording, or what the
/// trigger's `window` says (once it fires, the recording runs; `done` once it is complete). Every
/// row is tried; the first write error is returned.
fn write_batch(
    b: &TraceBatch,
    mut window: Option<&mut TriggerWindow>,
    state: &AtomicU8,
    sink: &mut dyn Sink,
    tally: &mut Tally,
    max_ticks: Option<u64>,
    done: &mut bool,
) -> anyhow::Result<()> {
    let period_s = b.period_ns as f64 * 1e-9;
    let mut first_error = Ok(());
    let full = |tally: &Tally| max_ticks.is_some_and(|n| tally.ticks >= n);
    // `take`, not `[..count]`: a count beyond the batch never panics here (the client has
    // already skipped such a batch).
    for s in b.samples.iter().take(b.count as usize) {
        if full(tally) {
            *done = true;
            break;
        }
        match window.as_deref_mut().map(|w| w.take(b.run_id, period_s, s)) {
            Some(Take::Hold) => continue,
            Some(Take::Fired(held)) => {
                state.store(RECORDING, Ordering::Relaxed);
                // The pre-trigger rows are gap-checked and their write errors reported like
                // every other row.
                for h in held {
                    if full(tally) {
                        break;
                    }
                    tally.written(h.run_id, h.sample.sequence);
                    if let Err(e) = sink.tick(h.run_id, (h.period_s * 1e9).round() as u32, &h.sample)
                        && first_error.is_ok()
                    {
                        first_error = Err(e);
                    }
                }
                continue;
            }
            Some(Take::Done) => {
                *done = true;
                break;
            }
            Some(Take::Write) => {}
            None if !state_recording(state) => continue,
            None => {}
        }
        tally.written(b.run_id, s.sequence);
        if let Err(e) = sink.tick(b.run_id, b.period_ns, s)
            && first_error.is_ok()
        {
            first_error = Err(e);
        }
    }
    // The last row wanted may be a batch's last: the recording ends now, not at a next batch.
    *done |= full(tally);
    first_error
}

#[cfg(test)]
mod tests {
    use super::*;
    use galfenol_bus::telemetry::TRACE_BATCH;

    /// Keeps the sequences it was given.
    #[derive(Default)]
    struct Rows(Vec<u64>);

    impl Sink for Rows {
        fn tick(&mut self, _: u32, _: u32, s: &TraceSample) -> anyhow::Result<()> {
            self.0.push(s.sequence);
            Ok(())
        }
        fn status(&mut self, _: &StatusSnapshot) -> anyhow::Result<()> {
            Ok(())
        }
        fn flush(&mut self) -> anyhow::Result<()> {
            Ok(())
        }
    }

    fn batch(first: u64, count: usize) -> Box<TraceBatch> {
        let mut b = Box::new(TraceBatch {
            protocol_version: galfenol_bus::PROTOCOL_VERSION,
            run_id: 0,
            batch_sequence: 0,
            records_dropped_total: 0,
            count: count as u32,
            period_ns: 100_000,
            samples: [TraceSample::default(); TRACE_BATCH],
        });
        for (i, s) in b.samples.iter_mut().take(count).enumerate() {
            s.sequence = first + i as u64;
        }
        b
    }

    #[test]
    fn ticks_stops_at_exactly_that_many_rows_mid_batch() {
        let state = AtomicU8::new(RECORDING);
        let (mut rows, mut tally, mut done) = (Rows::default(), Tally::default(), false);
        write_batch(&batch(0, 100), None, &state, &mut rows, &mut tally, Some(150), &mut done).unwrap();
        assert!(!done && rows.0.len() == 100);
        write_batch(&batch(100, 100), None, &state, &mut rows, &mut tally, Some(150), &mut done).unwrap();
        assert!(done, "full: the recording ends");
        assert_eq!(rows.0, (0..150).collect::<Vec<_>>());
        assert_eq!((tally.ticks, tally.tick_gaps), (150, 0));
        // Full on a batch's last row: done at once (no later batch may come: the run ended).
        let (mut rows, mut tally, mut done) = (Rows::default(), Tally::default(), false);
        write_batch(&batch(0, 100), None, &state, &mut rows, &mut tally, Some(100), &mut done).unwrap();
        assert!(done && rows.0.len() == 100);
        // Without a limit every row goes.
        let (mut rows, mut tally, mut done) = (Rows::default(), Tally::default(), false);
        write_batch(&batch(0, 100), None, &state, &mut rows, &mut tally, None, &mut done).unwrap();
        assert!(!done && rows.0.len() == 100);
    }
}
