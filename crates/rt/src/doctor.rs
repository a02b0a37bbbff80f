//! What is really in effect for real time on this machine, and what to change: the checks behind
//! `galfenol doctor`, also logged by the daemon at start-up.
//!
//! Reads /proc and /sys, and tries SCHED_FIFO and mlockall on a scratch thread / itself; changes
//! nothing persistent.

use crate::{setup, system};
use std::fs;

/// How a check came out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    /// As a real-time deployment wants it.
    Ok,
    /// Works, but latency will suffer (or it could not be checked).
    Warn,
    /// The daemon cannot run in real time like this.
    Fail,
}

/// One check.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Check {
    pub name: &'static str,
    pub level: Level,
    /// What is in effect.
    pub found: String,
    /// What to change (empty when nothing).
    pub advice: String,
}

/// The overall verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Ready,
    Degraded,
    NotReady,
}

impl Verdict {
    pub fn of(checks: &[Check]) -> Self {
        match checks.iter().map(|c| c.level).max() {
            Some(Level::Fail) => Verdict::NotReady,
            Some(Level::Warn) => Verdict::Degraded,
            _ => Verdict::Ready,
        }
    }

    /// 0 ready, 1 degraded, 3 not ready (2 is reserved for bad input).
    pub fn exit_code(self) -> u8 {
        match self {
            Verdict::Ready => 0,
            Verdict::Degraded => 1,
            Verdict::NotReady => 3,
        }
    }
}

fn check(name: &'static str, level: Level, found: impl Into<String>, advice: impl Into<String>) -> Check {
    Check { name, level, found: found.into(), advice: advice.into() }
}

/// Parse a CPU list such as "1", "2-3,5".
pub fn parse_cpu_list(s: &str) -> Vec<usize> {
    let mut cpus = Vec::new();
    for part in s.trim().split(',').filter(|p| !p.is_empty()) {
        match part.split_once('-') {
            Some((a, b)) => {
                if let (Ok(a), Ok(b)) = (a.trim().parse::<usize>(), b.trim().parse::<usize>()) {
                    cpus.extend(a..=b);
                }
            }
            None => cpus.extend(part.trim().parse::<usize>().ok()),
        }
    }
    cpus
}

/// The CPUs of a kernel command-line option such as `isolcpus=managed_irq,domain,1-2`.
fn cmdline_cpus(cmdline: &str, key: &str) -> Option<Vec<usize>> {
    let value = cmdline.split_whitespace().find_map(|w| w.strip_prefix(key))?;
    let mut list = value;
    for flag in ["managed_irq,", "domain,", "nohz,"] {
        list = list.strip_prefix(flag).unwrap_or(list);
    }
    Some(parse_cpu_list(list))
}

/// Run every check for a loop on `cpu` at SCHED_FIFO `priority`.
pub fn run_checks(cpu: usize, priority: u8) -> Vec<Check> {
    let mut out = Vec::new();
    let version = system::kernel_version();
    out.push(if system::kernel_is_preempt_rt() {
        check("PREEMPT_RT kernel", Level::Ok, format!("yes ({version})"), "")
    } else {
        check(
            "PREEMPT_RT kernel",
            Level::Warn,
            format!("no: uname -v = {version}, /sys/kernel/realtime absent or 0"),
            "boot a PREEMPT_RT kernel (Debian: linux-image-rt-amd64) for bounded worst-case latency",
        )
    });

    let cpus = system::available_cpus();
    out.push(if cpus.contains(&cpu) {
        check("loop CPU", Level::Ok, format!("CPU {cpu} available (CPUs {cpus:?})"), "")
    } else {
        check("loop CPU", Level::Fail, format!("CPU {cpu} is not available (CPUs {cpus:?})"), "set daemon.cpu to an available CPU")
    });

    let cmdline = fs::read_to_string("/proc/cmdline").unwrap_or_default();
    let isolated = cmdline_cpus(&cmdline, "isolcpus=").unwrap_or_default();
    let nohz = cmdline_cpus(&cmdline, "nohz_full=").unwrap_or_default();
    out.push(if isolated.contains(&cpu) {
        check("isolcpus", Level::Ok, format!("CPU {cpu} isolated (isolcpus={isolated:?})"), "")
    } else {
        check(
            "isolcpus",
            Level::Warn,
            format!("CPU {cpu} not isolated"),
            format!("add isolcpus={cpu} (and rcu_nocbs={cpu}) to the kernel command line"),
        )
    });
    out.push(if nohz.contains(&cpu) {
        check("nohz_full", Level::Ok, format!("CPU {cpu} tickless"), "")
    } else {
        check(
            "nohz_full",
            Level::Warn,
            format!("CPU {cpu} keeps the scheduler tick"),
            format!("add nohz_full={cpu} to the kernel command line"),
        )
    });

    // IRQs that may land on the loop's CPU.
    let mut on_cpu = Vec::new();
    if let Ok(dir) = fs::read_dir("/proc/irq") {
        for e in dir.filter_map(Result::ok) {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.parse::<u32>().is_ok()
                && let Ok(list) = fs::read_to_string(e.path().join("smp_affinity_list"))
                && parse_cpu_list(&list).contains(&cpu)
            {
                on_cpu.push(name);
            }
        }
    }
    on_cpu.sort_by_key(|n| n.parse::<u32>().unwrap_or(0));
    out.push(if on_cpu.is_empty() {
        check("IRQ affinity", Level::Ok, format!("no IRQ may run on CPU {cpu}"), "")
    } else {
        check(
            "IRQ affinity",
            Level::Warn,
            format!("{} IRQ(s) may run on CPU {cpu} ({}{})", on_cpu.len(), on_cpu.iter().take(8).cloned().collect::<Vec<_>>().join(", "), if on_cpu.len() > 8 { ", …" } else { "" }),
            format!("move them off: echo <other CPUs> > /proc/irq/N/smp_affinity_list (and /proc/irq/default_smp_affinity), or irqaffinity= on the command line; stop irqbalance or ban CPU {cpu}"),
        )
    });

    let governor = fs::read_to_string(format!("/sys/devices/system/cpu/cpu{cpu}/cpufreq/scaling_governor")).map(|s| s.trim().to_owned());
    out.push(match governor {
        Ok(g) if g == "performance" => check("CPU frequency governor", Level::Ok, "performance", ""),
        Ok(g) => check(
            "CPU frequency governor",
            Level::Warn,
            g,
            format!("echo performance > /sys/devices/system/cpu/cpu{cpu}/cpufreq/scaling_governor"),
        ),
        Err(_) => check(
            "CPU frequency governor",
            Level::Warn,
            "no cpufreq interface (virtual machine, or fixed frequency)",
            "on a real PC, set the governor to performance",
        ),
    });

    match (system::rt_runtime_us(), system::rt_period_us()) {
        (Some(-1), _) => out.push(check("RT throttling", Level::Ok, "disabled (sched_rt_runtime_us = -1)", "")),
        (Some(r), Some(p)) => out.push(check(
            "RT throttling",
            Level::Ok,
            format!("RT tasks may use {r} of every {p} µs"),
            "keeps a runaway FIFO thread from freezing the machine; a FIFO spinner would be stalled by it",
        )),
        _ => out.push(check("RT throttling", Level::Warn, "unknown", "")),
    }

    out.push(match system::cgroup_rt_runtime_us() {
        Some((file, 0)) => check(
            "RT group scheduling",
            Level::Fail,
            format!("{file} = 0: this cgroup may not run SCHED_FIFO"),
            "give the cgroup RT runtime, or run in the root cpu cgroup",
        ),
        Some((file, v)) => check("RT group scheduling", Level::Ok, format!("{file} = {v}"), ""),
        None => check("RT group scheduling", Level::Ok, "no RT runtime limit on this process's cgroup", ""),
    });

    let root = system::euid() == 0;
    let nice_cap = system::has_capability(system::CAP_SYS_NICE);
    let lock_cap = system::has_capability(system::CAP_IPC_LOCK);
    out.push(check(
        "capabilities",
        if root || (nice_cap && lock_cap) { Level::Ok } else { Level::Warn },
        format!(
            "{}CAP_SYS_NICE {}, CAP_IPC_LOCK {}",
            if root { "root; " } else { "" },
            if nice_cap { "yes" } else { "no" },
            if lock_cap { "yes" } else { "no" }
        ),
        if root { "running as root works, but the service should run as its own user with only these two capabilities" } else { "" },
    ));
    let memlock = system::memlock_limit_bytes();
    out.push(match memlock {
        None => check("memlock limit", Level::Ok, "unlimited", ""),
        Some(_) if lock_cap || root => {
            check("memlock limit", Level::Ok, format!("{} KiB, but CAP_IPC_LOCK overrides it", memlock.unwrap_or(0) / 1024), "")
        }
        Some(b) => check(
            "memlock limit",
            Level::Fail,
            format!("{} KiB", b / 1024),
            "LimitMEMLOCK=infinity (systemd) or 'memlock unlimited' in limits.conf, or CAP_IPC_LOCK",
        ),
    });
    out.push(match system::rtprio_limit() {
        None => check("rtprio limit", Level::Ok, "unlimited", ""),
        Some(l) if l >= priority as u64 || nice_cap || root => {
            check("rtprio limit", Level::Ok, format!("{l}{}", if l < priority as u64 { " (CAP_SYS_NICE overrides it)" } else { "" }), "")
        }
        Some(l) => check(
            "rtprio limit",
            Level::Fail,
            format!("{l} < priority {priority}"),
            format!("LimitRTPRIO={priority} (systemd) or 'rtprio {priority}' in limits.conf, or CAP_SYS_NICE"),
        ),
    });

    out.push(match std::fs::OpenOptions::new().write(true).open("/dev/cpu_dma_latency") {
        Ok(_) => check("cpu_dma_latency", Level::Ok, "/dev/cpu_dma_latency writable", ""),
        Err(e) => check(
            "cpu_dma_latency",
            Level::Warn,
            format!("cannot open /dev/cpu_dma_latency: {e}"),
            "give the service write access (root or a udev rule); deep C-states add wake-up latency",
        ),
    });

    // Try it for real, on a scratch thread with a small stack: glibc keeps an exited thread's
    // stack for reuse, and a daemon that locks its memory would keep a default 2 MiB one locked.
    let probe = std::thread::Builder::new().name("fifo-probe".into()).stack_size(64 * 1024).spawn(move || setup::set_fifo(priority));
    let fifo = match probe {
        Ok(handle) => handle
            .join()
            .unwrap_or_else(|_| Err(setup::RtError { step: "SCHED_FIFO", cause: "probe thread panicked".into(), fix: String::new() })),
        Err(e) => Err(setup::RtError { step: "SCHED_FIFO", cause: format!("cannot spawn the probe thread: {e}"), fix: String::new() }),
    };
    out.push(match fifo {
        Ok(msg) => check("SCHED_FIFO works", Level::Ok, format!("{msg} granted to a test thread"), ""),
        Err(e) => check("SCHED_FIFO works", Level::Fail, e.cause, e.fix),
    });
    out
}

/// The checks as lines for a log or a terminal.
pub fn report_lines(checks: &[Check]) -> Vec<String> {
    checks
        .iter()
        .map(|c| {
            let tag = match c.level {
                Level::Ok => "ok  ",
                Level::Warn => "WARN",
                Level::Fail => "FAIL",
            };
            if c.advice.is_empty() {
                format!("{tag} {:<24} {}", c.name, c.found)
            } else {
                format!("{tag} {:<24} {} — {}", c.name, c.found, c.advice)
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_lists_parse() {
        assert_eq!(parse_cpu_list("1"), vec![1]);
        assert_eq!(parse_cpu_list("0-2,5\n"), vec![0, 1, 2, 5]);
        assert_eq!(parse_cpu_list(""), Vec::<usize>::new());
    }

    #[test]
    fn isolcpus_with_flags_parse() {
        assert_eq!(cmdline_cpus("quiet isolcpus=managed_irq,domain,1-2 nohz_full=1", "isolcpus="), Some(vec![1, 2]));
        assert_eq!(cmdline_cpus("quiet nohz_full=3", "nohz_full="), Some(vec![3]));
        assert_eq!(cmdline_cpus("quiet", "isolcpus="), None);
    }

    #[test]
    fn verdict_is_the_worst_check() {
        let ok = check("a", Level::Ok, "", "");
        let warn = check("b", Level::Warn, "", "");
        let fail = check("c", Level::Fail, "", "");
        assert_eq!(Verdict::of(std::slice::from_ref(&ok)), Verdict::Ready);
        assert_eq!(Verdict::of(&[ok.clone(), warn.clone()]), Verdict::Degraded);
        assert_eq!(Verdict::of(&[ok, warn, fail]), Verdict::NotReady);
        assert_eq!(Verdict::NotReady.exit_code(), 3);
    }

    #[test]
    fn checks_run_here_and_fifo_works_as_root() {
        let checks = run_checks(0, 10);
        assert!(checks.len() >= 12);
        if system::euid() == 0 {
            let fifo = checks.iter().find(|c| c.name == "SCHED_FIFO works").unwrap();
            assert_eq!(fifo.level, Level::Ok, "{fifo:?}");
        }
        // This kernel is not PREEMPT_RT (DESIGN §8): doctor must not call it ready.
        if !system::kernel_is_preempt_rt() {
            assert_ne!(Verdict::of(&checks), Verdict::Ready);
        }
    }
}
