//! `galfenol record`: a running daemon's trace to CSV and its latency histograms to an
//! HdrHistogram interval log (.hlog, V2 deflate, one tag per histogram), readable by the
//! HdrHistogram log processors. Gapless, or every gap counted and reported at exit; never silent.
//! Both files are flushed every second, so a recorder killed mid-run leaves readable files up to
//! its last flush.

use crate::cli::RecordArgs;
use crate::exit::BadInput;
use crate::telemetry::{Client, decode};
use anyhow::Context;
use galfenol_bus::telemetry::{HISTOGRAMS, TraceFlags, TraceSample, unpack_events};
use hdrhistogram::serialization::V2DeflateSerializer;
use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
use std::collections::VecDeque;
use std::io::{BufRead, LineWriter};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// The CSV header of a recording.
pub const RECORD_HEADER: [&str; 18] = [
    "run_id",
    "k",
    "t_s",
    "lateness_ns",
    "compute_ns",
    "end_to_end_ns",
    "io_round_trip_ns",
    "flags",
    "x_d_m",
    "y_meas_m",
    "error_m",
    "y_true_m",
    "u_v",
    "d_hat_n",
    "h_hat_a",
    "i_hat_a",
    "rejected",
    "fault",
];

#[derive(Debug, Clone, Copy, PartialEq)]
enum Trigger {
    ErrorAbove { um: f64 },
    Overrun,
    Clamped,
    Fault,
}

impl Trigger {
    fn parse(s: &str) -> Result<Self, BadInput> {
        match s {
            "overrun" => Ok(Self::Overrun),
            "clamped" => Ok(Self::Clamped),
            "fault" => Ok(Self::Fault),
            _ => s
                .strip_prefix("error-um=")
                .and_then(|v| v.parse::<f64>().ok())
                .filter(|v| v.is_finite() && *v > 0.0)
                .map(|um| Self::ErrorAbove { um })
                .ok_or_else(|| BadInput(format!("--trigger: \"{s}\" is not one of error-um=X (X > 0), overrun, clamped, fault"))),
        }
    }

    fn fires(&self, s: &TraceSample) -> bool {
        match self {
            Self::ErrorAbove { um } => s.signals.error_m().abs() * 1e6 > *um,
            Self::Overrun => s.flags & TraceFlags::OVERRUN != 0,
            Self::Clamped => s.flags & TraceFlags::CLAMPED != 0,
            Self::Fault => s.flags & TraceFlags::FAULT != 0,
        }
    }
}

const PAUSED: u8 = 0;
const RECORDING: u8 = 1;
const QUIT: u8 = 2;

fn row(run_id: u32, period_s: f64, s: &TraceSample) -> [String; 18] {
    let (reject, fault) = unpack_events(s.events);
    [
        run_id.to_string(),
        s.sequence.to_string(),
        (s.sequence as f64 * period_s).to_string(),
        s.lateness_ns.to_string(),
        s.compute_ns.to_string(),
        s.end_to_end_ns.to_string(),
        s.io_round_trip_ns.to_string(),
        s.flags.to_string(),
        s.signals.reference_m.to_string(),
        s.signals.measured_m.to_string(),
        s.signals.error_m().to_string(),
        s.signals.true_m.to_string(),
        s.signals.command_v.to_string(),
        s.signals.disturbance_estimate_n.to_string(),
        s.signals.hysteresis_state_a.to_string(),
        s.signals.current_estimate_a.to_string(),
        reject.map_or(String::new(), |r| r.name().to_owned()),
        fault.map_or(String::new(), |f| f.name().to_owned()),
    ]
}

pub fn run(args: RecordArgs) -> anyhow::Result<()> {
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
    let deadline = Instant::now() + Duration::from_secs_f64(args.wait_s.unwrap_or(0.0).max(0.0));
    let mut client = loop {
        match Client::attach(&args.instance, "galfenol-record")? {
            Some(c) => break c,
            None if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(50)),
            None => {
                return Err(BadInput(format!(
                    "no daemon is running for instance \"{}\" (it has no telemetry services); start one first, or pass --wait-s",
                    args.instance
                ))
                .into());
            }
        }
    };

    let csv_path = args.out.with_extension("csv");
    let hlog_path = args.out.with_extension("hlog");
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| BadInput(format!("--out: cannot create {}: {e}", dir.display())))?;
    }
    let mut csv = csv::Writer::from_path(&csv_path).with_context(|| format!("creating {}", csv_path.display()))?;
    csv.write_record(RECORD_HEADER)?;
    csv.flush()?;
    let mut hlog_file = LineWriter::new(std::fs::File::create(&hlog_path).with_context(|| format!("creating {}", hlog_path.display()))?);
    let mut serializer = V2DeflateSerializer::new();
    let log_start = SystemTime::now();
    let log_start_ms = log_start.duration_since(UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64);
    let mut hlog = IntervalLogWriterBuilder::new()
        .add_comment(
            "galfenol record: interval histograms of the daemon, values in ns; tags: wake_lateness, compute, end_to_end, io_round_trip",
        )
        .with_start_time(log_start)
        .with_base_time(log_start)
        .begin_log_with(&mut hlog_file, &mut serializer)
        .with_context(|| format!("writing {}", hlog_path.display()))?;

    let state = Arc::new(AtomicU8::new(if args.paused || trigger.is_some() { PAUSED } else { RECORDING }));
    if args.paused {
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
    let interrupted = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&interrupted))?;
    }

    let started = Instant::now();
    let mut last_flush = Instant::now();
    let mut ticks = 0u64;
    let mut tick_gaps = 0u64;
    let mut ticks_missing = 0u64;
    let mut batches_lost = 0u64;
    let mut next_k: Option<(u32, u64)> = None;
    let mut daemon_dropped = 0u64;
    let mut runs_seen = std::collections::BTreeSet::new();
    let mut pre: VecDeque<(u32, f64, TraceSample)> = VecDeque::new();
    let mut post_until: Option<f64> = None;
    let mut triggered_at = None;
    let mut error: Option<anyhow::Error> = None;
    let mut hlog_error: Option<anyhow::Error> = None;
    loop {
        if interrupted.load(Ordering::Relaxed)
            || state.load(Ordering::Relaxed) == QUIT
            || args.duration_s.is_some_and(|d| started.elapsed().as_secs_f64() >= d)
        {
            break;
        }
        let recording = state.load(Ordering::Relaxed) == RECORDING;
        let mut done = false;
        let result = client.poll(
            |s, _| {
                if !state_recording(&state) {
                    return;
                }
                let start = Duration::from_millis(s.interval_start_unix_ms.saturating_sub(log_start_ms));
                let duration = Duration::from_nanos(s.interval_ns);
                for (i, tag) in HISTOGRAMS.iter().enumerate() {
                    if let Some(h) = decode(&s.histograms[i])
                        && let Err(e) = hlog.write_histogram(&h, start, duration, Tag::new(tag))
                    {
                        hlog_error.get_or_insert(anyhow::anyhow!("writing {}: {e}", hlog_path.display()));
                    }
                }
            },
            |b, lost| {
                if recording || trigger.is_some() {
                    batches_lost += lost;
                }
                daemon_dropped = b.records_dropped_total;
                let period_s = b.period_ns as f64 * 1e-9;
                for s in &b.samples[..b.count as usize] {
                    if let Some(t) = &trigger {
                        if post_until.is_none() {
                            pre.push_back((b.run_id, period_s, *s));
                            // The window holds this run's last `pre_s`: a previous run's samples go
                            // first (their sequence numbers are not this run's).
                            while pre
                                .front()
                                .is_some_and(|p| p.0 != b.run_id || s.sequence.saturating_sub(p.2.sequence) as f64 * period_s > args.pre_s)
                            {
                                pre.pop_front();
                            }
                            if t.fires(s) {
                                triggered_at = Some((b.run_id, s.sequence));
                                post_until = Some(s.sequence as f64 * period_s + args.post_s);
                                state.store(RECORDING, Ordering::Relaxed);
                                for (run, p, sample) in pre.drain(..) {
                                    let _ = csv.write_record(row(run, p, &sample));
                                    ticks += 1;
                                }
                            }
                            continue;
                        }
                        if post_until.is_some_and(|until| s.sequence as f64 * period_s > until) {
                            done = true;
                            break;
                        }
                    } else if !state_recording(&state) {
                        continue;
                    }
                    // Completeness: ticks are consecutive within a run.
                    match next_k {
                        Some((run, k)) if run == b.run_id && s.sequence > k => {
                            tick_gaps += 1;
                            ticks_missing += s.sequence - k;
                        }
                        _ => {}
                    }
                    next_k = Some((b.run_id, s.sequence + 1));
                    runs_seen.insert(b.run_id);
                    if let Err(e) = csv.write_record(row(b.run_id, period_s, s)) {
                        error.get_or_insert(anyhow::anyhow!("writing {}: {e}", csv_path.display()));
                    }
                    ticks += 1;
                }
            },
        );
        if let Err(e) = result {
            error.get_or_insert(e);
        }
        if let Some(e) = hlog_error.take() {
            error.get_or_insert(e);
        }
        if error.is_some() || done {
            break;
        }
        if last_flush.elapsed() >= Duration::from_secs(1) {
            csv.flush().with_context(|| format!("flushing {}", csv_path.display()))?;
            last_flush = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    csv.flush()?;
    drop(hlog);
    std::io::Write::flush(&mut hlog_file)?;
    if let Some(e) = error {
        return Err(e);
    }
    let gaps = if batches_lost == 0 && ticks_missing == 0 {
        "gapless".to_owned()
    } else {
        format!("GAPS: {batches_lost} trace batch(es) lost by this recorder, {tick_gaps} gap(s) with {ticks_missing} tick(s) missing")
    };
    println!(
        "recorded {ticks} tick(s) of {} run(s) to {} and {}: {gaps}; the daemon's own queue dropped {daemon_dropped} record(s){}{}",
        runs_seen.len().max(usize::from(ticks > 0)),
        csv_path.display(),
        hlog_path.display(),
        triggered_at.map_or(String::new(), |(run, k)| format!("; triggered at run {run} tick {k}")),
        if client.rejected > 0 {
            format!("; {} message(s) of another protocol version or malformed skipped", client.rejected)
        } else {
            String::new()
        }
    );
    Ok(())
}

fn state_recording(state: &AtomicU8) -> bool {
    state.load(Ordering::Relaxed) == RECORDING
}
