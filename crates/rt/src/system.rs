//! What the machine offers for real time: kernel flavour, CPUs, limits, capabilities, RT group
//! scheduling. Read-only probes of /proc, /sys and getrlimit; used to explain failures (and by
//! `galfenol doctor`).

use std::fs;

/// `uname -v`, the kernel version string.
pub fn kernel_version() -> String {
    // SAFETY: uname fills the struct we own.
    let mut u: libc::utsname = unsafe { std::mem::zeroed() };
    if unsafe { libc::uname(&mut u) } != 0 {
        return String::new();
    }
    let bytes: Vec<u8> = u.version.iter().take_while(|&&c| c != 0).map(|&c| c as u8).collect();
    String::from_utf8_lossy(&bytes).into_owned()
}

/// Whether the running kernel is PREEMPT_RT (`/sys/kernel/realtime` = 1, or "PREEMPT_RT" in
/// `uname -v`).
pub fn kernel_is_preempt_rt() -> bool {
    fs::read_to_string("/sys/kernel/realtime").map(|s| s.trim() == "1").unwrap_or(false) || kernel_version().contains("PREEMPT_RT")
}

/// The CPUs this process may run on.
pub fn available_cpus() -> Vec<usize> {
    core_affinity::get_core_ids().map(|ids| ids.into_iter().map(|c| c.id).collect()).unwrap_or_default()
}

/// Soft limit of a resource (None = unlimited).
fn soft_limit(resource: libc::__rlimit_resource_t) -> Option<u64> {
    let mut r = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
    // SAFETY: getrlimit writes into the struct we own.
    unsafe { libc::getrlimit(resource, &mut r) };
    (r.rlim_cur != libc::RLIM_INFINITY).then_some(r.rlim_cur)
}

/// RLIMIT_RTPRIO (None = unlimited).
pub fn rtprio_limit() -> Option<u64> {
    soft_limit(libc::RLIMIT_RTPRIO)
}

/// RLIMIT_MEMLOCK in bytes (None = unlimited).
pub fn memlock_limit_bytes() -> Option<u64> {
    soft_limit(libc::RLIMIT_MEMLOCK)
}

/// Effective user id.
pub fn euid() -> u32 {
    // SAFETY: geteuid has no preconditions.
    unsafe { libc::geteuid() }
}

/// CAP_IPC_LOCK.
pub const CAP_IPC_LOCK: u32 = 14;
/// CAP_SYS_NICE.
pub const CAP_SYS_NICE: u32 = 23;

/// Whether capability `cap` is in this process's effective set (`CapEff` in /proc/self/status).
pub fn has_capability(cap: u32) -> bool {
    let Ok(status) = fs::read_to_string("/proc/self/status") else { return false };
    status
        .lines()
        .find_map(|l| l.strip_prefix("CapEff:"))
        .and_then(|hex| u64::from_str_radix(hex.trim(), 16).ok())
        .is_some_and(|bits| bits & (1 << cap) != 0)
}

/// `kernel.sched_rt_runtime_us` (−1: no RT throttling).
pub fn rt_runtime_us() -> Option<i64> {
    fs::read_to_string("/proc/sys/kernel/sched_rt_runtime_us").ok()?.trim().parse().ok()
}

/// `kernel.sched_rt_period_us`.
pub fn rt_period_us() -> Option<i64> {
    fs::read_to_string("/proc/sys/kernel/sched_rt_period_us").ok()?.trim().parse().ok()
}

/// With CONFIG_RT_GROUP_SCHED (cgroup v1 `cpu` controller), the RT runtime granted to this
/// process's cgroup: `Some((path, 0))` is why SCHED_FIFO is refused with EPERM.
pub fn cgroup_rt_runtime_us() -> Option<(String, i64)> {
    let cgroups = fs::read_to_string("/proc/self/cgroup").ok()?;
    for line in cgroups.lines() {
        let mut parts = line.splitn(3, ':');
        let (_, controllers, path) = (parts.next()?, parts.next()?, parts.next()?);
        if controllers.split(',').any(|c| c == "cpu") {
            let path = path.trim_end_matches('/');
            for mount in ["/sys/fs/cgroup/cpu,cpuacct", "/sys/fs/cgroup/cpu"] {
                let file = format!("{mount}{path}/cpu.rt_runtime_us");
                if let Ok(v) = fs::read_to_string(&file) {
                    return v.trim().parse().ok().map(|v| (file, v));
                }
            }
        }
    }
    // cgroup v2 with RT group scheduling exposes cpu.rt_runtime_us too on some kernels.
    let path = cgroups.lines().find_map(|l| l.strip_prefix("0::"))?.trim_end_matches('/');
    let file = format!("/sys/fs/cgroup{path}/cpu.rt_runtime_us");
    let v = fs::read_to_string(&file).ok()?;
    v.trim().parse().ok().map(|v| (file, v))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn probes_answer_on_this_machine() {
        assert!(!kernel_version().is_empty());
        let cpus = available_cpus();
        assert!(!cpus.is_empty());
        // The test suite runs as root here: euid 0 has every capability.
        if euid() == 0 {
            assert!(has_capability(CAP_SYS_NICE) && has_capability(CAP_IPC_LOCK));
        }
    }
}

/// CPU time the hypervisor stole from this VM so far, over all CPUs, ns (`/proc/stat`, the 8th
/// value of each `cpuN` line, in USER_HZ = 100 ticks: 10 ms resolution). 0 where unknown.
pub fn steal_ns() -> u64 {
    std::fs::read_to_string("/proc/stat").map_or(0, |text| parse_steal_ticks(&text) * 10_000_000)
}

/// The summed steal ticks of the `cpuN` lines of `/proc/stat` text.
pub fn parse_steal_ticks(text: &str) -> u64 {
    text.lines()
        .filter(|l| l.starts_with("cpu") && !l.starts_with("cpu "))
        .filter_map(|l| l.split_whitespace().nth(8).and_then(|v| v.parse::<u64>().ok()))
        .sum()
}

#[cfg(test)]
mod steal_tests {
    #[test]
    fn steal_is_summed_over_the_cpus() {
        let text = "cpu  1 2 3 4 5 6 7 99 0 0\ncpu0 1 2 3 4 5 6 7 8 0 0\ncpu1 1 2 3 4 5 6 7 30 0 0\nintr 5\n";
        assert_eq!(super::parse_steal_ticks(text), 38);
    }
}
