//! The channels outside viewers see (Foxglove live, MCAP files, PlotJuggler): their topics, their
//! JSON schemas (derived from the message types, so the two never disagree), and the one
//! conversion of the bus's trace samples and status snapshots into JSON messages with their log
//! times.
//!
//! Pure: bus messages in, bytes out. It never opens a port, a socket or a file.

use galfenol_bus::telemetry::{
    Counters, HISTOGRAMS, LearningSummary, StatusFlags, StatusSnapshot, TraceFlags, TraceSample, unfixed, unpack_events,
};
use schemars::JsonSchema;
use serde::Serialize;

/// Per-tick signals, one message per tick.
pub const TRACE_TOPIC: &str = "/trace";
/// The run's counters and state, one message per status snapshot (10 Hz).
pub const STATUS_TOPIC: &str = "/status";
/// The real-time set-up in effect, one message per snapshot.
pub const RT_TOPIC: &str = "/rt";
/// Latency percentiles of each snapshot's interval.
pub const LATENCY_TOPIC: &str = "/latency";
/// The interval histograms themselves (MCAP recordings only).
pub const HISTOGRAMS_TOPIC: &str = "/histograms";

/// A JSON number that may be absent: NaN and infinities are `null` (JSON has no NaN).
fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

/// One tick, as `galfenol record` writes it to CSV (the same names and units), with its flags
/// also as booleans so a plot panel can draw them.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct TraceMessage {
    pub run_id: u32,
    /// The tick k of the run.
    pub k: u64,
    /// k·T, s.
    pub t_s: f64,
    /// x_d, m.
    pub x_d_m: Option<f64>,
    /// y_meas, m.
    pub y_meas_m: Option<f64>,
    /// x_d − y_meas, m.
    pub error_m: Option<f64>,
    /// Noise-free y, m (null when the I/O process does not know it).
    pub y_true_m: Option<f64>,
    /// u_c, V.
    pub u_v: Option<f64>,
    /// d̂, N.
    pub d_hat_n: Option<f64>,
    /// ĥ, A.
    pub h_hat_a: Option<f64>,
    /// Î, A.
    pub i_hat_a: Option<f64>,
    /// The measured amplifier current, A (null when the samples carry none).
    pub i_meas_a: Option<f64>,
    /// Wake − release, ns.
    pub lateness_ns: u32,
    /// Wake → actuation sent, ns.
    pub compute_ns: u32,
    /// Release → actuation sent, ns.
    pub end_to_end_ns: u32,
    /// Previous actuation → this sample, ns.
    pub io_round_trip_ns: u32,
    /// The trace flag bits (`galfenol_bus::telemetry::TraceFlags`).
    pub flags: u32,
    pub stale_sample: bool,
    pub clamped: bool,
    pub overrun: bool,
    pub late: bool,
    pub fault: bool,
    /// Why the tick's sample was rejected ("" none).
    pub rejected: String,
    /// Why the daemon is in fault ("" none).
    pub fault_cause: String,
    /// The parameter generation the tick ran with.
    pub generation: u64,
}

impl TraceMessage {
    pub fn new(run_id: u32, period_ns: u32, s: &TraceSample) -> Self {
        let (rejected, fault) = unpack_events(s.events);
        let g = &s.signals;
        Self {
            run_id,
            k: s.sequence,
            t_s: s.sequence as f64 * period_ns as f64 * 1e-9,
            x_d_m: finite(g.reference_m),
            y_meas_m: finite(g.measured_m),
            error_m: finite(g.error_m()),
            y_true_m: finite(g.true_m),
            u_v: finite(g.command_v),
            d_hat_n: finite(g.disturbance_estimate_n),
            h_hat_a: finite(g.hysteresis_state_a),
            i_hat_a: finite(g.current_estimate_a),
            i_meas_a: finite(g.measured_current_a),
            lateness_ns: s.lateness_ns,
            compute_ns: s.compute_ns,
            end_to_end_ns: s.end_to_end_ns,
            io_round_trip_ns: s.io_round_trip_ns,
            flags: s.flags,
            stale_sample: s.flags & TraceFlags::STALE_SAMPLE != 0,
            clamped: s.flags & TraceFlags::CLAMPED != 0,
            overrun: s.flags & TraceFlags::OVERRUN != 0,
            late: s.flags & TraceFlags::LATE != 0,
            fault: s.flags & TraceFlags::FAULT != 0,
            rejected: rejected.map_or(String::new(), |r| r.name().to_owned()),
            fault_cause: fault.map_or(String::new(), |f| f.name().to_owned()),
            generation: s.generation,
        }
    }
}

/// Learning control's state (DESIGN §9).
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct LearningMessage {
    /// "none", "waiting", "learning", "converged", "frozen (divergence)", "frozen (bound)".
    pub phase: String,
    pub period_ticks: u32,
    pub iteration: u64,
    pub periods: u64,
    pub last_rms_error_m: Option<f64>,
    pub last_max_error_m: Option<f64>,
    pub correction_max_m: Option<f64>,
    pub resets: u64,
    pub late_updates: u64,
    pub skipped_periods: u64,
}

impl LearningMessage {
    fn new(l: &LearningSummary) -> Self {
        let phase = galfenol_control::learning::LearningPhase::from_code(l.phase).map_or("none", |p| p.name());
        Self {
            phase: phase.to_owned(),
            period_ticks: l.period_ticks,
            iteration: l.iteration,
            periods: l.periods,
            last_rms_error_m: finite(l.last_rms_error_m),
            last_max_error_m: finite(l.last_max_error_m),
            correction_max_m: finite(l.correction_max_m),
            resets: l.resets,
            late_updates: l.late_updates,
            skipped_periods: l.skipped_periods,
        }
    }
}

/// The run's counters, as the run report and `runs.csv` have them.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct CountersMessage {
    pub ticks: u64,
    pub on_time: u64,
    pub late: u64,
    pub overruns: u64,
    pub skipped: u64,
    pub stale_samples: u64,
    pub discarded_samples: u64,
    pub duplicate_samples: u64,
    pub rejected_non_finite: u64,
    pub rejected_out_of_range: u64,
    pub rejected_time_not_advancing: u64,
    pub rejected_sequence_ahead: u64,
    pub faults: u64,
    pub faults_io_lost: u64,
    pub faults_bad_samples: u64,
    pub faults_following_error: u64,
    pub faults_clamped: u64,
    pub fault_ticks: u64,
    pub recoveries: u64,
    pub clamped: u64,
    pub records_dropped: u64,
    pub loans: u64,
    pub notifications: u64,
    pub parameter_generation: u64,
    pub parameter_changes: u64,
    /// Ticks the I/O side played a predicted command over (the controller was late, DESIGN §13).
    pub io_predicted_ticks: u64,
    /// Ticks the I/O side held an older command over (nothing came for the tick).
    pub io_held_ticks: u64,
}

impl CountersMessage {
    fn new(c: &Counters) -> Self {
        Self {
            ticks: c.ticks,
            on_time: c.on_time,
            late: c.late,
            overruns: c.overruns,
            skipped: c.skipped,
            stale_samples: c.stale_samples,
            discarded_samples: c.discarded_samples,
            duplicate_samples: c.duplicate_samples,
            rejected_non_finite: c.rejected[0],
            rejected_out_of_range: c.rejected[1],
            rejected_time_not_advancing: c.rejected[2],
            rejected_sequence_ahead: c.rejected[3],
            faults: c.faults,
            faults_io_lost: c.faults_io_lost,
            faults_bad_samples: c.faults_bad_samples,
            faults_following_error: c.faults_following_error,
            faults_clamped: c.faults_clamped,
            fault_ticks: c.fault_ticks,
            recoveries: c.recoveries,
            clamped: c.clamped,
            records_dropped: c.records_dropped,
            loans: c.loans,
            notifications: c.notifications,
            parameter_generation: c.parameter_generation,
            parameter_changes: c.parameter_changes,
            io_predicted_ticks: c.io_predicted_ticks,
            io_held_ticks: c.io_held_ticks,
        }
    }
}

/// One status snapshot: the run, its counters, the interval's error, faults and learning.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct StatusMessage {
    pub snapshot_sequence: u64,
    pub run_id: u32,
    pub running: bool,
    pub fault: bool,
    /// In fault, waiting for `galfenol clear-fault`.
    pub awaiting_clear: bool,
    /// Why the daemon is in fault ("" none).
    pub fault_cause: String,
    pub scenario: String,
    pub controller: String,
    pub family: String,
    pub counters: CountersMessage,
    /// Over the snapshot's interval: ticks, max |x_d − y_meas| and its rms, m.
    pub interval_ticks: u64,
    pub interval_max_abs_error_m: Option<f64>,
    pub interval_rms_error_m: Option<f64>,
    /// The last accepted parameter set ("" none).
    pub last_change: String,
    pub learning: LearningMessage,
}

impl StatusMessage {
    pub fn new(s: &StatusSnapshot) -> Self {
        let cause = if s.flags & StatusFlags::FAULT != 0 {
            galfenol_bus::telemetry::FaultCause::from_code(s.fault_cause as u8).map_or("unknown", |c| c.name())
        } else {
            ""
        };
        Self {
            snapshot_sequence: s.snapshot_sequence,
            run_id: s.run_id,
            running: s.flags & StatusFlags::RUNNING != 0,
            fault: s.flags & StatusFlags::FAULT != 0,
            awaiting_clear: s.flags & StatusFlags::AWAITING_CLEAR != 0,
            fault_cause: cause.to_owned(),
            scenario: unfixed(&s.scenario),
            controller: unfixed(&s.controller),
            family: unfixed(&s.family),
            counters: CountersMessage::new(&s.counters),
            interval_ticks: s.interval_ticks,
            interval_max_abs_error_m: finite(s.interval_max_abs_error_m),
            interval_rms_error_m: finite(s.interval_rms_error_m),
            last_change: unfixed(&s.last_change),
            learning: LearningMessage::new(&s.learning),
        }
    }
}

/// The real-time set-up in effect (what `galfenol doctor` checks, as the daemon got it).
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct RtMessage {
    /// SCHED_FIFO priority of the loop (0: the normal scheduler).
    pub priority: u32,
    /// CPU of the loop (−1: not pinned).
    pub cpu: i32,
    /// Real-time set-up incomplete.
    pub degraded: bool,
    pub preempt_rt: bool,
    pub sched_fifo: bool,
    pub memory_locked: bool,
    /// Simulated time (lockstep), not the wall clock.
    pub lockstep: bool,
}

impl RtMessage {
    pub fn new(s: &StatusSnapshot) -> Self {
        Self {
            priority: s.priority,
            cpu: s.cpu,
            degraded: s.flags & StatusFlags::DEGRADED != 0,
            preempt_rt: s.flags & StatusFlags::PREEMPT_RT != 0,
            sched_fifo: s.flags & StatusFlags::SCHED_FIFO != 0,
            memory_locked: s.flags & StatusFlags::MEMORY_LOCKED != 0,
            lockstep: s.flags & StatusFlags::LOCKSTEP != 0,
        }
    }
}

/// Percentiles of one interval histogram, ns (null for an empty interval): the JSON form of
/// [`galfenol_bus::histogram::Percentiles`], with the interval's truncation.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct Percentiles {
    pub count: u64,
    pub p50_ns: Option<u64>,
    pub p90_ns: Option<u64>,
    pub p99_ns: Option<u64>,
    pub p99_9_ns: Option<u64>,
    pub max_ns: Option<u64>,
    /// The histogram did not fit the snapshot and was left out.
    pub truncated: bool,
}

/// The latency percentiles of one snapshot's interval.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct LatencyMessage {
    pub snapshot_sequence: u64,
    pub interval_ns: u64,
    pub wake_lateness: Percentiles,
    pub compute: Percentiles,
    pub end_to_end: Percentiles,
    pub io_round_trip: Percentiles,
}

fn percentiles(h: Option<&hdrhistogram::Histogram<u64>>, truncated: bool) -> Percentiles {
    match h.filter(|h| !h.is_empty()) {
        None => Percentiles { count: 0, p50_ns: None, p90_ns: None, p99_ns: None, p99_9_ns: None, max_ns: None, truncated },
        Some(h) => {
            let p = galfenol_bus::histogram::Percentiles::of(h);
            Percentiles {
                count: p.count,
                p50_ns: Some(p.p50),
                p90_ns: Some(p.p90),
                p99_ns: Some(p.p99),
                p99_9_ns: Some(p.p999),
                max_ns: Some(p.max),
                truncated,
            }
        }
    }
}

/// One interval histogram: exactly (the HdrHistogram V2 + deflate encoding, base64, as an .hlog
/// line holds it) and for plotting (counts per power-of-two bucket).
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct HistogramEntry {
    /// "wake_lateness", "compute", "end_to_end" or "io_round_trip".
    pub name: String,
    pub count: u64,
    /// The encoded histogram, base64 ("" empty or truncated).
    pub hdr_v2_deflate_base64: String,
    /// Upper bounds of the buckets, ns: 1 µs, 2 µs, 4 µs, … up to the largest value.
    pub bucket_upper_ns: Vec<u64>,
    /// Values in each bucket (above the previous bound, up to this one).
    pub bucket_counts: Vec<u64>,
    pub truncated: bool,
}

/// The interval histograms of one snapshot.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct HistogramsMessage {
    pub snapshot_sequence: u64,
    /// The interval's start (Unix time, ms) and length (ns).
    pub interval_start_unix_ms: u64,
    pub interval_ns: u64,
    pub histograms: Vec<HistogramEntry>,
}

/// The decoded histograms of a snapshot, in [`HISTOGRAMS`] order.
fn decoded(s: &StatusSnapshot) -> Vec<Option<hdrhistogram::Histogram<u64>>> {
    s.histograms.iter().map(galfenol_bus::histogram::decode).collect()
}

impl LatencyMessage {
    pub fn new(s: &StatusSnapshot) -> Self {
        let h = decoded(s);
        let p = |i: usize| percentiles(h[i].as_ref(), s.histograms[i].truncated != 0);
        Self {
            snapshot_sequence: s.snapshot_sequence,
            interval_ns: s.interval_ns,
            wake_lateness: p(0),
            compute: p(1),
            end_to_end: p(2),
            io_round_trip: p(3),
        }
    }
}

impl HistogramsMessage {
    pub fn new(s: &StatusSnapshot) -> Self {
        use base64::Engine;
        let h = decoded(s);
        let histograms = HISTOGRAMS
            .iter()
            .enumerate()
            .map(|(i, name)| {
                let e = &s.histograms[i];
                let (mut upper, mut counts) = (Vec::new(), Vec::new());
                if let Some(h) = h[i].as_ref().filter(|h| !h.is_empty()) {
                    for v in h.iter_log(1000, 2.0) {
                        upper.push(v.value_iterated_to());
                        counts.push(v.count_since_last_iteration());
                    }
                }
                let bytes = e.bytes.get(..e.len as usize).unwrap_or(&[]);
                HistogramEntry {
                    name: (*name).to_owned(),
                    count: h[i].as_ref().map_or(0, |h| h.len()),
                    hdr_v2_deflate_base64: if h[i].is_some() {
                        base64::engine::general_purpose::STANDARD.encode(bytes)
                    } else {
                        String::new()
                    },
                    bucket_upper_ns: upper,
                    bucket_counts: counts,
                    truncated: e.truncated != 0,
                }
            })
            .collect();
        Self {
            snapshot_sequence: s.snapshot_sequence,
            interval_start_unix_ms: s.interval_start_unix_ms,
            interval_ns: s.interval_ns,
            histograms,
        }
    }
}

/// A channel as a viewer is told about it.
#[derive(Debug, Clone)]
pub struct ChannelSpec {
    pub topic: &'static str,
    /// The schema's name (`galfenol.Trace`, …).
    pub schema_name: &'static str,
    /// The JSON schema (encoding `jsonschema`); messages are encoded `json`.
    pub schema: String,
}

fn spec<T: JsonSchema>(topic: &'static str, schema_name: &'static str) -> ChannelSpec {
    let schema = schemars::schema_for!(T);
    ChannelSpec { topic, schema_name, schema: serde_json::to_string(&schema).expect("a derived schema serializes") }
}

/// The channels of a live view (`histograms` false) or a recording (true), in a fixed order.
pub fn channels(histograms: bool) -> Vec<ChannelSpec> {
    let mut v = vec![
        spec::<TraceMessage>(TRACE_TOPIC, "galfenol.Trace"),
        spec::<StatusMessage>(STATUS_TOPIC, "galfenol.Status"),
        spec::<RtMessage>(RT_TOPIC, "galfenol.Rt"),
        spec::<LatencyMessage>(LATENCY_TOPIC, "galfenol.Latency"),
    ];
    if histograms {
        v.push(spec::<HistogramsMessage>(HISTOGRAMS_TOPIC, "galfenol.Histograms"));
    }
    v
}

/// Log times for the ticks of the runs a viewer sees, ns since the Unix epoch: k·T after the run's
/// anchor, so ticks are exactly one period apart whatever the delivery did. A run is anchored when
/// its first tick arrives (at the arrival time, less the ticks before it) and never before the
/// previous run's last tick, so log times only grow (a lockstep run, faster than the wall
/// clock, pushes the next run's anchor later).
#[derive(Debug, Clone, Default)]
pub struct TickClock {
    run: Option<(u32, u64)>,
    last_ns: u64,
}

impl TickClock {
    /// The log time of tick `k` of run `run_id` at period `period_ns`, seen at `now_unix_ns`.
    pub fn log_time_ns(&mut self, run_id: u32, k: u64, period_ns: u32, now_unix_ns: u64) -> u64 {
        let offset = k.saturating_mul(u64::from(period_ns));
        let anchor = match self.run {
            Some((run, anchor)) if run == run_id => anchor,
            _ => {
                let floor = if self.run.is_some() { self.last_ns.saturating_add(u64::from(period_ns)).saturating_sub(offset) } else { 0 };
                let anchor = now_unix_ns.saturating_sub(offset).max(floor);
                self.run = Some((run_id, anchor));
                anchor
            }
        };
        let t = anchor.saturating_add(offset);
        self.last_ns = self.last_ns.max(t);
        t
    }
}

/// The log time of a snapshot: the end of its interval, ns since the Unix epoch.
pub fn status_log_time_ns(s: &StatusSnapshot) -> u64 {
    s.interval_start_unix_ms.saturating_mul(1_000_000).saturating_add(s.interval_ns)
}

/// The wall clock, ns since the Unix epoch.
pub fn now_unix_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// `value` as JSON bytes into `buf` (cleared first; reused, so steady-state encoding does not
/// allocate once it has grown).
pub fn encode<T: Serialize>(value: &T, buf: &mut Vec<u8>) {
    buf.clear();
    serde_json::to_writer(&mut *buf, value).expect("our message types serialize to JSON");
}

#[cfg(test)]
mod tests {
    use super::*;
    use galfenol_bus::telemetry::{FaultCause, RejectReason, pack_events};

    fn sample() -> TraceSample {
        let mut s = TraceSample { sequence: 20, lateness_ns: 7, flags: TraceFlags::CLAMPED | TraceFlags::FAULT, ..Default::default() };
        s.events = pack_events(Some(RejectReason::OutOfRange), Some(FaultCause::BadSamples));
        s.signals.reference_m = 1e-6;
        s.signals.measured_m = 0.25e-6;
        s.signals.true_m = f64::NAN;
        s.signals.measured_current_a = f64::INFINITY;
        s
    }

    #[test]
    fn a_tick_becomes_the_csv_rows_values_with_nan_as_null() {
        let m = TraceMessage::new(3, 100_000, &sample());
        assert_eq!((m.run_id, m.k), (3, 20));
        assert!((m.t_s - 0.002).abs() < 1e-15);
        assert_eq!(m.error_m, Some(1e-6 - 0.25e-6));
        assert!(m.clamped && m.fault && !m.overrun && !m.late);
        assert_eq!((m.rejected.as_str(), m.fault_cause.as_str()), ("displacement out of range", "bad samples in a row"));
        let mut buf = Vec::new();
        encode(&m, &mut buf);
        let v: serde_json::Value = serde_json::from_slice(&buf).unwrap();
        assert!(v["y_true_m"].is_null() && v["i_meas_a"].is_null(), "NaN and inf are null: {v}");
        assert_eq!(v["x_d_m"].as_f64(), Some(1e-6), "floats round-trip exactly");
    }

    #[test]
    fn every_schema_names_every_field_its_messages_have() {
        let m = serde_json::to_value(TraceMessage::new(1, 100_000, &sample())).unwrap();
        let trace = &channels(true)[0];
        assert_eq!(trace.topic, TRACE_TOPIC);
        let schema: serde_json::Value = serde_json::from_str(&trace.schema).unwrap();
        let props = schema["properties"].as_object().unwrap();
        for key in m.as_object().unwrap().keys() {
            assert!(props.contains_key(key), "{key} missing from the schema");
        }
        assert_eq!(channels(false).len() + 1, channels(true).len());
    }

    #[test]
    fn ticks_are_one_period_apart_and_runs_never_go_back_in_time() {
        let mut c = TickClock::default();
        let t0 = c.log_time_ns(1, 0, 100_000, 1_000_000_000);
        assert_eq!(t0, 1_000_000_000);
        // Delivered late and in bursts: still k·T.
        assert_eq!(c.log_time_ns(1, 10, 100_000, 5_000_000_000), t0 + 1_000_000);
        // A lockstep run that ran ahead of the wall clock: the next run starts after its end.
        let end = c.log_time_ns(1, 100_000, 100_000, 1_000_000_001);
        let next = c.log_time_ns(2, 0, 100_000, 1_000_000_002);
        assert!(next > end, "{next} after {end}");
        // A run first seen mid-way is anchored so its tick k lands at the arrival time.
        let mut c = TickClock::default();
        assert_eq!(c.log_time_ns(5, 30, 100_000, 9_000_000), 9_000_000);
        assert_eq!(c.log_time_ns(5, 0, 100_000, 9_000_000), 6_000_000);
    }

    #[test]
    fn a_snapshots_latency_and_histograms_are_decoded() {
        let mut h = galfenol_bus::histogram::latency_histogram();
        for v in [1_500u64, 2_500, 3_000, 900_000] {
            h.record(v).unwrap();
        }
        // SAFETY: a plain-old-data message type (integers, floats, byte arrays): all zeros is valid.
        let mut s: Box<StatusSnapshot> = Box::new(unsafe { std::mem::zeroed() });
        s.histograms[0] = galfenol_bus::histogram::encode(&h);
        s.snapshot_sequence = 4;
        let l = LatencyMessage::new(&s);
        assert_eq!(l.wake_lateness.count, 4);
        assert_eq!(l.wake_lateness.max_ns, Some(h.max()));
        assert_eq!(l.compute.count, 0);
        assert_eq!(l.compute.p99_ns, None);
        let hm = HistogramsMessage::new(&s);
        assert_eq!(hm.histograms.len(), 4);
        assert_eq!(hm.histograms[0].bucket_counts.iter().sum::<u64>(), 4);
        assert!(!hm.histograms[0].hdr_v2_deflate_base64.is_empty());
        assert!(hm.histograms[1].hdr_v2_deflate_base64.is_empty());
        let st = StatusMessage::new(&s);
        assert_eq!(st.learning.phase, "none");
        assert_eq!(st.fault_cause, "");
    }
}

#[cfg(test)]
mod layout_tests {
    use super::*;

    /// Does `path` (`a.b.c`) name a property of `schema` (a derived JSON schema with `$defs`)?
    fn has_path(schema: &serde_json::Value, root: &serde_json::Value, path: &[&str]) -> bool {
        let Some((first, rest)) = path.split_first() else { return true };
        let resolved = match schema.get("$ref").and_then(|r| r.as_str()) {
            Some(r) => &root["$defs"][r.trim_start_matches("#/$defs/")],
            None => schema,
        };
        match resolved["properties"].get(*first) {
            Some(p) => has_path(p, root, rest),
            None => false,
        }
    }

    #[test]
    fn the_status_channel_carries_the_io_sides_held_and_predicted_ticks_with_their_schema() {
        // SAFETY: a plain-old-data message type (integers, floats, byte arrays): all zeros is valid.
        let mut s: Box<StatusSnapshot> = Box::new(unsafe { std::mem::zeroed() });
        s.counters.skipped = 30;
        s.counters.io_predicted_ticks = 29;
        s.counters.io_held_ticks = 1;
        let m = serde_json::to_value(StatusMessage::new(&s)).unwrap();
        let c = &m["counters"];
        assert_eq!(
            (c["skipped"].as_u64(), c["io_predicted_ticks"].as_u64(), c["io_held_ticks"].as_u64()),
            (Some(30), Some(29), Some(1)),
            "{c}"
        );
        let spec = channels(false).into_iter().find(|s| s.topic == STATUS_TOPIC).unwrap();
        let schema: serde_json::Value = serde_json::from_str(&spec.schema).unwrap();
        for key in m.as_object().unwrap().keys() {
            assert!(has_path(&schema, &schema, &[key]), "{key} missing from the status schema");
        }
        for key in c.as_object().unwrap().keys() {
            assert!(has_path(&schema, &schema, &["counters", key]), "counters.{key} missing from the status schema");
        }
    }

    #[test]
    fn the_shipped_foxglove_layout_plots_fields_that_exist() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/foxglove-layout.json");
        let layout: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        let specs = channels(false);
        let mut checked = 0;
        for (id, panel) in layout["configById"].as_object().unwrap() {
            let paths: Vec<&str> = match panel["paths"].as_array() {
                Some(p) => p.iter().map(|p| p["value"].as_str().unwrap()).collect(),
                None => panel["topicPath"].as_str().into_iter().collect(),
            };
            for p in paths {
                let (topic, field) = p.split_once('.').map_or((p, ""), |(t, f)| (t, f));
                let spec = specs.iter().find(|s| s.topic == topic).unwrap_or_else(|| panic!("{id}: no channel {topic}"));
                let schema: serde_json::Value = serde_json::from_str(&spec.schema).unwrap();
                let fields: Vec<&str> = if field.is_empty() { vec![] } else { field.split('.').collect() };
                assert!(has_path(&schema, &schema, &fields), "{id}: {p} is not a field of {topic}");
                checked += 1;
            }
        }
        assert!(checked >= 15, "{checked} paths");
    }
}
