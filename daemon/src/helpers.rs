//! Helper threads: every non-real-time thread of the daemon (telemetry, supervisor, I/O watcher)
//! is spawned here, with an explicit stack size, on the helper CPUs, on the normal scheduler at
//! a chosen nice value (the telemetry thread at the lowest SCHED_FIFO priority), so that none
//! inherits the loop's policy or CPU.
//!
//! Spawning happens before the loop thread is pinned and raised; never from the loop.

use std::thread::JoinHandle;

/// Stack of the telemetry thread: CSV formatting, hdrhistogram's deflate encoder and tracing's
/// formatting. Measured use: 208 KiB touched (docs/architecture.md, "Memory": smaps of a run without mlockall).
pub const TELEMETRY_STACK_BYTES: usize = 512 * 1024;
/// Stack of the tuning thread: TOML parsing and the configuration's whole validation per request
/// (its measured use is not above the telemetry thread's; the same size).
pub const TUNING_STACK_BYTES: usize = 512 * 1024;
/// Stack of the small helpers (supervisor, I/O watcher): a loop around one syscall and a log
/// line. Measured use: 4 KiB touched.
pub const SMALL_STACK_BYTES: usize = 128 * 1024;

/// SCHED_FIFO priority of the telemetry thread on the helper CPUs: the lowest real-time
/// priority, far below the loop (and the simulator), but above every normal task, so that batch
/// load on the helper CPUs (the load test's `sched` profile: hackbench) cannot starve it while the
/// loop fills its queue. It sleeps whenever the queue is empty.
pub const TELEMETRY_FIFO_PRIORITY: u8 = 1;

/// Where and how a helper runs.
#[derive(Debug, Clone)]
pub struct HelperPlacement {
    /// CPUs to pin to (empty: not pinned, e.g. with `--no-rt`).
    pub cpus: Vec<usize>,
    /// Nice value on the normal scheduler (None: leave it); the fallback when `fifo` fails.
    pub nice: Option<i32>,
    /// SCHED_FIFO at this priority instead of the normal scheduler (None: normal).
    pub fifo: Option<u8>,
}

/// Spawn helper `name` with `stack_bytes` of stack, placed as `placement` says, running `f`.
/// A placement step that fails is logged (the helper still runs: it is not real-time).
pub fn spawn_helper<T: Send + 'static>(
    name: &str,
    placement: &HelperPlacement,
    stack_bytes: usize,
    f: impl FnOnce() -> T + Send + 'static,
) -> std::io::Result<JoinHandle<T>> {
    let placement = placement.clone();
    let thread = name.to_owned();
    std::thread::Builder::new().name(name.to_owned()).stack_size(stack_bytes).spawn(move || {
        if !placement.cpus.is_empty()
            && let Err(e) = galfenol_rt::setup::pin_current_thread_to_set(&placement.cpus)
        {
            tracing::warn!(thread, step = "helper CPU affinity", "{e}");
        }
        // Its own FIFO priority first, if it has one (no moment on the normal scheduler, where
        // load could starve it before it gets there).
        let fifo = placement.fifo.map(galfenol_rt::setup::set_fifo);
        // Started by systemd with CPUSchedulingPolicy=fifo, a helper would inherit FIFO.
        if !matches!(fifo, Some(Ok(_)))
            && let Err(e) = galfenol_rt::setup::set_normal()
        {
            tracing::warn!(thread, step = "normal scheduler", "{e}");
        }
        if let Some(Err(e)) = &fifo {
            tracing::warn!(thread, step = "SCHED_FIFO", "{e}; on the normal scheduler instead");
        }
        if !matches!(fifo, Some(Ok(_)))
            && let Some(nice) = placement.nice
            && let Err(e) = galfenol_rt::setup::set_nice(nice)
        {
            tracing::warn!(thread, step = "nice", "{e}");
        }
        f()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn affinity() -> Vec<usize> {
        // SAFETY: a zeroed cpu_set_t is valid; sched_getaffinity fills it for this thread.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            assert_eq!(libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set), 0);
            (0..libc::CPU_SETSIZE as usize).filter(|&c| libc::CPU_ISSET(c, &set)).collect()
        }
    }

    #[test]
    fn a_helper_runs_named_pinned_and_normal() {
        let cpu = *affinity().first().unwrap();
        let placement = HelperPlacement { cpus: vec![cpu], nice: None, fifo: None };
        let (name, cpus, policy) = spawn_helper("test-helper", &placement, SMALL_STACK_BYTES, move || {
            // SAFETY: sched_getscheduler(0) asks about the calling thread.
            let policy = unsafe { libc::sched_getscheduler(0) };
            (std::thread::current().name().map(str::to_owned), affinity(), policy)
        })
        .unwrap()
        .join()
        .unwrap();
        assert_eq!(name.as_deref(), Some("test-helper"));
        assert_eq!(cpus, vec![cpu]);
        assert_eq!(policy, libc::SCHED_OTHER);
    }
}
