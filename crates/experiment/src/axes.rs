//! Several axes in lockstep (DESIGN §12): one law per axis, one sample instant and one actuation
//! for all of them. Each tick the sensors' y_meas[k] come from the coupled twin, the coupling
//! model decouples them, ŷ = Ĉ⁻¹·y_meas, law i steps with ŷ_i against its decoupled reference
//! r_i = Σ_j (Ĉ⁻¹)_ij·x_d,j (a [`Reference::combination`], derivatives and all), and every
//! command goes to its axis of the twin for one period. Ĉ = I is plain per-axis control, and one
//! axis with Ĉ = C = I is [`crate::run_lockstep`] bit for bit.
//!
//! The rows are per physical axis, so the single-axis metrics apply unchanged: reference = x_d,i
//! (not r_i), measured = y_meas,i, true = the coupled noise-free position at sensor i (what the
//! stage really is there; DESIGN §12's "max true error"). No clock, no I/O; the traces are
//! allocated before the loop.

use galfenol_control::coupling::{Coupling, MAX_AXES};
use galfenol_control::reference::ReferenceError;
use galfenol_control::{ControlLaw, ControlLawError, ControlLawParams, Reference};
use galfenol_trace::{TraceRow, signals_of};
use galfenol_twin::{CoupledTwin, CoupledTwinError, TwinParams};

/// One axis of a run: its law, its reference x_d,i on the physical axis, its twin.
#[derive(Debug, Clone, PartialEq)]
pub struct AxisRun {
    pub law: ControlLawParams,
    /// x_d,i(t) in m, what sensor i should read.
    pub reference: Reference,
    /// The axis's own twin (before coupling).
    pub twin: TwinParams,
}

/// Why a run of several axes could not start.
#[derive(Debug, thiserror::Error)]
pub enum AxesError {
    /// The coupling model Ĉ has another number of axes than the run.
    #[error("the coupling model has {model} axes, the run has {axes}")]
    ModelAxes { model: usize, axes: usize },
    /// The decoupled reference r_i could not be formed.
    #[error("axis {axis}: decoupled reference: {source}")]
    Reference { axis: usize, source: ReferenceError },
    /// Axis `axis`'s law could not be built.
    #[error("axis {axis}: {source}")]
    Law { axis: usize, source: ControlLawError },
    /// The coupled twin was refused (its own axes' count, a twin, the rates).
    #[error(transparent)]
    Twin(#[from] CoupledTwinError),
    /// The laws do not share one sample period.
    #[error("axis {axis}'s law runs at {period_s} s, axis 0's at {first_s} s: one loop has one rate")]
    SamplePeriod { axis: usize, period_s: f64, first_s: f64 },
}

/// The decoupled reference of every axis, r = Ĉ⁻¹·x_d (`references` = x_d, in the coupling's order).
pub fn decoupled_references(model: &Coupling, references: &[Reference]) -> Result<Vec<Reference>, AxesError> {
    if references.len() != model.axes() {
        return Err(AxesError::ModelAxes { model: model.axes(), axes: references.len() });
    }
    (0..model.axes())
        .map(|i| {
            let parts: Vec<(f64, Reference)> = model.inverse_row(i).iter().copied().zip(references.iter().cloned()).collect();
            Reference::combination(&parts).map_err(|source| AxesError::Reference { axis: i, source })
        })
        .collect()
}

/// Run `axes` for `ticks` ticks, decoupled by the model `model` (Ĉ) on the twin coupled by `truth`
/// (C); one trace per axis. `progress(done_ticks)` is called every 1000 ticks.
pub fn run_axes_lockstep(
    axes: &[AxisRun],
    model: &Coupling,
    truth: Coupling,
    ticks: u64,
    mut progress: impl FnMut(u64),
) -> Result<Vec<Vec<TraceRow>>, AxesError> {
    let n = axes.len();
    let references: Vec<Reference> = axes.iter().map(|a| a.reference.clone()).collect();
    let decoupled = decoupled_references(model, &references)?;
    let first_s = axes[0].law.sample_period_s;
    if let Some((axis, a)) = axes.iter().enumerate().find(|(_, a)| a.law.sample_period_s != first_s) {
        return Err(AxesError::SamplePeriod { axis, period_s: a.law.sample_period_s, first_s });
    }
    let mut laws = axes
        .iter()
        .zip(decoupled)
        .enumerate()
        .map(|(axis, (a, r))| ControlLaw::new(a.law, r).map_err(|source| AxesError::Law { axis, source }))
        .collect::<Result<Vec<_>, _>>()?;
    let mut twin = CoupledTwin::new(axes.iter().map(|a| a.twin.clone()).collect(), truth)?;
    // x_d,i(t_k) for the rows: where the law tracks x_d,i itself (Ĉ⁻¹'s row i is a unit row) the
    // law's own x_d(t_k), exactly what `run_lockstep` records; otherwise x_d,i evaluated here.
    let own: Vec<bool> = laws.iter().zip(&references).map(|(l, r)| l.reference() == r).collect();
    let mut rows: Vec<Vec<TraceRow>> = (0..n).map(|_| Vec::with_capacity(ticks as usize)).collect();
    let (mut measured, mut decoupled_m, mut commands) = ([0.0; MAX_AXES], [0.0; MAX_AXES], [0.0; MAX_AXES]);
    for tick in 0..ticks {
        let samples: [_; MAX_AXES] = std::array::from_fn(|i| twin.measurement(i));
        for (y, m) in measured.iter_mut().zip(&samples) {
            *y = m.map_or(0.0, |m| m.displacement_m);
        }
        model.decouple(&measured[..n], &mut decoupled_m[..n]).expect("lengths checked at construction");
        for i in 0..n {
            let out = laws[i].step(tick, decoupled_m[i]);
            commands[i] = out.command_v;
            let m = samples[i].expect("one measurement per axis");
            let mut signals = signals_of(&out, m.displacement_m, m.true_displacement_m, m.current_a);
            if !own[i] {
                signals.reference_m = references[i].value(tick as f64 * first_s);
            }
            rows[i].push(TraceRow { t_s: tick as f64 * first_s, signals, clamped: out.clamped });
        }
        twin.advance(&commands[..n])?;
        if tick % 1000 == 999 {
            progress(tick + 1);
        }
    }
    Ok(rows)
}
