//! The live FRF (issue 14, item 5): the frequency responses of a running closed loop, from a probe
//! multisine r added to the controller's command (`[controller.probe]`) and the trace of the ticks
//! it played on. Over the probe's measured periods, per excited line:
//! - the plant u → y, Ȳ/Ū (and u → I where the samples carry the current). The probe is the only
//!   input periodic in its period, so the averaged spectra hold its response alone; the ratio of
//!   averages is consistent in closed loop, where a plain H1 = S_yu/S_uu is biased by the noise
//!   the controller feeds back (Pintelon & Schoukens, the errors-in-variables estimate);
//! - the input sensitivity r → u (1 without feedback) and the process sensitivity r → y.
//!
//! Each with the standard deviation of the mean from the spread of the periods, and the quiet lines
//! for distortion. Pure computation on samples (and an in-process run on a twin for tests and
//! comparisons): it never opens a port or reads a clock.

use crate::frf::{Frf, FrfError, estimate};
use crate::record::RunError;
use galfenol_control::program::{Program, SegmentKind};
use galfenol_control::{ControlLaw, ControlLawParams, Reference};
use galfenol_twin::{Twin, TwinParams};

/// The ticks a probe played on, from its first tick: r, u, y (and I) sample by sample.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopRecord {
    pub sample_period_s: f64,
    /// r[k], the probe added to the command, V.
    pub probe_v: Vec<f64>,
    /// u_c[k], the command after the clamp, V.
    pub command_v: Vec<f64>,
    /// y[k], the measured displacement, m.
    pub displacement_m: Vec<f64>,
    /// I(t_k), A, when the samples carry it.
    pub current_a: Option<Vec<f64>>,
    /// Ticks whose command the clamp changed (the loop was not linear there).
    pub clamped: Vec<bool>,
}

/// The live FRF of one probe.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopFrf {
    /// u → y, m/V.
    pub plant: Frf,
    /// u → I, A/V, when the samples carry the current.
    pub current: Option<Frf>,
    /// r → u, V/V.
    pub input_sensitivity: Frf,
    /// r → y, m/V.
    pub process_sensitivity: Frf,
    /// Clamped ticks inside the measured periods.
    pub clamped_ticks: usize,
    /// First sample of the measured periods (after the fading-in one), from the probe's first tick.
    pub first_measured: usize,
    pub period_samples: usize,
    /// The smallest and largest command of the record, V (a diagnosis when a response vanishes).
    pub u_range_v: (f64, f64),
}

/// The probe's measured window: (lines, period samples, first measured sample, measured periods).
pub fn measured_window(probe: &Program) -> Option<(&[usize], usize, usize, usize)> {
    let seg = probe.multisine()?;
    match &seg.kind {
        SegmentKind::Multisine { lines, period_samples, transient_periods, measured_periods, .. } => {
            Some((lines.as_slice(), *period_samples, seg.start + transient_periods * period_samples, *measured_periods))
        }
        _ => None,
    }
}

/// The responses over `probe`'s measured periods of `record`.
pub fn loop_frf(probe: &Program, record: &LoopRecord) -> Result<LoopFrf, FrfError> {
    let (lines, period, first, periods) = measured_window(probe).ok_or(FrfError::NoLines)?;
    let t = record.sample_period_s;
    let est = |input: &[f64], output: &[f64]| estimate(input, output, t, first, period, periods, lines);
    let plant = est(&record.command_v, &record.displacement_m)?;
    let current = record.current_a.as_deref().map(|i| est(&record.command_v, i)).transpose()?;
    let input_sensitivity = est(&record.probe_v, &record.command_v)?;
    let process_sensitivity = est(&record.probe_v, &record.displacement_m)?;
    let window = first..(first + periods * period).min(record.clamped.len());
    let clamped_ticks = record.clamped.get(window).map_or(0, |c| c.iter().filter(|&&c| c).count());
    let u_range_v = record.command_v.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &u| (lo.min(u), hi.max(u)));
    Ok(LoopFrf {
        plant,
        current,
        input_sensitivity,
        process_sensitivity,
        clamped_ticks,
        first_measured: first,
        period_samples: period,
        u_range_v,
    })
}

/// Run `law` (whose params carry the probe) against a twin built from `twin` in lockstep, from
/// tick 0, for the probe's whole program: the loop of `galfenol experiment`, in-process.
pub fn probe_on_twin(law: ControlLawParams, reference: Reference, twin: TwinParams) -> Result<LoopRecord, RunError> {
    let mut law = ControlLaw::new(law, reference)?;
    let mut twin = Twin::new(twin)?;
    let ticks = law.probe_ticks_left();
    let mut r = LoopRecord {
        sample_period_s: law.params().sample_period_s,
        probe_v: Vec::with_capacity(ticks),
        command_v: Vec::with_capacity(ticks),
        displacement_m: Vec::with_capacity(ticks),
        current_a: Some(Vec::with_capacity(ticks)),
        clamped: Vec::with_capacity(ticks),
    };
    for tick in 0..ticks as u64 {
        let m = twin.measurement();
        let out = law.step(tick, m.displacement_m);
        twin.advance(out.command_v);
        r.probe_v.push(out.probe_v);
        r.command_v.push(out.command_v);
        r.displacement_m.push(m.displacement_m);
        r.clamped.push(out.clamped);
        if let Some(i) = r.current_a.as_mut() {
            i.push(m.current_a);
        }
    }
    Ok(r)
}

/// One tick of a daemon's trace, as far as a capture needs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CaptureSample {
    pub run_id: u32,
    /// The tick k.
    pub sequence: u64,
    /// The parameter generation the tick ran with.
    pub generation: u64,
    /// The loop was in fault (or a fault began) on this tick.
    pub faulted: bool,
    /// The tick had no fresh sample (missed or stale: y is the last one held).
    pub stale: bool,
    pub clamped: bool,
    pub command_v: f64,
    pub displacement_m: f64,
    /// NaN when the samples do not carry the current.
    pub current_a: f64,
}

/// Why a capture ended without its window. All but a change of the parameters by somebody else
/// call for another attempt (a new probe, set again once the loop has settled).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CaptureError {
    #[error("run {run_id} ended before the probe did")]
    RunEnded { run_id: u32 },
    #[error("{batches} trace batch(es) were lost during the probe (this client was too slow)")]
    BatchesLost { batches: u64 },
    #[error("tick {tick} was skipped (an overrun): the probe's ticks must all be there")]
    TickSkipped { tick: u64 },
    #[error("the parameters changed during the probe (generation {seen} instead of {expected}): somebody else set them")]
    ParametersChanged { expected: u64, seen: u64 },
    #[error("the loop went into fault at tick {tick} of run {run_id} during the probe (a recovery ends the probe)")]
    Faulted { run_id: u32, tick: u64 },
}

impl CaptureError {
    /// Whether a new attempt may succeed (after a fault, once the loop has recovered).
    pub fn retry(&self) -> bool {
        !matches!(self, Self::ParametersChanged { .. })
    }
}

/// Collects the ticks a probe played on from a running daemon's trace: from the tick the daemon
/// applied it at (its generation's first tick), for the probe's whole program, in one run, with
/// no trace batch lost. Pure: fed sample by sample.
#[derive(Debug, Clone)]
pub struct Capture {
    program: Vec<f64>,
    generation: u64,
    first_tick: u64,
    run_id: Option<u32>,
    record: LoopRecord,
    stale_ticks: usize,
}

impl Capture {
    /// Capture `probe`, which the daemon applied as `generation` at tick `first_tick`.
    pub fn new(probe: &Program, generation: u64, first_tick: u64) -> Self {
        let n = probe.command_v.len();
        Self {
            program: probe.command_v.clone(),
            generation,
            first_tick,
            run_id: None,
            record: LoopRecord {
                sample_period_s: probe.sample_period_s,
                probe_v: Vec::with_capacity(n),
                command_v: Vec::with_capacity(n),
                displacement_m: Vec::with_capacity(n),
                current_a: Some(Vec::with_capacity(n)),
                clamped: Vec::with_capacity(n),
            },
            stale_ticks: 0,
        }
    }

    /// Ticks captured so far of the probe's total.
    pub fn progress(&self) -> (usize, usize) {
        (self.record.command_v.len(), self.program.len())
    }

    pub fn is_complete(&self) -> bool {
        self.record.command_v.len() == self.program.len()
    }

    /// Feed one tick; `lost_before` trace batches were lost just before it.
    pub fn see(&mut self, s: &CaptureSample, lost_before: u64) -> Result<(), CaptureError> {
        if self.is_complete() {
            return Ok(());
        }
        match self.run_id {
            Some(run_id) if s.run_id != run_id => return Err(CaptureError::RunEnded { run_id }),
            Some(_) if lost_before > 0 => return Err(CaptureError::BatchesLost { batches: lost_before }),
            Some(_) => {}
            None if s.sequence == self.first_tick && s.generation == self.generation => self.run_id = Some(s.run_id),
            None => return Ok(()),
        }
        if s.generation != self.generation {
            return Err(CaptureError::ParametersChanged { expected: self.generation, seen: s.generation });
        }
        if s.faulted {
            return Err(CaptureError::Faulted { run_id: s.run_id, tick: s.sequence });
        }
        let i = self.record.command_v.len();
        // Tick numbers wrap by design (the first tick comes from the daemon's reply).
        let want = self.first_tick.wrapping_add(i as u64);
        if s.sequence != want {
            // An overrun skipped a tick (`daemon.overrun_policy = "skip"`): the law did not step,
            // so the probe no longer lines up with the tick index.
            return Err(CaptureError::TickSkipped { tick: want });
        }
        // A rejected sample (not finite) is held like a missed one: the DFT needs every tick.
        let held = |v: f64, record: &[f64]| if v.is_finite() { v } else { record.last().copied().unwrap_or(0.0) };
        let (command_v, displacement_m) = (held(s.command_v, &self.record.command_v), held(s.displacement_m, &self.record.displacement_m));
        let stale = s.stale || !(s.command_v.is_finite() && s.displacement_m.is_finite());
        self.record.probe_v.push(self.program[i]);
        self.record.command_v.push(command_v);
        self.record.displacement_m.push(displacement_m);
        self.record.clamped.push(s.clamped);
        match self.record.current_a.as_mut() {
            Some(c) if s.current_a.is_finite() => c.push(s.current_a),
            _ => self.record.current_a = None,
        }
        self.stale_ticks += stale as usize;
        Ok(())
    }

    /// The run and first tick of the window, once it began.
    pub fn window(&self) -> Option<(u32, u64)> {
        self.run_id.map(|r| (r, self.first_tick))
    }

    /// Ticks of the window without a fresh sample (missed, stale or rejected: the last value held).
    pub fn stale_ticks(&self) -> usize {
        self.stale_ticks
    }

    pub fn record(&self) -> &LoopRecord {
        &self.record
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::run_on_twin;
    use galfenol_control::excitation::Spectrum;
    use galfenol_control::program::MultisineSegment;
    use galfenol_control::{ControllerKind, NominalModel};

    const T: f64 = 1e-4;

    fn segment(peak_v: f64) -> MultisineSegment {
        MultisineSegment {
            // 0.2 s: the stage's slow pole (122 rad/s) has decayed to e^-24 after the fading-in
            // period.
            period_samples: 2000,
            band_hz: [10.0, 1000.0],
            spectrum: Spectrum::Flat,
            peak_v,
            // Three settling periods: after one, the DOB loop's own transient still leaks 1e-4
            // into the lines (the live probe keeps one: that is far below the noise).
            transient_periods: 3,
            measured_periods: 6,
            seed: 2,
        }
    }

    /// The paper's model without its hysteresis gain: a linear stage.
    fn linear_model() -> NominalModel {
        let mut m = NominalModel::PAPER;
        m.hysteresis.k_h_n_per_a = 0.0;
        m
    }

    /// `kind` with a linear model of the stage (so that, with the linear twin, the whole loop is
    /// linear), playing `probe`.
    fn law(kind: ControllerKind, probe: MultisineSegment) -> ControlLawParams {
        ControlLawParams {
            model: linear_model(),
            excitation: galfenol_control::program::ExcitationParams { multisine: None, loops: None, validation: false },
            probe: Some(probe),
            ..ControlLawParams::design(kind, T)
        }
    }

    /// A linear stage (no hysteresis: K_h = 0) with the lab's amplifier and mechanics, a transport
    /// delay, and `noise_m` of sensor noise.
    fn linear_twin(noise_m: f64) -> TwinParams {
        let mut twin = TwinParams::nominal(&linear_model(), T, 10.0);
        twin.transport_delay_s = 30e-6;
        twin.sensor_noise_rms_m = noise_m;
        twin.seed = 11;
        twin
    }

    /// The same probe played open loop (the `excite` kind, nothing else moving).
    fn open_loop(probe: MultisineSegment, twin: TwinParams) -> Frf {
        let program = Program::probe(&probe, T, 10.0).unwrap();
        let record = run_on_twin(&program, twin).unwrap();
        let (lines, period, first, periods) = measured_window(&program).unwrap();
        estimate(&record.command_v, &record.displacement_m, T, first, period, periods, lines).unwrap()
    }

    #[test]
    fn on_a_linear_stage_the_closed_loop_plant_is_the_open_loop_one_exactly() {
        // Noise-free, a linear loop: whatever the controller does with its feedback, y = G·u at
        // the probe's lines once the loop is periodic. (Not the PID: on this stage, without the
        // hysteresis gain and with a delay, its loop is so lightly damped that it amplifies the
        // 0.5 V probe to a clamped 10 V command and does not settle within the fading-in period.)
        let open = open_loop(segment(0.5), linear_twin(0.0));
        for kind in [ControllerKind::NoComp, ControllerKind::Hob, ControllerKind::HobDob] {
            let record = probe_on_twin(law(kind, segment(0.5)), Reference::zero(), linear_twin(0.0)).unwrap();
            let live = loop_frf(&Program::probe(&segment(0.5), T, 10.0).unwrap(), &record).unwrap();
            for (a, b) in live.plant.lines.iter().zip(&open.lines) {
                let rel = (a.response - b.response).norm() / b.response.norm();
                assert!(rel < 1e-7, "{kind} at {} Hz: closed {} vs open {} ({rel:e})", a.frequency_hz, a.response, b.response);
            }
            // r → y = (r → u)·(u → y), line by line.
            for ((s, p), g) in live.input_sensitivity.lines.iter().zip(&live.process_sensitivity.lines).zip(&live.plant.lines) {
                assert!((s.response * g.response - p.response).norm() <= 1e-9 * p.response.norm());
            }
        }
    }

    #[test]
    fn without_feedback_the_input_sensitivity_is_one_and_with_the_dob_it_is_not() {
        let program = Program::probe(&segment(0.5), T, 10.0).unwrap();
        let nocomp =
            loop_frf(&program, &probe_on_twin(law(ControllerKind::NoComp, segment(0.5)), Reference::zero(), linear_twin(0.0)).unwrap())
                .unwrap();
        assert!(nocomp.input_sensitivity.lines.iter().all(|l| (l.response - 1.0).norm() < 1e-9));
        let hobdob =
            loop_frf(&program, &probe_on_twin(law(ControllerKind::HobDob, segment(0.5)), Reference::zero(), linear_twin(0.0)).unwrap())
                .unwrap();
        // The DOB rejects an input disturbance well inside its 600 Hz band: |S_i| ≪ 1 at the
        // lowest line.
        let low = hobdob.input_sensitivity.lines[0];
        assert!(low.frequency_hz <= 50.0 && low.response.norm() < 0.2, "{} Hz: |S_i| = {}", low.frequency_hz, low.response.norm());
    }

    #[test]
    fn with_noise_the_closed_loop_plant_is_unbiased_within_its_uncertainty() {
        // 2 nm of sensor noise fed back by the DOB: the live estimate and an open-loop one agree
        // within their own standard deviations (the errors-in-variables estimate is consistent;
        // H1 would be biased towards −1/C where the noise dominates).
        let open = open_loop(segment(0.5), linear_twin(2e-9));
        let record = probe_on_twin(law(ControllerKind::HobDob, segment(0.5)), Reference::zero(), linear_twin(2e-9)).unwrap();
        let live = loop_frf(&Program::probe(&segment(0.5), T, 10.0).unwrap(), &record).unwrap();
        let z: Vec<f64> = live
            .plant
            .lines
            .iter()
            .zip(&open.lines)
            .map(|(a, b)| (a.response - b.response).norm() / (a.std * a.std + b.std * b.std).sqrt())
            .collect();
        let beyond = z.iter().filter(|&&z| z > 3.0).count();
        assert!(beyond * 20 <= z.len(), "{beyond} of {} lines beyond 3σ: {z:?}", z.len());
        // And the noise is there: the standard deviations are not zero.
        assert!(live.plant.lines.iter().all(|l| l.std > 0.0));
    }

    #[test]
    fn a_record_shorter_than_the_probe_is_refused() {
        let program = Program::probe(&segment(0.5), T, 10.0).unwrap();
        let mut record = probe_on_twin(law(ControllerKind::Hob, segment(0.5)), Reference::zero(), linear_twin(0.0)).unwrap();
        record.command_v.truncate(10_000);
        assert!(matches!(loop_frf(&program, &record), Err(FrfError::Short { .. })));
    }

    fn sample(run_id: u32, sequence: u64, generation: u64) -> CaptureSample {
        CaptureSample {
            run_id,
            sequence,
            generation,
            faulted: false,
            stale: false,
            clamped: false,
            command_v: sequence as f64,
            displacement_m: 0.0,
            current_a: 1.0,
        }
    }

    fn small_probe() -> Program {
        Program::probe(&MultisineSegment { period_samples: 100, measured_periods: 4, transient_periods: 1, ..segment(0.5) }, T, 10.0)
            .unwrap()
    }

    #[test]
    fn a_capture_starts_at_the_applied_tick_and_keeps_the_probe_aligned() {
        let probe = small_probe();
        let mut c = Capture::new(&probe, 3, 1000);
        for k in 900..1000 {
            c.see(&sample(7, k, 2), 0).unwrap();
        }
        assert_eq!((c.progress().0, c.window()), (0, None));
        for k in 1000..2000 {
            c.see(&sample(7, k, 3), 0).unwrap();
        }
        assert!(c.is_complete());
        assert_eq!(c.window(), Some((7, 1000)));
        assert_eq!(c.record().probe_v, probe.command_v);
        assert_eq!(c.record().command_v[0], 1000.0);
        // Ticks after the window change nothing.
        c.see(&sample(8, 0, 4), 0).unwrap();
        assert_eq!(c.record().command_v.len(), 600);
    }

    #[test]
    fn a_capture_across_the_end_of_the_tick_numbers_wraps_without_a_panic() {
        // The first tick comes from the daemon's reply: u64::MAX − 9 is odd but no crash.
        let probe = small_probe();
        let first = u64::MAX - 9;
        let mut c = Capture::new(&probe, 3, first);
        for i in 0..600u64 {
            c.see(&sample(7, first.wrapping_add(i), 3), 0).unwrap();
        }
        assert!(c.is_complete());
        let mut c = Capture::new(&probe, 3, u64::MAX);
        c.see(&sample(7, u64::MAX, 3), 0).unwrap();
        assert_eq!(c.see(&sample(7, 5, 3), 0), Err(CaptureError::TickSkipped { tick: 0 }));
    }

    #[test]
    fn a_run_that_ends_first_a_lost_batch_or_a_skipped_tick_calls_for_another_attempt() {
        let probe = small_probe();
        let mut c = Capture::new(&probe, 3, 1000);
        for k in 1000..1300 {
            c.see(&sample(7, k, 3), 0).unwrap();
        }
        let e = c.see(&sample(8, 0, 3), 0).unwrap_err();
        assert_eq!(e, CaptureError::RunEnded { run_id: 7 });
        assert!(e.retry());
        let mut c = Capture::new(&probe, 3, 1000);
        c.see(&sample(7, 1000, 3), 0).unwrap();
        let e = c.see(&sample(7, 1200, 3), 2).unwrap_err();
        assert!(e.retry() && e == CaptureError::BatchesLost { batches: 2 });
        // An overrun's skipped tick.
        let mut c = Capture::new(&probe, 3, 1000);
        c.see(&sample(7, 1000, 3), 0).unwrap();
        let e = c.see(&sample(7, 1002, 3), 0).unwrap_err();
        assert!(e.retry() && e == CaptureError::TickSkipped { tick: 1001 });
    }

    #[test]
    fn another_generation_ends_the_measurement_a_fault_calls_for_another_attempt() {
        let probe = small_probe();
        let mut c = Capture::new(&probe, 3, 0);
        c.see(&sample(1, 0, 3), 0).unwrap();
        let e = c.see(&sample(1, 1, 4), 0).unwrap_err();
        assert!(!e.retry() && e == CaptureError::ParametersChanged { expected: 3, seen: 4 });
        let mut c = Capture::new(&probe, 3, 0);
        c.see(&sample(1, 0, 3), 0).unwrap();
        let e = c.see(&CaptureSample { faulted: true, ..sample(1, 1, 3) }, 0).unwrap_err();
        assert!(e.retry() && e == CaptureError::Faulted { run_id: 1, tick: 1 });
        // A rejected sample (NaN) is held and counted.
        let mut c = Capture::new(&probe, 3, 0);
        c.see(&sample(1, 0, 3), 0).unwrap();
        c.see(&CaptureSample { displacement_m: f64::NAN, ..sample(1, 1, 3) }, 0).unwrap();
        assert_eq!((c.record().displacement_m[1], c.stale_ticks()), (0.0, 1));
        // Ticks without the current leave the record without it; stale ticks are counted.
        let mut c = Capture::new(&probe, 3, 0);
        c.see(&CaptureSample { current_a: f64::NAN, stale: true, ..sample(1, 0, 3) }, 0).unwrap();
        assert_eq!((c.record().current_a.is_none(), c.stale_ticks()), (true, 1));
    }
}
