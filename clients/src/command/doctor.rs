//! `galfenol doctor`: what is in effect for real time here and what to change; exit status 0 ready,
//! 1 degraded, 3 not ready.

use crate::cli::DoctorArgs;
use galfenol_rt::doctor::{Verdict, report_lines, run_checks};

pub fn run(args: DoctorArgs) -> anyhow::Result<std::process::ExitCode> {
    let (cpu, priority) = match &args.config {
        Some(path) => {
            let c = super::load_config(path)?;
            (c.daemon.cpu, c.daemon.priority)
        }
        None => (args.cpu, args.priority),
    };
    let checks = run_checks(cpu, priority);
    println!("galfenol doctor: real-time readiness for a loop on CPU {cpu} at SCHED_FIFO {priority}");
    for line in report_lines(&checks) {
        println!("  {line}");
    }
    let verdict = Verdict::of(&checks);
    println!(
        "verdict: {}",
        match verdict {
            Verdict::Ready => "READY",
            Verdict::Degraded => "DEGRADED (runs in real time, with more latency than it could have)",
            Verdict::NotReady => "NOT READY (fix the FAIL lines first)",
        }
    );
    Ok(std::process::ExitCode::from(verdict.exit_code()))
}
