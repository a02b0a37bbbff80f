//! Which runs an experiment makes (scenarios × controllers, seed, noise) and running them, in
//! parallel across the machine's cores, each run deterministic on its own.
//!
//! Knows nothing of terminals or files: progress goes to a callback.

use crate::lockstep::{RunError, run_lockstep};
use crate::stall::{Stall, StallCounts, run_lockstep_stalled, steepest_tick};
use galfenol_control::{ControlLawParams, ControllerKind};
use galfenol_settings::{Config, Scenario};
use galfenol_trace::{Metrics, PeriodFigures, TraceRow, metrics, per_period};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// What to run.
#[derive(Debug, Clone)]
pub struct Plan {
    pub family: String,
    pub controller: ControlLawParams,
    pub scenarios: Vec<Scenario>,
    pub controllers: Vec<ControllerKind>,
    /// Replace every twin's noise seed.
    pub seed: Option<u64>,
    /// Run without sensor noise (then there is no command-noise figure).
    pub noise_free: bool,
    /// Stall the controller in every run (DESIGN §13; None: no stall).
    pub stall: Option<StallAt>,
    /// The I/O side's actuation timeout, ticks (`plant_sim.actuation_timeout_ms`): a stall plays
    /// the safe state past it.
    pub actuation_timeout_ticks: u64,
}

/// The window a stall at the steepest point leaves after itself, ticks (50 ms at 10 kHz): the
/// recovery it costs is measured.
pub const STALL_RECOVERY_ROOM_TICKS: u64 = 500;

/// Where and how long each run of a plan stalls.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StallAt {
    pub at: StallPoint,
    pub ticks: u64,
}

/// The stall's first tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StallPoint {
    /// At this time of the run, s.
    AtS(f64),
    /// Where the scenario's reference moves fastest in its error window.
    Steepest,
}

/// Why a plan cannot be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// A scenario name is not in the configuration.
    #[error("no scenario named \"{name}\" in the configuration (it has: {known})")]
    UnknownScenario { name: String, known: String },
    /// The controller list is empty.
    #[error("the controller list is empty")]
    NoControllers,
}

impl Plan {
    /// All of `config`'s scenarios (or the named ones, in the given order) × `controllers`.
    pub fn new(config: &Config, scenario_names: &[String], controllers: &[ControllerKind]) -> Result<Self, PlanError> {
        let scenarios = if scenario_names.is_empty() {
            config.scenarios.clone()
        } else {
            scenario_names
                .iter()
                .map(|n| {
                    config.scenario(n).cloned().ok_or_else(|| PlanError::UnknownScenario {
                        name: n.clone(),
                        known: config.scenarios.iter().map(|s| s.name.as_str()).collect::<Vec<_>>().join(", "),
                    })
                })
                .collect::<Result<_, _>>()?
        };
        if controllers.is_empty() {
            return Err(PlanError::NoControllers);
        }
        Ok(Self {
            family: config.family.clone(),
            controller: config.controller,
            scenarios,
            controllers: controllers.to_vec(),
            seed: None,
            noise_free: false,
            stall: None,
            actuation_timeout_ticks: config.plant_sim.actuation_timeout_ns / config.sample_period_ns().max(1),
        })
    }

    /// The control law's parameters of `kind` on `scenario`: learning (where configured) applies
    /// to hob and hobdob only; the other kinds run without it.
    pub fn law(&self, scenario: &Scenario, kind: ControllerKind) -> ControlLawParams {
        let learns = matches!(kind, ControllerKind::Hob | ControllerKind::HobDob);
        let controller = ControlLawParams { kind, learning: if learns { self.controller.learning } else { None }, ..self.controller };
        scenario.law_params(controller)
    }

    /// Number of runs (each noisy run also needs its clean twin run).
    pub fn runs(&self) -> usize {
        self.scenarios.len() * self.controllers.len()
    }

    /// Total simulated ticks over all runs, for progress bars.
    pub fn total_ticks(&self) -> u64 {
        let per_controller: u64 = self.scenarios.iter().map(|s| s.ticks * if self.has_noise(s) { 2 } else { 1 }).sum();
        per_controller * self.controllers.len() as u64
    }

    fn has_noise(&self, s: &Scenario) -> bool {
        !self.noise_free && s.twin.sensor_noise_rms_m > 0.0
    }
}

/// One finished run.
#[derive(Debug, Clone)]
pub struct RunResult {
    pub family: String,
    pub scenario: String,
    pub controller: ControllerKind,
    pub metrics: Metrics,
    /// The trace (the noisy run when there was noise).
    pub trace: Vec<TraceRow>,
    /// Learning control's periods, when the run learned.
    pub learning: Option<LearningRun>,
    /// The stall the run had and what the stage was given during it.
    pub stall: Option<(Stall, StallCounts)>,
}

/// A run that learned: its schedule and every complete period's figures (from the trace).
#[derive(Debug, Clone, PartialEq)]
pub struct LearningRun {
    pub period_samples: usize,
    pub start_tick: u64,
    pub periods: Vec<PeriodFigures>,
    /// Periods wholly inside the scenario's error window (the scored ones, at the end).
    pub scored_periods: usize,
}

impl LearningRun {
    /// The learning figures of a run of `law` on `scenario` with `trace` (None: it did not learn).
    pub fn of(law: &ControlLawParams, scenario: &Scenario, trace: &[TraceRow]) -> Option<Self> {
        let params = law.learning?;
        let (period_samples, start_tick) = galfenol_control::learning::schedule(&scenario.reference, law.sample_period_s, &params).ok()?;
        let periods = per_period(trace, start_tick, period_samples);
        let span_s = (period_samples - 1) as f64 * law.sample_period_s;
        let [w0, w1] = scenario.error_window_s;
        let eps = galfenol_trace::WINDOW_EPS_S;
        let scored_periods = periods.iter().filter(|p| p.start_s >= w0 - eps && p.start_s + span_s <= w1 + eps).count();
        Some(Self { period_samples, start_tick, periods, scored_periods })
    }

    /// The convergence figure of DESIGN §9: the first period whose true max error is within
    /// `factor` × the final value (the worst of the last `last` periods), and how many later
    /// periods are not (noise lifts a period above it now and then). None: no period is.
    pub fn first_within(&self, factor: f64, last: usize) -> Option<(u64, usize)> {
        let n = self.periods.len();
        if n == 0 || last == 0 {
            return None;
        }
        let final_m = self.periods[n.saturating_sub(last)..].iter().map(|p| p.max_error_true_m).fold(0.0, f64::max);
        let bound = factor * final_m;
        let first = self.periods.iter().position(|p| p.max_error_true_m <= bound)?;
        let above = self.periods[first..].iter().filter(|p| p.max_error_true_m.is_nan() || p.max_error_true_m > bound).count();
        Some((self.periods[first].index, above))
    }
}

/// Run a plan on up to `threads` threads. `progress(ticks_done_delta)` may be called from any
/// thread. Results come back in plan order (scenario-major), whatever order they finished in.
pub fn run_plan(plan: &Plan, threads: usize, progress: &(dyn Fn(u64) + Sync)) -> Result<Vec<RunResult>, RunError> {
    let jobs: Vec<(usize, &Scenario, ControllerKind)> = plan
        .scenarios
        .iter()
        .flat_map(|s| plan.controllers.iter().map(move |&c| (s, c)))
        .enumerate()
        .map(|(i, (s, c))| (i, s, c))
        .collect();
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<RunResult, RunError>>>> = Mutex::new((0..jobs.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..threads.max(1).min(jobs.len().max(1)) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&(index, scenario, kind)) = jobs.get(i) else { break };
                    let result = run_one(plan, scenario, kind, progress);
                    results.lock().unwrap_or_else(|e| e.into_inner())[index] = Some(result);
                }
            });
        }
    });
    results.into_inner().unwrap_or_else(|e| e.into_inner()).into_iter().map(|r| r.expect("every job ran")).collect()
}

fn run_one(plan: &Plan, scenario: &Scenario, kind: ControllerKind, progress: &(dyn Fn(u64) + Sync)) -> Result<RunResult, RunError> {
    let law = plan.law(scenario, kind);
    let mut twin = scenario.twin.clone();
    if let Some(seed) = plan.seed {
        twin.seed = seed;
    }
    if plan.noise_free {
        twin.sensor_noise_rms_m = 0.0;
    }
    let stall = plan.stall.map(|s| Stall {
        at_tick: match s.at {
            StallPoint::AtS(at_s) => (at_s / law.sample_period_s).round() as u64,
            StallPoint::Steepest => steepest_tick(scenario, law.sample_period_s, s.ticks + STALL_RECOVERY_ROOM_TICKS),
        },
        ticks: s.ticks,
    });
    // One run of the plan's kind: plain, or stalled (what the stage got then, counted).
    let run = |twin: galfenol_twin::TwinParams| -> Result<(Vec<TraceRow>, Option<StallCounts>), RunError> {
        let result = match stall {
            Some(stall) => run_lockstep_stalled(law, scenario, twin, stall, plan.actuation_timeout_ticks).map(|(t, c)| (t, Some(c)))?,
            None => {
                let mut last = 0;
                let trace = run_lockstep(law, scenario, twin, |done| {
                    progress(done - last);
                    last = done;
                })?;
                progress(scenario.ticks - last);
                return Ok((trace, None));
            }
        };
        progress(scenario.ticks);
        Ok(result)
    };
    let (trace, counts) = run(twin.clone())?;
    let clean = if plan.has_noise(scenario) {
        twin.sensor_noise_rms_m = 0.0;
        Some(run(twin)?.0)
    } else {
        None
    };
    Ok(RunResult {
        family: plan.family.clone(),
        scenario: scenario.name.clone(),
        controller: kind,
        metrics: metrics(&trace, clean.as_deref(), scenario.error_window_s),
        learning: LearningRun::of(&law, scenario, &trace),
        stall: stall.zip(counts),
        trace,
    })
}
