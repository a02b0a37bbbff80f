//! One scenario, one controller, in lockstep: y[k] from the twin, u[k] from the law, the twin
//! advanced one period with u[k] held, repeated for every tick. The same loop body the daemon and
//! the plant simulator run across processes.
//!
//! No clock, no I/O; the trace buffer is allocated once before the loop.

use galfenol_control::{ControlLaw, ControlLawError, ControlLawParams};
use galfenol_settings::Scenario;
use galfenol_trace::{TraceRow, signals_of};
use galfenol_twin::{Twin, TwinError, TwinParams};

/// Why a run could not start.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Law(#[from] ControlLawError),
    #[error(transparent)]
    Twin(#[from] TwinError),
}

/// A change of the control law during a run: from tick `tick` on, the law built from `law`, taken
/// over bumplessly from the running one (`ControlLaw::switch_from`, the daemon's code path) with a
/// fade of `fade_ticks`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Switch {
    pub tick: u64,
    pub law: ControlLawParams,
    pub fade_ticks: u64,
}

/// Run `scenario` with `law` against `twin`; `progress(done_ticks)` is called every 1000 ticks.
pub fn run_lockstep(
    law: ControlLawParams,
    scenario: &Scenario,
    twin: TwinParams,
    progress: impl FnMut(u64),
) -> Result<Vec<TraceRow>, RunError> {
    run_lockstep_switching(law, &[], scenario, twin, progress)
}

/// [`run_lockstep`] with the law switched as `switches` say (in tick order; each law is built
/// before the run starts, as the daemon builds it off its loop).
pub fn run_lockstep_switching(
    law: ControlLawParams,
    switches: &[Switch],
    scenario: &Scenario,
    twin: TwinParams,
    mut progress: impl FnMut(u64),
) -> Result<Vec<TraceRow>, RunError> {
    let mut law = ControlLaw::new(scenario.law_params(law), scenario.reference.clone())?;
    let mut pending = switches
        .iter()
        .map(|s| Ok((s.tick, ControlLaw::new(scenario.law_params(s.law), scenario.reference.clone())?, s.fade_ticks)))
        .collect::<Result<Vec<_>, RunError>>()?
        .into_iter()
        .peekable();
    let mut twin = Twin::new(twin)?;
    let mut rows = Vec::with_capacity(scenario.ticks as usize);
    let period_s = law.params().sample_period_s;
    for tick in 0..scenario.ticks {
        let m = twin.measurement();
        let out = match pending.next_if(|(at, _, _)| *at == tick) {
            Some((_, mut next, fade_ticks)) => {
                let out = next.switch_from(&mut law, tick, m.displacement_m, fade_ticks);
                law = next;
                out
            }
            None => law.step(tick, m.displacement_m),
        };
        twin.advance(out.command_v);
        rows.push(TraceRow {
            t_s: tick as f64 * period_s,
            signals: signals_of(&out, m.displacement_m, m.true_displacement_m, m.current_a),
            clamped: out.clamped,
        });
        if tick % 1000 == 999 {
            progress(tick + 1);
        }
    }
    Ok(rows)
}
