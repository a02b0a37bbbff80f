//! The real-time set-up steps, one function each, each failing with the cause and the fix:
//! mlockall, CPU affinity, SCHED_FIFO, /dev/cpu_dma_latency.
//!
//! Order matters and is the caller's: spawn helper threads *before* raising the loop thread's
//! policy and pinning it, because threads inherit both. Never panics.

use crate::system;
use std::fs::File;
use std::io::Write;
use thread_priority::{RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy};

/// Why a step failed, and what to change.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{step} failed: {cause}. Fix: {fix}")]
pub struct RtError {
    /// The step ("mlockall", "SCHED_FIFO", …).
    pub step: &'static str,
    /// What went wrong.
    pub cause: String,
    /// What to change.
    pub fix: String,
}

fn errno() -> i32 {
    std::io::Error::last_os_error().raw_os_error().unwrap_or(0)
}

/// Lock all current and future pages in RAM, so no page fault stalls the loop.
pub fn lock_memory() -> Result<String, RtError> {
    // SAFETY: mlockall has no memory-safety preconditions.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
        return Ok("all current and future pages locked".into());
    }
    let e = errno();
    let limit = system::memlock_limit_bytes().map_or("unlimited".into(), |b| format!("{} KiB", b / 1024));
    Err(RtError {
        step: "mlockall",
        cause: format!("{} (RLIMIT_MEMLOCK {limit}, CAP_IPC_LOCK {})", std::io::Error::from_raw_os_error(e), if system::has_capability(system::CAP_IPC_LOCK) { "present" } else { "absent" }),
        fix: "grant CAP_IPC_LOCK (systemd: AmbientCapabilities=CAP_IPC_LOCK) or raise the limit (LimitMEMLOCK=infinity, or 'memlock unlimited' in /etc/security/limits.conf)".into(),
    })
}

/// Blocks at least this large are mapped on their own and unmapped when freed.
pub const MMAP_THRESHOLD_BYTES: i32 = 128 * 1024;

/// One malloc arena for the whole process (glibc `M_ARENA_MAX` = 1), and a fixed mmap threshold
/// (`M_MMAP_THRESHOLD` = [`MMAP_THRESHOLD_BYTES`]). Call before any thread is spawned: with
/// `mlockall(MCL_FUTURE)`, every per-thread arena glibc would reserve (64 MiB of address space
/// each) would be locked too; and glibc's dynamic threshold would otherwise rise after the first
/// large block is freed, so that a helper thread's large transient buffer (a parameter set's
/// program under validation, up to 16 MiB) stayed in the locked heap for good instead of going
/// back to the system. The real-time loop allocates no such block.
pub fn single_malloc_arena() -> Result<String, RtError> {
    // SAFETY: mallopt takes two integers and changes allocator tuning only.
    let threshold = unsafe { libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) } == 1;
    // SAFETY: as above.
    if unsafe { libc::mallopt(libc::M_ARENA_MAX, 1) } == 1 && threshold {
        Ok(format!(
            "one malloc arena (M_ARENA_MAX = 1), blocks of {} KiB or more mapped and returned when freed",
            MMAP_THRESHOLD_BYTES / 1024
        ))
    } else {
        Err(RtError {
            step: "malloc arenas",
            cause: format!("mallopt(M_ARENA_MAX, 1) or mallopt(M_MMAP_THRESHOLD, {MMAP_THRESHOLD_BYTES}) refused"),
            fix: "none needed for correctness; locked memory will be larger".into(),
        })
    }
}

/// Touch `bytes` of the calling thread's stack now, so that with memory locked the loop's deepest
/// calls never fault a stack page in.
#[inline(never)]
pub fn prefault_stack(bytes: usize) -> String {
    const CHUNK: usize = 16 * 1024;
    fn touch(left: usize) {
        let mut page = [0u8; CHUNK];
        for i in (0..CHUNK).step_by(4096) {
            // Volatile: the compiler must not drop the writes (or the frame).
            // SAFETY: a write inside a local array.
            unsafe { std::ptr::write_volatile(page.as_mut_ptr().add(i), 1) };
        }
        std::hint::black_box(&mut page);
        if left > CHUNK {
            touch(left - CHUNK);
        }
    }
    touch(bytes);
    format!("{} KiB of the loop's stack pre-faulted", bytes / 1024)
}

/// Pin the calling thread to `cpu`.
pub fn pin_current_thread(cpu: usize) -> Result<String, RtError> {
    let cpus = system::available_cpus();
    if !cpus.contains(&cpu) {
        return Err(RtError {
            step: "CPU affinity",
            cause: format!("CPU {cpu} is not available to this process (available: {cpus:?})"),
            fix: "choose one of the available CPUs in the configuration (daemon.cpu / plant_sim.cpu), or widen the process's CPU set (systemd CPUAffinity=, taskset)".into(),
        });
    }
    if core_affinity::set_for_current(core_affinity::CoreId { id: cpu }) {
        Ok(format!("pinned to CPU {cpu}"))
    } else {
        Err(RtError {
            step: "CPU affinity",
            cause: format!("sched_setaffinity to CPU {cpu} refused"),
            fix: "check the process's cpuset (cgroup cpuset.cpus, systemd CPUAffinity=)".into(),
        })
    }
}

/// Pin the calling thread to a set of CPUs (for helper threads).
pub fn pin_current_thread_to_set(cpus: &[usize]) -> Result<String, RtError> {
    // SAFETY: a zeroed cpu_set_t is the empty set; CPU_SET and sched_setaffinity use it in bounds.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &c in cpus {
            libc::CPU_SET(c, &mut set);
        }
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0 {
            Ok(format!("helper threads on CPUs {cpus:?}"))
        } else {
            Err(RtError {
                step: "helper CPU affinity",
                cause: format!("sched_setaffinity({cpus:?}): {}", std::io::Error::last_os_error()),
                fix: "choose available CPUs in daemon.helper_cpus".into(),
            })
        }
    }
}

/// Set the calling thread's nice value (normal scheduler): −20 for a spinning simulator that
/// must not be preempted by helper threads, +19 for helpers that must yield to it.
pub fn set_nice(nice: i32) -> Result<String, RtError> {
    // SAFETY: gettid and setpriority on the calling thread.
    let rc = unsafe { libc::setpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t, nice) };
    if rc == 0 {
        Ok(format!("nice {nice}"))
    } else {
        Err(RtError {
            step: "nice",
            cause: format!("setpriority({nice}): {}", std::io::Error::last_os_error()),
            fix: "grant CAP_SYS_NICE for negative nice values (systemd: AmbientCapabilities=CAP_SYS_NICE)".into(),
        })
    }
}

/// Put the calling thread back on the normal scheduler (helper threads of a process that systemd
/// started with CPUSchedulingPolicy=fifo inherit FIFO and must not keep it).
pub fn set_normal() -> Result<String, RtError> {
    // sched_setscheduler directly: thread_priority maps its priority 0 to nice 19 for SCHED_OTHER,
    // which would leave a helper at the bottom of the normal scheduler (starved by any load until
    // it gets to set its own nice value). This keeps the nice value as it is.
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: sched_setscheduler on the calling thread (0) with a valid parameter.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) } == 0 {
        Ok("normal scheduler".to_owned())
    } else {
        Err(RtError {
            step: "normal scheduler",
            cause: std::io::Error::last_os_error().to_string(),
            fix: "none needed for correctness; the helper keeps the inherited policy".into(),
        })
    }
}

/// Timer slack of the calling thread, ns: normal-scheduler threads default to 50 µs, which would
/// make a precise sleep up to 50 µs late.
pub fn set_timer_slack_ns(ns: u64) -> Result<String, RtError> {
    // SAFETY: prctl(PR_SET_TIMERSLACK) with an integer argument.
    if unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, ns as libc::c_ulong, 0, 0, 0) } == 0 {
        Ok(format!("timer slack {ns} ns"))
    } else {
        Err(RtError { step: "timer slack", cause: std::io::Error::last_os_error().to_string(), fix: "none needed for correctness".into() })
    }
}

/// Switch the calling thread to SCHED_FIFO at `priority` (1..99).
pub fn set_fifo(priority: u8) -> Result<String, RtError> {
    let value = ThreadPriorityValue::try_from(priority).map_err(|e| RtError {
        step: "SCHED_FIFO",
        cause: format!("priority {priority}: {e}"),
        fix: "use a priority from 1 to 99".into(),
    })?;
    let policy = ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo);
    match thread_priority::set_thread_priority_and_policy(thread_priority::thread_native_id(), ThreadPriority::Crossplatform(value), policy)
    {
        Ok(()) => Ok(format!("SCHED_FIFO priority {priority}")),
        Err(thread_priority::Error::OS(code)) if code == libc::EPERM => Err(diagnose_eperm(priority)),
        Err(e) => Err(RtError {
            step: "SCHED_FIFO",
            cause: e.to_string(),
            fix: "check the priority range of SCHED_FIFO on this kernel (1..99)".into(),
        }),
    }
}

/// Why SCHED_FIFO was refused with EPERM: no privilege, or RT group scheduling with no runtime.
fn diagnose_eperm(priority: u8) -> RtError {
    let privileged =
        system::euid() == 0 || system::has_capability(system::CAP_SYS_NICE) || system::rtprio_limit().is_none_or(|l| l >= priority as u64);
    if !privileged {
        return RtError {
            step: "SCHED_FIFO",
            cause: format!("permission denied: not root, no CAP_SYS_NICE, RLIMIT_RTPRIO = {}", system::rtprio_limit().unwrap_or(0)),
            fix: format!(
                "grant CAP_SYS_NICE (systemd: AmbientCapabilities=CAP_SYS_NICE) or LimitRTPRIO={priority} (limits.conf: rtprio {priority})"
            ),
        };
    }
    if let Some((file, 0)) = system::cgroup_rt_runtime_us() {
        return RtError {
            step: "SCHED_FIFO",
            cause: format!("RT group scheduling: this process's cgroup grants no real-time runtime ({file} = 0)"),
            fix: format!(
                "give the cgroup RT runtime (echo 950000 > {file}, after its parents), run the service in the root cpu cgroup, or use a kernel without CONFIG_RT_GROUP_SCHED"
            ),
        };
    }
    RtError {
        step: "SCHED_FIFO",
        cause: "permission denied although the process looks privileged".into(),
        fix: "check for a container or security module refusing sched_setscheduler, and systemd RestrictRealtime=".into(),
    }
}

/// Open /dev/cpu_dma_latency and request 0 µs; the returned file must stay open for the request
/// to hold (closing it restores the default).
pub fn hold_cpu_dma_latency() -> Result<(File, String), RtError> {
    let fail = |cause: String| RtError {
        step: "cpu_dma_latency",
        cause,
        fix: "run with write access to /dev/cpu_dma_latency (root, or a udev rule), or set daemon.cpu_dma_latency = false".into(),
    };
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")
        .map_err(|e| fail(format!("cannot open /dev/cpu_dma_latency: {e}")))?;
    f.write_all(&0i32.to_ne_bytes()).map_err(|e| fail(format!("cannot write /dev/cpu_dma_latency: {e}")))?;
    Ok((f, "deep C-states disabled (0 µs) while running".into()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fifo_works_here_and_reports_it() {
        // This machine runs the suite as root, where SCHED_FIFO works (DESIGN §8); elsewhere the
        // error must carry a fix.
        let handle = std::thread::spawn(|| set_fifo(10));
        match handle.join().unwrap() {
            Ok(msg) => assert_eq!(msg, "SCHED_FIFO priority 10"),
            // CI runs as root, where SCHED_FIFO works: a failure there is a failure, not a skip.
            Err(e) => {
                assert!(std::env::var_os("CI").is_none() && crate::system::euid() != 0, "SCHED_FIFO refused as root: {e}");
                assert!(!e.fix.is_empty(), "{e}");
            }
        }
    }

    #[test]
    fn out_of_range_priority_is_refused_with_a_fix() {
        let e = std::thread::spawn(|| set_fifo(0)).join().unwrap().unwrap_err();
        assert_eq!(e.step, "SCHED_FIFO");
        assert!(e.to_string().contains("Fix:"), "{e}");
    }

    #[test]
    fn missing_cpu_is_named() {
        let e = pin_current_thread(4096).unwrap_err();
        assert!(e.cause.contains("CPU 4096"), "{e}");
    }
}
