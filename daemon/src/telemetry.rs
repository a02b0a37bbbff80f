//! The non-real-time telemetry thread: drains the loop's record queue; publishes trace batches and
//! status snapshots (counters, real-time status, interval HdrHistograms of wake lateness, compute
//! time, end-to-end tick time and I/O round trip) to any number of clients without ever waiting for
//! them; builds each run's report; and, if asked, writes each run's trace in the experiment's CSV
//! format.
//!
//! It may allocate, block and write files; the loop never waits for it (in real-time mode).

use crate::record::{Record, RunCounters, RunEnd, TickFlags, TickRecord};
use galfenol_bus::ServiceNames;
use galfenol_bus::ports::{Ipc, TelemetryServices};
use galfenol_bus::telemetry::{
    ControlKind, ControlRequest, Counters, EncodedHistogram, HISTOGRAM_BYTES, StatusFlags, StatusSnapshot, TRACE_BATCH, TraceBatch,
    TraceSample, fixed, unpack_events,
};
use galfenol_experiment::TraceRow;
use galfenol_experiment::metrics::metrics;
use galfenol_experiment::output::{trace_file_name, write_trace};
use galfenol_rt::clock::monotonic_ns;
use hdrhistogram::Histogram;
use hdrhistogram::serialization::{Serializer, V2DeflateSerializer};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::atomic::{AtomicI32, AtomicU32, AtomicU64};
use std::time::Duration;

/// What the telemetry thread needs to know about the runs.
#[derive(Debug, Clone)]
pub struct TelemetrySetup {
    pub family: String,
    pub controller: String,
    /// (name, error window in s) of every scenario of the configuration, by run id.
    pub scenarios: Vec<(String, [f64; 2])>,
    /// Write `<family>-<scenario>-<controller>.csv` here at the end of each run.
    pub trace_dir: Option<PathBuf>,
    /// Real-time mode (lateness is meaningful).
    pub realtime: bool,
    /// Publish telemetry on this instance (None: reports only).
    pub publish_on: Option<ServiceNames>,
    /// Period of the status snapshots, ns (default 100 ms: 10 Hz).
    pub snapshot_period_ns: u64,
    /// The real-time status, written by the main thread once set-up is done.
    pub rt: Arc<RtShared>,
    /// `daemon.on_recovery = "hold"`: a fault waits for an operator's clear.
    pub hold_faults: bool,
}

/// Real-time status shared with the telemetry thread (atomics: the loop thread takes no lock).
#[derive(Debug, Default)]
pub struct RtShared {
    /// [`StatusFlags`] bits DEGRADED, PREEMPT_RT, SCHED_FIFO, MEMORY_LOCKED, LOCKSTEP.
    pub flags: AtomicU32,
    pub priority: AtomicU32,
    pub cpu: AtomicI32,
    /// Operator "clear fault" requests received (the loop compares it with its own count).
    pub clear_requests: AtomicU64,
}

/// Percentiles of one histogram, in ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Percentiles {
    pub p50: u64,
    pub p99: u64,
    pub p999: u64,
    pub max: u64,
    pub count: u64,
}

impl Percentiles {
    fn of(h: &Histogram<u64>) -> Self {
        Self {
            p50: h.value_at_quantile(0.5),
            p99: h.value_at_quantile(0.99),
            p999: h.value_at_quantile(0.999),
            max: h.max(),
            count: h.len(),
        }
    }
}

impl std::fmt::Display for Percentiles {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let us = |ns: u64| ns as f64 / 1000.0;
        write!(f, "p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs", us(self.p50), us(self.p99), us(self.p999), us(self.max))
    }
}

/// One finished run as the telemetry thread saw it.
#[derive(Debug, Clone)]
pub struct RunReport {
    pub run_id: u32,
    pub scenario: String,
    pub end: RunEnd,
    pub counters: RunCounters,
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
}

fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("valid bounds")
}

struct Current {
    run_id: u32,
    lateness: Histogram<u64>,
    compute: Histogram<u64>,
    end_to_end: Histogram<u64>,
    rows: Vec<TraceRow>,
    period_s: f64,
    records: u64,
}

/// Publishers of the telemetry thread (created on it: iceoryx2 ports are not Send).
struct Bus {
    _node: iceoryx2::prelude::Node<Ipc>,
    trace: Publisher<Ipc, TraceBatch, ()>,
    status: Publisher<Ipc, StatusSnapshot, ()>,
    control: Subscriber<Ipc, ControlRequest, ()>,
}

fn open_bus(names: &ServiceNames) -> Result<Bus, String> {
    let node = galfenol_bus::ports::node("galfenold-telemetry").map_err(|e| e.to_string())?;
    let services = TelemetryServices::open_or_create(&node, names).map_err(|e| e.to_string())?;
    let trace = services.trace.publisher_builder().create().map_err(|e| e.to_string())?;
    let status = services.status.publisher_builder().create().map_err(|e| e.to_string())?;
    let control = galfenol_bus::ports::control_service(&node, names)
        .map_err(|e| e.to_string())?
        .subscriber_builder()
        .create()
        .map_err(|e| e.to_string())?;
    Ok(Bus { _node: node, trace, status, control })
}

/// What is published, accumulated between snapshots.
struct Live {
    batch: Box<TraceBatch>,
    batch_sequence: u64,
    last_batch_ns: u64,
    snapshot_sequence: u64,
    interval_start_ns: u64,
    interval_start_unix_ms: u64,
    /// In the order of `HISTOGRAMS`.
    interval: [Histogram<u64>; 4],
    interval_ticks: u64,
    interval_max_abs_error_m: f64,
    interval_sum_sq_error_m2: f64,
    counters: Counters,
    run_id: u32,
    running: bool,
    next_sequence: u64,
    period_ns: u32,
    /// The fault cause of the last tick (0: none).
    fault_cause: u32,
}

fn unix_ms() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64)
}

fn encode(h: &Histogram<u64>) -> EncodedHistogram {
    let mut out = EncodedHistogram { len: 0, truncated: 0, bytes: [0; HISTOGRAM_BYTES] };
    if h.is_empty() {
        return out;
    }
    let mut buf = Vec::new();
    match V2DeflateSerializer::new().serialize(h, &mut buf) {
        Ok(_) if buf.len() <= HISTOGRAM_BYTES => {
            out.bytes[..buf.len()].copy_from_slice(&buf);
            out.len = buf.len() as u32;
        }
        _ => out.truncated = 1,
    }
    out
}

impl Live {
    fn new() -> Self {
        Self {
            batch: Box::new(TraceBatch {
                protocol_version: galfenol_bus::PROTOCOL_VERSION,
                run_id: 0,
                batch_sequence: 0,
                records_dropped_total: 0,
                count: 0,
                period_ns: 0,
                samples: [TraceSample::default(); TRACE_BATCH],
            }),
            batch_sequence: 0,
            last_batch_ns: monotonic_ns(),
            snapshot_sequence: 0,
            interval_start_ns: monotonic_ns(),
            interval_start_unix_ms: unix_ms(),
            interval: [histogram(), histogram(), histogram(), histogram()],
            interval_ticks: 0,
            interval_max_abs_error_m: 0.0,
            interval_sum_sq_error_m2: 0.0,
            counters: Counters::default(),
            run_id: 0,
            running: false,
            next_sequence: 0,
            period_ns: 0,
            fault_cause: 0,
        }
    }

    fn tick(&mut self, t: &TickRecord, realtime: bool) {
        // Ticks are consecutive within a run: a jump is records the loop's queue dropped.
        if t.sequence > self.next_sequence {
            self.counters.records_dropped += t.sequence - self.next_sequence;
        }
        self.next_sequence = t.sequence + 1;
        let c = &mut self.counters;
        c.ticks += 1;
        c.skipped += t.skipped;
        if t.flags & TickFlags::OVERRUN != 0 {
            c.overruns += 1;
        } else if t.flags & TickFlags::LATE != 0 {
            c.late += 1;
        } else {
            c.on_time += 1;
        }
        if t.flags & TickFlags::STALE_SAMPLE != 0 {
            c.stale_samples += 1;
        }
        if t.flags & TickFlags::CLAMPED != 0 {
            c.clamped += 1;
        }
        if t.flags & TickFlags::REJECTED_SAMPLE != 0 {
            c.rejected_samples += 1;
        }
        c.duplicate_samples += t.duplicates;
        let fault_cause = unpack_events(t.events).1.map_or(0, |f| f as u32);
        if fault_cause != 0 {
            if self.fault_cause == 0 {
                c.faults += 1;
            }
            c.fault_ticks += 1;
        }
        self.fault_cause = fault_cause;
        let lateness = if realtime { t.wake_ns.saturating_sub(t.release_ns) } else { 0 };
        let e2e = if realtime { t.sent_ns.saturating_sub(t.release_ns) } else { 0 };
        let compute = t.sent_ns.saturating_sub(t.wake_ns);
        if realtime {
            let _ = self.interval[0].record(lateness.max(1));
            let _ = self.interval[2].record(e2e.max(1));
        }
        let _ = self.interval[1].record(compute.max(1));
        if t.io_round_trip_ns > 0 {
            let _ = self.interval[3].record(t.io_round_trip_ns);
        }
        let error = t.reference_m - t.measured_m;
        self.interval_ticks += 1;
        self.interval_max_abs_error_m = self.interval_max_abs_error_m.max(error.abs());
        self.interval_sum_sq_error_m2 += error * error;
        let sat = |v: u64| v.min(u32::MAX as u64) as u32;
        let flags = t.flags;
        let n = self.batch.count as usize;
        self.batch.samples[n] = TraceSample {
            sequence: t.sequence,
            lateness_ns: sat(lateness),
            compute_ns: sat(compute),
            end_to_end_ns: sat(e2e),
            io_round_trip_ns: sat(t.io_round_trip_ns),
            flags,
            events: t.events,
            reference_m: t.reference_m,
            measured_m: t.measured_m,
            error_m: error,
            true_m: t.true_m,
            command_v: t.command_v,
            disturbance_estimate_n: t.disturbance_estimate_n,
            hysteresis_state_a: t.hysteresis_state_a,
            current_estimate_a: t.current_estimate_a,
        };
        self.batch.count += 1;
    }

    fn flush_batch(&mut self, bus: &Bus) {
        self.last_batch_ns = monotonic_ns();
        if self.batch.count == 0 {
            return;
        }
        self.batch.run_id = self.run_id;
        self.batch.batch_sequence = self.batch_sequence;
        self.batch.records_dropped_total = self.counters.records_dropped;
        self.batch.period_ns = self.period_ns;
        if let Err(e) = bus.trace.send_copy(*self.batch) {
            tracing::warn!("publishing a trace batch: {e}");
        }
        self.batch_sequence += 1;
        self.batch.count = 0;
    }

    fn snapshot(&mut self, bus: &Bus, setup: &TelemetrySetup) {
        let now = monotonic_ns();
        let rt_flags = setup.rt.flags.load(Ordering::Relaxed);
        let (scenario, _) = setup.scenarios.get(self.run_id as usize).cloned().unwrap_or_default();
        let snapshot = Box::new(StatusSnapshot {
            protocol_version: galfenol_bus::PROTOCOL_VERSION,
            flags: rt_flags
                | if self.running { StatusFlags::RUNNING } else { 0 }
                | if self.fault_cause != 0 { StatusFlags::FAULT } else { 0 }
                | if self.fault_cause != 0 && setup.hold_faults { StatusFlags::AWAITING_CLEAR } else { 0 },
            snapshot_sequence: self.snapshot_sequence,
            run_id: self.run_id,
            priority: setup.rt.priority.load(Ordering::Relaxed),
            cpu: setup.rt.cpu.load(Ordering::Relaxed),
            fault_cause: self.fault_cause,
            interval_start_unix_ms: self.interval_start_unix_ms,
            interval_ns: now - self.interval_start_ns,
            scenario: fixed(&scenario),
            controller: fixed(&setup.controller),
            family: fixed(&setup.family),
            counters: self.counters,
            interval_ticks: self.interval_ticks,
            interval_max_abs_error_m: self.interval_max_abs_error_m,
            interval_rms_error_m: if self.interval_ticks > 0 {
                (self.interval_sum_sq_error_m2 / self.interval_ticks as f64).sqrt()
            } else {
                0.0
            },
            histograms: [encode(&self.interval[0]), encode(&self.interval[1]), encode(&self.interval[2]), encode(&self.interval[3])],
        });
        if let Err(e) = bus.status.send_copy(*snapshot) {
            tracing::warn!("publishing a status snapshot: {e}");
        }
        self.snapshot_sequence += 1;
        self.interval_start_ns = now;
        self.interval_start_unix_ms = unix_ms();
        for h in &mut self.interval {
            h.reset();
        }
        self.interval_ticks = 0;
        self.interval_max_abs_error_m = 0.0;
        self.interval_sum_sq_error_m2 = 0.0;
    }
}

/// Logs each fault as it begins and ends, with what led to it (the loop itself cannot log).
#[derive(Debug, Default)]
struct FaultLog {
    last_good_tick: Option<u64>,
    /// Max wake lateness since the last good sample, ns.
    lateness_since_good_ns: u64,
    /// (cause, first tick) of the fault in progress.
    current: Option<(galfenol_bus::telemetry::FaultCause, u64)>,
}

impl FaultLog {
    fn tick(&mut self, t: &TickRecord, scenario: &str, period_ns: u64) {
        let (reject, fault) = unpack_events(t.events);
        match (self.current, fault) {
            (None, Some(cause)) => {
                // The loop itself woke more than T/2 late while the samples were missing: its CPU
                // was taken away (a machine or hypervisor stall), and an I/O process sharing or
                // waiting for it could not run either.
                let loop_cpu_starved = self.lateness_since_good_ns > period_ns / 2;
                tracing::warn!(
                    scenario,
                    tick = t.sequence,
                    last_good_sample_tick = self.last_good_tick,
                    max_wake_lateness_since_us = self.lateness_since_good_ns / 1000,
                    loop_cpu_starved,
                    reject = reject.map(|r| r.name()),
                    "FAULT: {}; safe state (0 V) every tick{}",
                    cause.name(),
                    if loop_cpu_starved { " (the loop's own CPU was starved meanwhile: a machine stall)" } else { "" }
                );
                self.current = Some((cause, t.sequence));
            }
            (Some((cause, since)), None) => {
                tracing::warn!(scenario, tick = t.sequence, ticks_in_fault = t.sequence - since, "fault ({}) over: resuming", cause.name());
                self.current = None;
            }
            _ => {}
        }
        let lateness = t.wake_ns.saturating_sub(t.release_ns);
        if t.flags & (TickFlags::STALE_SAMPLE | TickFlags::REJECTED_SAMPLE) == 0 {
            self.last_good_tick = Some(t.sequence);
            self.lateness_since_good_ns = lateness;
        } else {
            self.lateness_since_good_ns = self.lateness_since_good_ns.max(lateness);
        }
    }
}

/// Pass operator requests on to the loop (through an atomic).
fn take_requests(bus: &Bus, rt: &RtShared) {
    loop {
        match bus.control.receive() {
            Ok(Some(request)) => {
                if request.protocol_version == galfenol_bus::PROTOCOL_VERSION && request.kind == ControlKind::CLEAR_FAULT {
                    rt.clear_requests.fetch_add(1, Ordering::AcqRel);
                    tracing::warn!(issued_unix_ms = request.issued_unix_ms, "operator cleared the fault");
                } else {
                    tracing::warn!(kind = request.kind, version = request.protocol_version, "ignored an unknown control request");
                }
            }
            Ok(None) => return,
            Err(e) => {
                tracing::warn!("reading control requests: {e}");
                return;
            }
        }
    }
}

/// Run the telemetry thread's loop until `done` is set and the queue is empty. `on_report` gets
/// each finished run.
pub fn run(setup: TelemetrySetup, mut queue: rtrb::Consumer<Record>, done: Arc<AtomicBool>, mut on_report: impl FnMut(RunReport)) {
    let bus = setup.publish_on.as_ref().and_then(|names| match open_bus(names) {
        Ok(b) => Some(b),
        Err(e) => {
            tracing::error!("telemetry will not be published: {e}");
            None
        }
    });
    let mut live = Live::new();
    let mut current: Option<Current> = None;
    let mut fault_log = FaultLog::default();
    loop {
        if let Some(bus) = &bus {
            take_requests(bus, &setup.rt);
            let now = monotonic_ns();
            if live.batch.count as usize == TRACE_BATCH || now - live.last_batch_ns >= 10_000_000 {
                live.flush_batch(bus);
            }
            if now - live.interval_start_ns >= setup.snapshot_period_ns {
                live.snapshot(bus, &setup);
            }
        }
        let record = match queue.pop() {
            Ok(r) => r,
            Err(_) if done.load(Ordering::Acquire) && queue.is_empty() => {
                if let Some(bus) = &bus {
                    live.flush_batch(bus);
                    live.running = false;
                    live.snapshot(bus, &setup);
                }
                return;
            }
            Err(_) => {
                std::thread::sleep(Duration::from_millis(1));
                continue;
            }
        };
        match record {
            Record::RunStarted { run_id, ticks, period_ns } => {
                if let Some(bus) = &bus {
                    live.flush_batch(bus);
                }
                live.run_id = run_id;
                live.running = true;
                live.counters = Counters::default();
                live.next_sequence = 0;
                live.fault_cause = 0;
                fault_log = FaultLog::default();
                live.period_ns = period_ns as u32;
                current = Some(Current {
                    run_id,
                    lateness: histogram(),
                    compute: histogram(),
                    end_to_end: histogram(),
                    rows: Vec::with_capacity(ticks as usize),
                    period_s: period_ns as f64 * 1e-9,
                    records: 0,
                });
            }
            Record::Tick(t) => {
                if setup.realtime {
                    let scenario = setup.scenarios.get(live.run_id as usize).map_or("?", |(n, _)| n.as_str());
                    fault_log.tick(&t, scenario, u64::from(live.period_ns));
                }
                if bus.is_some() {
                    live.tick(&t, setup.realtime);
                    if live.batch.count as usize == TRACE_BATCH
                        && let Some(bus) = &bus
                    {
                        live.flush_batch(bus);
                    }
                }
                let Some(cur) = current.as_mut() else { continue };
                cur.records += 1;
                if setup.realtime {
                    let _ = cur.lateness.record(t.wake_ns.saturating_sub(t.release_ns).max(1));
                    let _ = cur.end_to_end.record(t.sent_ns.saturating_sub(t.release_ns).max(1));
                }
                let _ = cur.compute.record(t.sent_ns.saturating_sub(t.wake_ns).max(1));
                cur.rows.push(TraceRow {
                    t_s: t.sequence as f64 * cur.period_s,
                    reference_m: t.reference_m,
                    measured_m: t.measured_m,
                    true_m: t.true_m,
                    command_v: t.command_v,
                    disturbance_estimate_n: t.disturbance_estimate_n,
                    hysteresis_state_a: t.hysteresis_state_a,
                    current_estimate_a: t.current_estimate_a,
                    clamped: t.flags & TickFlags::CLAMPED != 0,
                });
            }
            Record::RunEnded { run_id, end, counters } => {
                if let Some(bus) = &bus {
                    live.flush_batch(bus);
                    live.running = false;
                    live.snapshot(bus, &setup);
                }
                let Some(cur) = current.take().filter(|c| c.run_id == run_id) else { continue };
                let (name, window) =
                    setup.scenarios.get(run_id as usize).cloned().unwrap_or_else(|| (format!("run-{run_id}"), [0.0, f64::MAX]));
                let m = metrics(&cur.rows, None, window);
                // Stale ticks carry no true position (NaN); the true error is over the others.
                let has_true = cur.rows.iter().any(|r| !r.true_m.is_nan());
                let trace_file = setup.trace_dir.as_ref().map(|dir| dir.join(trace_file_name(&setup.family, &name, &setup.controller)));
                if let Some(path) = &trace_file
                    && let Err(e) = write_trace(path, &cur.rows)
                {
                    tracing::error!("{e}");
                }
                on_report(RunReport {
                    run_id,
                    scenario: name,
                    end,
                    counters,
                    records: cur.records,
                    wake_lateness: Percentiles::of(&cur.lateness),
                    compute: Percentiles::of(&cur.compute),
                    end_to_end: Percentiles::of(&cur.end_to_end),
                    wake_lateness_hist: cur.lateness,
                    end_to_end_hist: cur.end_to_end,
                    max_error_um: m.max_error_um,
                    max_error_true_um: if has_true { m.max_error_true_um } else { f64::NAN },
                    trace_file,
                });
            }
        }
    }
}
