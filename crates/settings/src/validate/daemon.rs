//! `[daemon]`: the real-time daemon `galfenold`: its timing mode, CPUs and priority, overrun and
//! recovery policies, fault thresholds, and how it waits for samples.
//!
//! Checks what the file alone can tell; whether its CPUs exist on this machine is a machine check
//! ([`crate::load_with`]).

use super::MAX_CPUS;
use super::checker::Checker;
use super::config::{DaemonConfig, OverrunPolicy, RecoveryPolicy, TimingMode, wait_options};
use crate::location::KeyPath;
use crate::raw::RawDaemon;

pub(super) fn check(c: &mut Checker, key: &KeyPath, rd: &RawDaemon) -> DaemonConfig {
    let mode = c.choice(key.key("mode"), "mode", &rd.mode, &TimingMode::CHOICES);
    let overrun_policy = c.choice(
        key.key("overrun_policy"),
        "policy",
        &rd.overrun_policy,
        &[("skip", OverrunPolicy::Skip), ("catch_up", OverrunPolicy::CatchUp)],
    );
    // The daemon has no clock to wait on: only the I/O process may be clocked.
    let sample_wait = c.choice(key.key("sample_wait"), "wait mode", &rd.sample_wait, &wait_options()[..2]);
    placement(c, key, rd);
    fault_thresholds(c, key, rd);
    let on_recovery =
        c.choice(key.key("on_recovery"), "policy", &rd.on_recovery, &[("resume", RecoveryPolicy::Resume), ("hold", RecoveryPolicy::Hold)]);
    if rd.recovery_ticks == 0 {
        c.fail(key.key("recovery_ticks"), "must be at least 1");
    }
    if !(rd.resume_ramp_ms.is_finite() && (0.0..=60_000.0).contains(&rd.resume_ramp_ms)) {
        c.fail(key.key("resume_ramp_ms"), format!("must be 0 to 60000 ms, got {}", rd.resume_ramp_ms));
    }
    if rd.sample_timeout_ms == 0 {
        c.fail(key.key("sample_timeout_ms"), "must be at least 1 ms");
    }
    DaemonConfig {
        mode,
        cpu: rd.cpu,
        helper_cpus: rd.helper_cpus.clone(),
        priority: rd.priority,
        require_rt: rd.require_rt,
        overrun_policy,
        max_consecutive_misses: rd.max_consecutive_misses,
        max_consecutive_bad_samples: rd.max_consecutive_bad_samples,
        max_abs_displacement_m: rd.max_abs_displacement_um * 1e-6,
        max_tracking_error_m: rd.max_tracking_error_um * 1e-6,
        max_clamped_ticks: rd.max_clamped_ticks,
        watch_io_pid: rd.watch_io_pid,
        on_recovery,
        recovery_ticks: rd.recovery_ticks,
        resume_ramp_ns: (rd.resume_ramp_ms * 1e6).round() as u64,
        start_delay_ns: rd.start_delay_ms as u64 * 1_000_000,
        sample_wait,
        sample_timeout_ns: rd.sample_timeout_ms as u64 * 1_000_000,
        cpu_dma_latency: rd.cpu_dma_latency,
        yield_to_io: rd.yield_to_io,
        parameter_file: parameter_file(c, key, rd),
    }
}

/// `parameter_file`: a file name, not empty, not a directory path.
fn parameter_file(c: &mut Checker, key: &KeyPath, rd: &RawDaemon) -> Option<std::path::PathBuf> {
    let text = rd.parameter_file.as_deref()?;
    if text.trim().is_empty() || text.ends_with('/') {
        c.fail(key.key("parameter_file"), format!("must name a file, got \"{text}\""));
        return None;
    }
    Some(std::path::PathBuf::from(text))
}

/// The loop's SCHED_FIFO priority and CPU, and at least one helper CPU, all in range.
fn placement(c: &mut Checker, key: &KeyPath, rd: &RawDaemon) {
    if !(1..=99).contains(&rd.priority) {
        c.fail(key.key("priority"), format!("SCHED_FIFO priority must be 1 to 99, got {}", rd.priority));
    }
    if rd.cpu >= MAX_CPUS {
        c.fail(key.key("cpu"), format!("CPU {} is beyond the {MAX_CPUS} supported", rd.cpu));
    }
    if rd.helper_cpus.is_empty() {
        c.fail(key.key("helper_cpus"), "needs at least one CPU for the helper threads");
    }
    for (i, &cpu) in rd.helper_cpus.iter().enumerate() {
        if cpu >= MAX_CPUS {
            c.fail(key.key("helper_cpus").index(i), format!("CPU {cpu} is beyond the {MAX_CPUS} supported"));
        }
    }
}

/// When samples are bad: missed and rejected samples in a row before a fault (at least 1 each),
/// the largest |displacement| a sample may report before it is rejected (> 0 µm), and the control
/// faults: the largest following error (> 0 µm) and the clamped commands in a row (at least 1).
fn fault_thresholds(c: &mut Checker, key: &KeyPath, rd: &RawDaemon) {
    if rd.max_consecutive_misses == 0 {
        c.fail(key.key("max_consecutive_misses"), "must be at least 1");
    }
    if rd.max_consecutive_bad_samples == 0 {
        c.fail(key.key("max_consecutive_bad_samples"), "must be at least 1");
    }
    if !(rd.max_abs_displacement_um.is_finite() && rd.max_abs_displacement_um > 0.0) {
        c.fail(key.key("max_abs_displacement_um"), format!("must be a positive number of µm, got {}", rd.max_abs_displacement_um));
    }
    if !(rd.max_tracking_error_um.is_finite() && rd.max_tracking_error_um > 0.0) {
        c.fail(key.key("max_tracking_error_um"), format!("must be a positive number of µm, got {}", rd.max_tracking_error_um));
    }
    if rd.max_clamped_ticks == 0 {
        c.fail(key.key("max_clamped_ticks"), "must be at least 1");
    }
}
