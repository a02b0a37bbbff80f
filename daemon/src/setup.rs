//! The daemon's real-time set-up, step by step, each step logged with its outcome, and the
//! refuse-or-degrade decision (`daemon.require_rt`).
//!
//! Runs on the thread that becomes the loop thread, after the helper threads exist (they would
//! inherit the policy and the CPU mask otherwise).

use galfenol_rt::{setup, system};
use galfenol_settings::DaemonConfig;
use std::fs::File;

/// What is in effect after set-up.
#[derive(Debug)]
pub struct RtStatus {
    pub fifo_priority: Option<u8>,
    pub cpu: Option<usize>,
    pub memory_locked: bool,
    pub preempt_rt: bool,
    /// Held open for the lifetime of the process.
    pub dma_latency: Option<File>,
    /// Why it is degraded, one line per failed step (empty: fully real-time).
    pub problems: Vec<String>,
}

impl RtStatus {
    pub fn degraded(&self) -> bool {
        !self.problems.is_empty()
    }

    /// The real-time bits of the status snapshots' [`StatusFlags`](galfenol_bus::telemetry::StatusFlags).
    pub fn status_flags(&self, lockstep: bool) -> u32 {
        use galfenol_bus::telemetry::StatusFlags;
        let bit = |on: bool, flag: u32| if on { flag } else { 0 };
        bit(self.degraded(), StatusFlags::DEGRADED)
            | bit(self.preempt_rt, StatusFlags::PREEMPT_RT)
            | bit(self.fifo_priority.is_some(), StatusFlags::SCHED_FIFO)
            | bit(self.memory_locked, StatusFlags::MEMORY_LOCKED)
            | bit(lockstep, StatusFlags::LOCKSTEP)
    }

    /// One line for logs and run summaries.
    pub fn summary(&self) -> String {
        let fifo = self.fifo_priority.map_or("normal scheduler".into(), |p| format!("SCHED_FIFO {p}"));
        let cpu = self.cpu.map_or("any CPU".into(), |c| format!("CPU {c}"));
        format!(
            "{}{fifo} on {cpu}, memory {}, cpu_dma_latency {}, kernel {}",
            if self.degraded() { "DEGRADED: " } else { "" },
            if self.memory_locked { "locked" } else { "NOT locked" },
            if self.dma_latency.is_some() { "held at 0 µs" } else { "not held" },
            if self.preempt_rt { "PREEMPT_RT" } else { "not PREEMPT_RT (latency maxima will be high)" }
        )
    }
}

/// Set up real time on the calling thread. With `skip` (the `--no-rt` flag) nothing is touched.
pub fn setup_realtime(cfg: &DaemonConfig, skip: bool) -> RtStatus {
    let mut status = RtStatus {
        fifo_priority: None,
        cpu: None,
        memory_locked: false,
        preempt_rt: system::kernel_is_preempt_rt(),
        dma_latency: None,
        problems: Vec::new(),
    };
    tracing::info!(step = "kernel", "{} ({})", if status.preempt_rt { "PREEMPT_RT" } else { "not PREEMPT_RT" }, system::kernel_version());
    if skip {
        status.problems.push("real-time set-up skipped (--no-rt)".into());
        tracing::warn!(step = "real-time set-up", "skipped (--no-rt): normal scheduler, memory not locked");
        return status;
    }
    let mut outcome = |step: &str, r: Result<String, setup::RtError>| match r {
        Ok(detail) => {
            tracing::info!(step, "{detail}");
            true
        }
        Err(e) => {
            tracing::warn!(step, "{e}");
            status.problems.push(e.to_string());
            false
        }
    };
    // 1. Lock memory first: everything allocated from here on is resident.
    status.memory_locked = outcome("mlockall", setup::lock_memory());
    // 2. Keep the CPU out of deep idle states (wake-up latency).
    if cfg.cpu_dma_latency {
        match setup::hold_cpu_dma_latency() {
            Ok((file, detail)) => {
                outcome("cpu_dma_latency", Ok(detail));
                status.dma_latency = Some(file);
            }
            Err(e) => {
                outcome("cpu_dma_latency", Err(e));
            }
        }
    }
    // 3. Pin, then 4. raise: the helper threads already exist and keep the default policy.
    if outcome("CPU affinity", setup::pin_current_thread(cfg.cpu)) {
        status.cpu = Some(cfg.cpu);
    }
    if outcome("SCHED_FIFO", setup::set_fifo(cfg.priority)) {
        status.fifo_priority = Some(cfg.priority);
    }
    status
}
