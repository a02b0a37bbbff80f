//! `[plant_sim]`: the plant simulator (or any I/O process) beside the daemon: its CPU, priority
//! and wait, its actuation timeout and when it samples, its hard command ceiling (required, and
//! never below the controller's own limit), and the placement rule that decides
//! whether it can share the daemon's CPU ([`placement_problems`], also asked by the simulator's
//! `--wait` override).
//!
//! Checks what the file alone can tell; it never looks at the machine.

use super::MAX_CPUS;
use super::checker::Checker;
use super::config::{DaemonConfig, PlantSimConfig, WaitMode, wait_options};
use crate::location::KeyPath;
use crate::raw::RawPlantSim;

/// `[plant_sim]` beside `daemon`, whose release grid has period `sample_period_s`, and a controller
/// that clamps to ±`command_limit_v` (the file's value, checked by the controller's section).
pub(super) fn check(
    c: &mut Checker,
    key: &KeyPath,
    rp: &RawPlantSim,
    daemon: &DaemonConfig,
    sample_period_s: f64,
    command_limit_v: f64,
) -> PlantSimConfig {
    let wait = c.choice(key.key("wait"), "wait mode", &rp.wait, &wait_options());
    if rp.priority > 99 {
        c.fail(key.key("priority"), format!("must be 0 (normal scheduler) or a SCHED_FIFO priority 1 to 99, got {}", rp.priority));
    } else {
        for problem in placement_problems(wait, rp.cpu, rp.priority, daemon.cpu, daemon.priority) {
            let at = if let PlacementProblem::FifoSpinner { .. } = problem { "wait" } else { "priority" };
            c.fail(key.key(at), problem.to_string());
        }
    }
    if rp.cpu >= MAX_CPUS {
        c.fail(key.key("cpu"), format!("CPU {} is beyond the {MAX_CPUS} supported", rp.cpu));
    }
    if rp.actuation_timeout_ms == 0 {
        c.fail(key.key("actuation_timeout_ms"), "must be at least 1 ms");
    }
    let half_period_us = sample_period_s * 0.5e6;
    if !(rp.adc_offset_us.is_finite() && (-half_period_us..=0.0).contains(&rp.adc_offset_us)) {
        c.fail(
            key.key("adc_offset_us"),
            format!("must be between -{half_period_us} µs (half a period before the release) and 0, got {}", rp.adc_offset_us),
        );
    }
    let command_ceiling_v = ceiling(c, &key.key("command_ceiling_v"), rp.command_ceiling_v, command_limit_v);
    PlantSimConfig {
        cpu: rp.cpu,
        priority: rp.priority,
        wait,
        spin_budget_ns: rp.spin_budget_us as u64 * 1000,
        actuation_timeout_ns: rp.actuation_timeout_ms as u64 * 1_000_000,
        adc_offset_ns: (rp.adc_offset_us * 1e3).round() as i64,
        command_ceiling_v,
    }
}

/// `plant_sim.command_ceiling_v`: present, finite, > 0, and at least the controller's limit (a
/// controller that may send more than its I/O side outputs would believe in commands the stage
/// never gets).
fn ceiling(c: &mut Checker, key: &KeyPath, ceiling_v: Option<f64>, command_limit_v: f64) -> f64 {
    let Some(v) = ceiling_v else {
        c.fail(
            key.clone(),
            "missing: the I/O side's hard command ceiling in V is required, there is no default (the stage's hardware limit, e.g. 10.0 for an amplifier with a ±10 V input; at least controller.command_limit_v)",
        );
        return f64::NAN;
    };
    if !(v.is_finite() && v > 0.0) {
        c.fail(key.clone(), format!("must be a finite number of volts > 0 (the I/O side's hard command ceiling, ±V), got {v}"));
    } else if command_limit_v.is_finite() && command_limit_v > v {
        c.fail(
            key.clone(),
            format!(
                "{v} V is below controller.command_limit_v = {command_limit_v} V: the I/O side would clamp commands the controller believes it applies; raise plant_sim.command_ceiling_v to the stage's hardware limit or lower controller.command_limit_v"
            ),
        );
    }
    v
}

/// A simulator placement that cannot work beside the daemon on its CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlacementProblem {
    /// A SCHED_FIFO spinner on the daemon's CPU (a problem of `plant_sim.wait`).
    FifoSpinner { cpu: usize },
    /// Above the daemon's priority on its CPU (a problem of `plant_sim.priority`).
    AboveDaemon { daemon_priority: u8, cpu: usize },
    /// At the daemon's priority without the clocked wait (a problem of `plant_sim.priority`).
    EqualNotClocked { daemon_priority: u8, cpu: usize, wait: WaitMode },
}

impl std::fmt::Display for PlacementProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            PlacementProblem::FifoSpinner { cpu } => write!(
                f,
                "a SCHED_FIFO spinner on the daemon's CPU {cpu} starves or livelocks it; use wait = \"clock\" or \"event\", another CPU, or priority = 0"
            ),
            PlacementProblem::AboveDaemon { daemon_priority, cpu } => write!(
                f,
                "must not be above the daemon's priority ({daemon_priority}) when both share CPU {cpu}: the daemon must run first"
            ),
            PlacementProblem::EqualNotClocked { daemon_priority, cpu, wait } => write!(
                f,
                "equal to the daemon's priority ({daemon_priority}) on its CPU {cpu} works only with wait = \"clock\" (the daemon hands the CPU over after each actuation); use a lower priority for \"{}\"",
                wait.name()
            ),
        }
    }
}

/// What is wrong with running the simulator (`sim_priority` 0: the normal scheduler) by `wait`
/// beside a daemon at `daemon_priority`, on the CPUs given. The configuration and the
/// simulator's `--wait` override both ask this.
pub fn placement_problems(
    wait: WaitMode,
    sim_cpu: usize,
    sim_priority: u8,
    daemon_cpu: usize,
    daemon_priority: u8,
) -> Vec<PlacementProblem> {
    let mut problems = Vec::new();
    if sim_cpu != daemon_cpu || sim_priority == 0 {
        return problems;
    }
    // The worst first: a spinner livelocks the daemon at any priority.
    if wait == WaitMode::Spin {
        problems.push(PlacementProblem::FifoSpinner { cpu: daemon_cpu });
    }
    if (1..=99).contains(&daemon_priority) && sim_priority > daemon_priority {
        problems.push(PlacementProblem::AboveDaemon { daemon_priority, cpu: daemon_cpu });
    } else if sim_priority == daemon_priority && wait != WaitMode::Clock {
        problems.push(PlacementProblem::EqualNotClocked { daemon_priority, cpu: daemon_cpu, wait });
    }
    problems
}
