//! What the simulator process does before it serves: check the command line's overrides against
//! the configuration's rules, and set up real time as `[plant_sim]` asks (each step logged,
//! a failed step degrades with its cause and fix).
//!
//! Runs on the thread that serves; never touches the bus.

use galfenol_rt::setup;
use galfenol_settings::{Config, WaitMode};

/// A command-line value the configuration forbids (bad input).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct Usage(pub String);

/// The wait mode to serve with: `wait` (from `--wait`) or the file's, checked by the same
/// placement rules as the file's own (with `no_rt` the simulator stays at the normal scheduler,
/// where any wait is fine).
pub fn resolve_wait(config: &Config, wait: Option<WaitMode>, no_rt: bool) -> Result<WaitMode, Usage> {
    let sim = &config.plant_sim;
    let wait = wait.unwrap_or(sim.wait);
    let priority = if no_rt { 0 } else { sim.priority };
    match galfenol_settings::placement_problems(wait, sim.cpu, priority, config.daemon.cpu, config.daemon.priority).first() {
        Some(problem) => Err(Usage(format!("--wait {} (plant_sim.priority = {}): {problem}", wait.name(), sim.priority))),
        None => Ok(wait),
    }
}

/// Lock memory, tighten the timer slack, pin to `plant_sim.cpu` and set its scheduling, logging
/// each step (a failure degrades, says why and how to fix it).
pub fn setup_realtime(config: &Config) {
    let log = |step: &str, r: Result<String, setup::RtError>| match r {
        Ok(detail) => tracing::info!(step, "{detail}"),
        Err(e) => tracing::warn!(step, "degraded: {e}"),
    };
    log("mlockall", setup::lock_memory());
    log("timer slack", setup::set_timer_slack_ns(1));
    log("CPU affinity", setup::pin_current_thread(config.plant_sim.cpu));
    log(
        "scheduling",
        if config.plant_sim.priority == 0 {
            // Normal scheduler, but ahead of every helper thread sharing the CPU.
            setup::set_nice(-20).map(|n| format!("normal scheduler (plant_sim.priority = 0), {n}"))
        } else {
            setup::set_fifo(config.plant_sim.priority)
        },
    );
}

/// Warn about what an operator must know before the simulator serves: running as root, fault
/// injection, contract violations.
pub fn warn_about(opts: &crate::ServeOptions) {
    if galfenol_rt::system::euid() == 0 {
        tracing::warn!(
            "running as root: it works, but the simulator needs only CAP_SYS_NICE and CAP_IPC_LOCK; run it as the service user (see config/systemd/galfenol-plant-sim.service)"
        );
    }
    if !opts.inject.is_empty() {
        tracing::warn!(injections = ?opts.inject, "fault injection is on: these samples will be corrupted on purpose");
    }
    if !opts.breaks.is_empty() {
        let rules: Vec<&str> = opts.breaks.iter().filter_map(|r| r.break_name()).collect();
        tracing::warn!(?rules, "contract violations are on (--break): this simulator is for io-check's negative controls only");
    }
}

/// Log what the simulator served, when it stops.
pub fn log_summary(summary: &crate::ServeSummary) {
    tracing::info!(
        runs = summary.runs,
        samples = summary.samples,
        late_samples = summary.late_samples,
        overflowed_samples = summary.overflowed_samples,
        refused_lockstep = summary.refused_lockstep,
        duplicates = summary.duplicates,
        gaps = summary.gaps,
        foreign = summary.foreign,
        safe_state_timeouts = summary.safe_state_timeouts,
        joins = summary.joins,
        clamped_to_ceiling = summary.clamped_to_ceiling,
        predicted_applied = summary.predicted_applied,
        predicted_at_sample = summary.predicted_at_sample,
        held_at_sample = summary.held_at_sample,
        "stopped"
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_wait_override_obeys_the_placement_rules() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/default.toml");
        let mut config = galfenol_settings::load(&path).unwrap();
        config.plant_sim.cpu = config.daemon.cpu;
        config.plant_sim.priority = 70;
        let e = resolve_wait(&config, Some(WaitMode::Spin), false).unwrap_err();
        assert!(e.0.starts_with("--wait spin (plant_sim.priority = 70):"), "{e}");
        assert_eq!(resolve_wait(&config, Some(WaitMode::Spin), true).unwrap(), WaitMode::Spin, "--no-rt: any wait");
        assert_eq!(resolve_wait(&config, None, false).unwrap(), config.plant_sim.wait);
    }
}
