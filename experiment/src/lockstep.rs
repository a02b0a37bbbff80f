//! One scenario, one controller, in lockstep: y[k] from the twin, u[k] from the law, the twin
//! advanced one period with u[k] held, repeated for every tick. The same loop body the daemon and
//! the plant simulator run across processes.
//!
//! No clock, no I/O; the trace buffer is allocated once before the loop.

use galfenol_control::{ControlLaw, ControlLawError, ControlLawParams};
use galfenol_settings::Scenario;
use galfenol_twin::{Twin, TwinError, TwinParams};

/// One tick of a trace (the CSV row of DESIGN §6 / issue 2).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TraceRow {
    /// t_k in s.
    pub t_s: f64,
    /// x_d(t_k) in m.
    pub reference_m: f64,
    /// y_meas[k] in m.
    pub measured_m: f64,
    /// y(t_k), noise-free, in m.
    pub true_m: f64,
    /// u_c[k] in V.
    pub command_v: f64,
    /// d̂ in N.
    pub disturbance_estimate_n: f64,
    /// ĥ in A.
    pub hysteresis_state_a: f64,
    /// Î in A.
    pub current_estimate_a: f64,
    /// The clamp changed u[k].
    pub clamped: bool,
}

/// Why a run could not start.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Law(#[from] ControlLawError),
    #[error(transparent)]
    Twin(#[from] TwinError),
}

/// Run `scenario` with `law` against `twin`; `progress(done_ticks)` is called every 1000 ticks.
pub fn run_lockstep(
    law: ControlLawParams,
    scenario: &Scenario,
    twin: TwinParams,
    mut progress: impl FnMut(u64),
) -> Result<Vec<TraceRow>, RunError> {
    let mut law = ControlLaw::new(law, scenario.reference)?;
    let mut twin = Twin::new(twin)?;
    let mut rows = Vec::with_capacity(scenario.ticks as usize);
    let period_s = law.params().sample_period_s;
    for tick in 0..scenario.ticks {
        let m = twin.measurement();
        let out = law.step(tick, m.displacement_m);
        twin.advance(out.command_v);
        rows.push(TraceRow {
            t_s: tick as f64 * period_s,
            reference_m: out.reference_m,
            measured_m: m.displacement_m,
            true_m: m.true_displacement_m,
            command_v: out.command_v,
            disturbance_estimate_n: out.disturbance_estimate_n,
            hysteresis_state_a: out.hysteresis_state_a,
            current_estimate_a: out.current_estimate_a,
            clamped: out.clamped,
        });
        if tick % 1000 == 999 {
            progress(tick + 1);
        }
    }
    Ok(rows)
}
