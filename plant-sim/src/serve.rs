//! The simulator's serving: the twin device behind the I/O contract's state machine and loop
//! (`galfenol-io`), with fault injection on the samples it publishes.
//!
//! Allocation happens only when a run starts (a new twin) and in iceoryx2's loan; the loop never
//! does file I/O.

use crate::device::TwinDevice;
use crate::inject::{self, Injection};
use galfenol_bus::ServiceNames;
use galfenol_io::{ContractError, Rule, ServeError};
use galfenol_settings::{Config, WaitMode};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

/// What happened, for the log at exit.
pub type ServeSummary = galfenol_io::Summary;

/// How to run.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    pub config: Config,
    /// Overrides every twin's noise seed.
    pub seed: Option<u64>,
    /// No sensor noise.
    pub noise_free: bool,
    /// Wait mode (from the config unless overridden).
    pub wait: WaitMode,
    /// Exit after this many runs have ended (None: serve until stopped).
    pub max_runs: Option<u32>,
    /// Samples to corrupt on purpose (`--inject`); empty in normal operation.
    pub inject: Vec<Injection>,
    /// Contract rules to violate on purpose (`--break`, io-check's negative controls); empty in
    /// normal operation.
    pub breaks: Vec<Rule>,
    /// The systemd supervisor's health (READY, watchdog, status), when one runs.
    pub health: Option<Arc<galfenol_io::Health>>,
}

/// Serve the I/O contract for `names` until `stop` is set (or `max_runs` runs have ended).
/// `on_ready` is called once the ports exist (launchers wait for it).
pub fn serve(opts: &ServeOptions, names: &ServiceNames, stop: &AtomicBool, on_ready: impl FnOnce()) -> Result<ServeSummary, ServeError> {
    // The simulator's own hard ceiling comes from its own section (`plant_sim.command_ceiling_v`).
    let ceiling_v = opts.config.plant_sim.command_ceiling_v;
    let mut io = galfenol_io::ServeOptions::from_config(&opts.config, "plant simulator (galfenol-plant-sim)", ceiling_v)
        .map_err(ContractError::from)?;
    io.wait = opts.wait;
    io.max_runs = opts.max_runs;
    io.breaks = opts.breaks.clone();
    io.health = opts.health.clone();
    let period_ns = io.timing.period_ns;
    let mut device = TwinDevice::new(opts.config.clone(), opts.seed, opts.noise_free);
    galfenol_io::serve(&mut device, &io, names, stop, on_ready, |sample| {
        if opts.inject.is_empty() { 1 } else { u32::from(inject::apply(&opts.inject, sample, period_ns)) }
    })
}
