//! The digital twin (DESIGN §5): the "true" stage, which differs from the controller's nominal model.
//!
//! State (I, h, x, v, y, ẏ): İ = (K1·(u + d_u) − I)/τ; ḣ = f(h, sgn(İ·h))·İ; F = K_l·I + K_h·h;
//! ẍ = b0·F − a1·v − a0·x; ÿ = ω_r²(x − y) − 2ζ_r·ω_r·ẏ (the structural mode, when present).
//! The DAC clamps the command before the amplifier, the function-generator disturbance d_u is a
//! voltage added after the DAC, u[k−1] acts for the transport delay and u[k] for the rest of the
//! period; RK4 with substeps ≤ `max_substep_s`, split at the delay edge. The vibrometer adds seeded
//! Gaussian noise. τ = 0 models an amplifier without dynamics (I = K1·u, for the Fig. 6 comparison).
//! Every value is a parameter; the nominal twin is the nominal model with no mode, delay or noise.
//! This module never reads a clock or does I/O, and `advance()` never allocates.

use galfenol_control::model::{AmplifierParams, BoucWenParams, MechanicsParams, NominalModel, sgn};
use galfenol_control::power::FixedPower;
use galfenol_control::reference::{MAX_SINES, Sines};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::f64::consts::PI;

/// A lightly damped structural mode in series with the output, unity DC gain.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StructuralMode {
    /// f_r in Hz.
    pub frequency_hz: f64,
    /// ζ_r (dimensionless).
    pub damping: f64,
}

/// Everything the twin is made of.
#[derive(Debug, Clone, PartialEq)]
pub struct TwinParams {
    /// The period between samples (the controller's T), in s.
    pub sample_period_s: f64,
    pub amplifier: AmplifierParams,
    pub hysteresis: BoucWenParams,
    pub mechanics: MechanicsParams,
    pub structural_mode: Option<StructuralMode>,
    /// How long u[k−1] still acts after t_k, in s (0 ≤ delay < T).
    pub transport_delay_s: f64,
    /// Longest RK4 substep, in s.
    pub max_substep_s: f64,
    /// DAC range ±limit, in V.
    pub dac_limit_v: f64,
    /// Voltage disturbance d_u(t) added after the DAC (a sum of sines, in V).
    pub disturbance_v: Sines,
    /// Vibrometer noise, rms in m (0 for a noise-free sensor).
    pub sensor_noise_rms_m: f64,
    /// Seed of the noise generator: the same seed gives the same run.
    pub seed: u64,
}

impl TwinParams {
    /// The nominal twin: exactly the controller's model, no mode, no delay, no noise, no disturbance.
    pub fn nominal(model: &NominalModel, sample_period_s: f64, dac_limit_v: f64) -> Self {
        Self {
            sample_period_s,
            amplifier: model.amplifier,
            hysteresis: model.hysteresis,
            mechanics: model.mechanics,
            structural_mode: None,
            transport_delay_s: 0.0,
            max_substep_s: 25e-6,
            dac_limit_v,
            disturbance_v: Sines::zero(),
            sensor_noise_rms_m: 0.0,
            seed: 0,
        }
    }
}

/// Why a twin cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TwinError {
    /// A parameter is out of its physical range; the message names it.
    #[error("twin parameter `{name}` = {value} is invalid: {reason}")]
    BadParameter { name: &'static str, value: f64, reason: &'static str },
}

/// One vibrometer sample at t_k, taken before u[k] acts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// k.
    pub tick: u64,
    /// y_meas[k] = y(t_k) + n[k], in m.
    pub displacement_m: f64,
    /// y(t_k) without sensor noise, in m.
    pub true_displacement_m: f64,
    /// The galfenol current I(t_k), in A.
    pub current_a: f64,
}

/// A command taking effect within a period (see [`Twin::advance_span`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Switch {
    /// When it takes effect, in s after the period's start t_k.
    pub offset_s: f64,
    /// The command in V, before the DAC clamp.
    pub command_v: f64,
}

/// Most distinct outputs one [`PeriodRecord`] keeps (more are merged into the last slot).
pub const RECORD_OUTPUTS: usize = 4;

/// How long each DAC output was applied within one period: the twin's per-period record.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PeriodRecord {
    /// (DAC output in V, time applied in s), in the order applied.
    pub outputs: [(f64, f64); RECORD_OUTPUTS],
    pub count: usize,
}

impl PeriodRecord {
    fn add(&mut self, output_v: f64, duration_s: f64) {
        match self.count {
            n if n > 0 && self.outputs[n - 1].0 == output_v => self.outputs[n - 1].1 += duration_s,
            n if n < RECORD_OUTPUTS => {
                self.outputs[n] = (output_v, duration_s);
                self.count += 1;
            }
            n => {
                // Beyond the slots: the last slot's output becomes the newest one.
                self.outputs[n - 1].0 = output_v;
                self.outputs[n - 1].1 += duration_s;
            }
        }
    }

    /// The outputs applied, in order.
    pub fn outputs(&self) -> &[(f64, f64)] {
        &self.outputs[..self.count]
    }

    /// How long `output_v` was applied within the period, in s.
    pub fn applied_s(&self, output_v: f64) -> f64 {
        self.outputs().iter().filter(|o| o.0 == output_v).map(|o| o.1).sum()
    }
}

const I: usize = 0;
const H: usize = 1;
const X: usize = 2;
const V: usize = 3;
const Y: usize = 4;
const YD: usize = 5;

type State = [f64; 6];

/// The digital twin of DESIGN §5.
#[derive(Debug, Clone)]
pub struct Twin {
    p: TwinParams,
    state: State,
    /// u[k−1] after the DAC clamp, acting during the transport delay.
    held_v: f64,
    tick: u64,
    noise_m: f64,
    rng: ChaCha8Rng,
    normal: Option<Normal<f64>>,
    /// (substeps, substep length) of the delay segment and of the rest of the period.
    segments: [(u32, f64); 2],
    mode_omega_rad_s: f64,
    /// Offsets from t_k of every RK4 stage time of one period (start, middle, end of each substep)
    /// with the disturbance's rotations (cos ω·o, sin ω·o) per sine, fixed at construction.
    stage_rotations: Vec<[(f64, f64); MAX_SINES]>,
    /// d_u at those stage times for the period being integrated (filled by `advance`, no allocation).
    stage_disturbance_v: Vec<f64>,
    /// |h|^n of the true hysteresis (one per RK4 stage, the twin's dominant cost).
    power: FixedPower,
    /// Time integrated by `advance_span` so far, in s (the disturbance's clock on that path).
    span_clock_s: f64,
}

fn check(name: &'static str, value: f64, ok: bool, reason: &'static str) -> Result<(), TwinError> {
    if ok && value.is_finite() { Ok(()) } else { Err(TwinError::BadParameter { name, value, reason }) }
}

impl Twin {
    pub fn new(p: TwinParams) -> Result<Self, TwinError> {
        let t = p.sample_period_s;
        check("sample_period_s", t, t > 0.0, "must be > 0")?;
        check("amplifier.time_constant_s", p.amplifier.time_constant_s, p.amplifier.time_constant_s >= 0.0, "must be >= 0")?;
        check("hysteresis.n", p.hysteresis.n, p.hysteresis.n > 0.0, "must be > 0")?;
        check(
            "transport_delay_s",
            p.transport_delay_s,
            (0.0..t).contains(&p.transport_delay_s),
            "must be >= 0 and below the sample period",
        )?;
        check("max_substep_s", p.max_substep_s, p.max_substep_s > 0.0, "must be > 0")?;
        check("dac_limit_v", p.dac_limit_v, p.dac_limit_v > 0.0, "must be > 0")?;
        check("sensor_noise_rms_m", p.sensor_noise_rms_m, p.sensor_noise_rms_m >= 0.0, "must be >= 0")?;
        if let Some(m) = p.structural_mode {
            check("structural_mode.frequency_hz", m.frequency_hz, m.frequency_hz > 0.0, "must be > 0")?;
            check("structural_mode.damping", m.damping, m.damping >= 0.0, "must be >= 0")?;
        }
        let split = |len: f64| {
            if len <= 0.0 {
                (0, 0.0)
            } else {
                let n = (len / p.max_substep_s).ceil().max(1.0) as u32;
                (n, len / n as f64)
            }
        };
        let segments = [split(p.transport_delay_s), split(t - p.transport_delay_s)];
        let normal = (p.sensor_noise_rms_m > 0.0).then(|| Normal::new(0.0, p.sensor_noise_rms_m).expect("validated above"));
        let mode_omega_rad_s = p.structural_mode.map_or(0.0, |m| 2.0 * PI * m.frequency_hz);
        let mut offsets = Vec::new();
        let mut start = 0.0;
        for (n, dt) in segments {
            for _ in 0..n {
                offsets.extend([start, start + 0.5 * dt, start + dt]);
                start += dt;
            }
        }
        let stage_rotations: Vec<_> = offsets
            .iter()
            .map(|&o| {
                let mut r = [(1.0, 0.0); MAX_SINES];
                for (r, c) in r.iter_mut().zip(p.disturbance_v.sines()) {
                    let (sin, cos) = (2.0 * PI * c.frequency_hz * o).sin_cos();
                    *r = (cos, sin);
                }
                r
            })
            .collect();
        let stage_disturbance_v = vec![0.0; offsets.len()];
        let mut twin = Self {
            stage_rotations,
            stage_disturbance_v,
            state: [0.0; 6],
            held_v: 0.0,
            tick: 0,
            noise_m: 0.0,
            rng: ChaCha8Rng::seed_from_u64(p.seed),
            normal,
            segments,
            mode_omega_rad_s,
            power: FixedPower::new(p.hysteresis.n),
            span_clock_s: 0.0,
            p,
        };
        twin.draw_noise();
        Ok(twin)
    }

    pub fn params(&self) -> &TwinParams {
        &self.p
    }

    fn draw_noise(&mut self) {
        self.noise_m = match &self.normal {
            Some(n) => n.sample(&mut self.rng),
            None => 0.0,
        };
    }

    /// The sample of tick k, taken before u[k] acts. Calling it again returns the same sample.
    pub fn measurement(&self) -> Measurement {
        let y = self.sensed_displacement_m();
        Measurement { tick: self.tick, displacement_m: y + self.noise_m, true_displacement_m: y, current_a: self.state[I] }
    }

    /// y(t_k), what the vibrometer sees of the stage at tick k without its noise (after the
    /// structural mode, when there is one), in m: the measurement's `true_displacement_m`.
    pub fn sensed_displacement_m(&self) -> f64 {
        if self.p.structural_mode.is_some() { self.state[Y] } else { self.state[X] }
    }

    /// n[k], the vibrometer noise of tick k's sample, in m (0 without noise): the measurement's
    /// `displacement_m` is `sensed_displacement_m() + sensor_noise_m()`.
    pub fn sensor_noise_m(&self) -> f64 {
        self.noise_m
    }

    /// The I/O process lost the actuation stream: the DAC now outputs 0 V (the next period's delay
    /// segment sees 0 V instead of the last command).
    pub fn apply_safe_state(&mut self) {
        self.held_v = 0.0;
    }

    /// The sample period in ns.
    pub fn period_ns(&self) -> u64 {
        (self.p.sample_period_s * 1e9).round() as u64
    }

    /// The tick the next measurement belongs to.
    pub fn tick(&self) -> u64 {
        self.tick
    }

    /// The true stage displacement x (before the structural mode) in m.
    pub fn stage_displacement_m(&self) -> f64 {
        self.state[X]
    }

    /// The true hysteresis state h in A.
    pub fn hysteresis_state_a(&self) -> f64 {
        self.state[H]
    }

    /// The state derivative with amplifier input `amplifier_v` (DAC output plus disturbance).
    #[inline]
    fn derivative(&self, s: &State, amplifier_v: f64) -> State {
        let current_rate = (self.p.amplifier.gain_a_per_v * amplifier_v - s[I]) / self.p.amplifier.time_constant_s;
        self.mechanics_derivative(s, current_rate)
    }

    #[inline]
    fn mechanics_derivative(&self, s: &State, current_rate: f64) -> State {
        let p = &self.p;
        let bw = &p.hysteresis;
        let h_rate = bw.shape_from_power(self.power.of(s[H]), sgn(current_rate * s[H])) * current_rate;
        let force = bw.force_n(s[I], s[H]);
        let m = &p.mechanics;
        let mut d = [current_rate, h_rate, s[V], m.b0 * force - m.a1 * s[V] - m.a0 * s[X], 0.0, 0.0];
        if let Some(mode) = p.structural_mode {
            let w = self.mode_omega_rad_s;
            d[Y] = s[YD];
            d[YD] = w * w * (s[X] - s[Y]) - 2.0 * mode.damping * w * s[YD];
        }
        d
    }

    /// One RK4 step of length `dt` of ṡ = f(s, d) with the time-dependent input d at the start,
    /// middle and end of the step.
    #[inline]
    fn rk4(s: &State, dt: f64, inputs: [f64; 3], f: impl Fn(&State, f64) -> State) -> State {
        let add = |a: &State, k: &State, c: f64| -> State { std::array::from_fn(|i| a[i] + c * k[i]) };
        let k1 = f(s, inputs[0]);
        let k2 = f(&add(s, &k1, 0.5 * dt), inputs[1]);
        let k3 = f(&add(s, &k2, 0.5 * dt), inputs[1]);
        let k4 = f(&add(s, &k3, dt), inputs[2]);
        std::array::from_fn(|i| s[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]))
    }

    /// Static amplifier (τ = 0): the current follows K1·(u + d_u) sampled at each substep start; h
    /// crosses the current jump along dh/dI = f (RK4, 8 substeps), the rest is integrated with the
    /// current held over the substep.
    fn static_amplifier_substep(&self, s: &State, amplifier_v: f64, dt: f64) -> State {
        let p = &self.p;
        let target = p.amplifier.gain_a_per_v * amplifier_v;
        let mut s = *s;
        let di = target - s[I];
        if di != 0.0 {
            let step = di / 8.0;
            let g = |h: f64| p.hysteresis.shape_from_power(self.power.of(h), sgn(di * h));
            for _ in 0..8 {
                let h = s[H];
                let k1 = g(h);
                let k2 = g(h + 0.5 * step * k1);
                let k3 = g(h + 0.5 * step * k2);
                let k4 = g(h + step * k3);
                s[H] = h + step / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
            }
            s[I] = target;
        }
        Self::rk4(&s, dt, [0.0; 3], |st, _| self.mechanics_derivative(st, 0.0))
    }

    /// Fill `stage_disturbance_v` for the period starting at `t_s`: one `sin_cos` per sine, the
    /// stage times by rotation.
    fn fill_disturbance(&mut self, t_s: f64) {
        let sines = self.p.disturbance_v.sines();
        if sines.is_empty() {
            return;
        }
        let mut base = [(0.0, 0.0); MAX_SINES];
        for (b, c) in base.iter_mut().zip(sines) {
            *b = (2.0 * PI * c.frequency_hz * t_s + c.phase_rad).sin_cos();
        }
        for (value, rotation) in self.stage_disturbance_v.iter_mut().zip(&self.stage_rotations) {
            *value = sines.iter().zip(&base).zip(rotation).map(|((c, &(sin, cos)), &(cr, sr))| c.amplitude * (sin * cr + cos * sr)).sum();
        }
    }

    /// The DAC output for a command: clamped to the range, 0 V for a non-finite one.
    fn dac_v(&self, command_v: f64) -> f64 {
        let limit = self.p.dac_limit_v;
        if command_v.is_finite() { command_v.clamp(-limit, limit) } else { 0.0 }
    }

    /// d_u at `t_s` (one `sin` per sine; the wall-clock path, whose stage times vary per period).
    fn disturbance_at_v(&self, t_s: f64) -> f64 {
        self.p.disturbance_v.sines().iter().map(|c| c.amplitude * (2.0 * PI * c.frequency_hz * t_s + c.phase_rad).sin()).sum()
    }

    /// Integrate a span of `duration_s` from the twin's span clock (wall-clock I/O: the span
    /// between two sample instants) with the command changing at given instants: the DAC holds
    /// its last output until the first switch, then each switch's command (V, before the DAC
    /// clamp) from its offset (s from the span's start, ascending, within [0, duration]) until
    /// the next. The twin's own transport delay is not applied here: the caller (a wall-clock
    /// I/O device) has put every delay into the offsets. Draws the noise of the next sample and
    /// says how long each output was applied. Lockstep uses `advance` (bit for bit the
    /// reference model); a twin is driven by one of the two, never both.
    pub fn advance_span(&mut self, duration_s: f64, switches: &[Switch]) -> PeriodRecord {
        let mut record = PeriodRecord::default();
        let mut s = self.state;
        let mut output_v = self.held_v;
        let mut from_s = 0.0;
        for i in 0..=switches.len() {
            let (until_s, next_v) = match switches.get(i) {
                Some(w) => (w.offset_s.clamp(from_s, duration_s), Some(self.dac_v(w.command_v))),
                None => (duration_s, None),
            };
            let len = until_s - from_s;
            if len > 0.0 {
                let n = (len / self.p.max_substep_s).ceil().max(1.0) as u32;
                let dt = len / n as f64;
                for j in 0..n {
                    let start = self.span_clock_s + from_s + j as f64 * dt;
                    let d = [self.disturbance_at_v(start), self.disturbance_at_v(start + 0.5 * dt), self.disturbance_at_v(start + dt)];
                    let inputs = [output_v + d[0], output_v + d[1], output_v + d[2]];
                    s = if self.p.amplifier.time_constant_s > 0.0 {
                        Self::rk4(&s, dt, inputs, |st, u| self.derivative(st, u))
                    } else {
                        self.static_amplifier_substep(&s, inputs[0], dt)
                    };
                }
                record.add(output_v, len);
            }
            from_s = until_s;
            if let Some(v) = next_v {
                output_v = v;
            }
        }
        self.state = s;
        self.held_v = output_v;
        self.span_clock_s += duration_s.max(0.0);
        self.tick += 1;
        self.draw_noise();
        record
    }

    /// The DAC output the next period starts with, in V.
    pub fn held_output_v(&self) -> f64 {
        self.held_v
    }

    /// Integrate one period [t_k, t_k+1) with command u[k] (V, before the DAC clamp), then draw the
    /// noise of sample k+1.
    pub fn advance(&mut self, command_v: f64) {
        let dac_v = self.dac_v(command_v);
        self.fill_disturbance(self.tick as f64 * self.p.sample_period_s);
        let mut s = self.state;
        let mut stage = 0;
        for (segment, (n, dt)) in self.segments.into_iter().enumerate() {
            let held = if segment == 0 { self.held_v } else { dac_v };
            for _ in 0..n {
                let d = &self.stage_disturbance_v[stage..stage + 3];
                let inputs = [held + d[0], held + d[1], held + d[2]];
                s = if self.p.amplifier.time_constant_s > 0.0 {
                    Self::rk4(&s, dt, inputs, |st, u| self.derivative(st, u))
                } else {
                    self.static_amplifier_substep(&s, inputs[0], dt)
                };
                stage += 3;
            }
        }
        self.state = s;
        self.held_v = dac_v;
        self.tick += 1;
        self.draw_noise();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use galfenol_control::reference::Sine;

    fn nominal() -> TwinParams {
        TwinParams::nominal(&NominalModel::PAPER, 1e-4, 100.0)
    }

    #[test]
    fn dc_gain_with_a_constant_command() {
        // A constant 1 V: I → K1 = 0.2 A, x → G_s(0)·F. F includes the hysteresis state, which the
        // forward model gives; check F against K_l·I + K_h·h and x against G_s(0)·F.
        let mut twin = Twin::new(nominal()).unwrap();
        for _ in 0..20_000 {
            twin.advance(1.0);
        }
        let m = twin.measurement();
        assert!((m.current_a - 0.2).abs() < 1e-9, "I = {}", m.current_a);
        let force = BoucWenParams::TABLE_1.force_n(m.current_a, twin.hysteresis_state_a());
        assert!((m.displacement_m - force * MechanicsParams::PAPER.dc_gain_m_per_n()).abs() < 1e-12);
    }

    #[test]
    fn same_seed_same_noise_other_seed_other_noise() {
        let mut p = nominal();
        p.sensor_noise_rms_m = 2e-9;
        p.seed = 7;
        let run = |p: TwinParams| {
            let mut t = Twin::new(p).unwrap();
            (0..1000)
                .map(|_| {
                    let y = t.measurement().displacement_m;
                    t.advance(0.0);
                    y
                })
                .collect::<Vec<_>>()
        };
        let a = run(p.clone());
        assert_eq!(a, run(p.clone()));
        let rms = (a.iter().map(|v| v * v).sum::<f64>() / a.len() as f64).sqrt();
        assert!((rms / 2e-9 - 1.0).abs() < 0.1, "rms {rms}");
        p.seed = 8;
        assert_ne!(a, run(p));
    }

    #[test]
    fn dac_clamps_before_the_amplifier() {
        let mut p = nominal();
        p.dac_limit_v = 2.0;
        let mut twin = Twin::new(p).unwrap();
        for _ in 0..20_000 {
            twin.advance(50.0);
        }
        assert!((twin.measurement().current_a - 0.4).abs() < 1e-9);
    }

    #[test]
    fn transport_delay_holds_the_previous_command() {
        // With a 20 µs delay the first period sees 0 V for 20 µs: less current than without.
        let mut delayed = nominal();
        delayed.transport_delay_s = 20e-6;
        let mut a = Twin::new(delayed).unwrap();
        let mut b = Twin::new(nominal()).unwrap();
        a.advance(1.0);
        b.advance(1.0);
        let (ia, ib) = (a.measurement().current_a, b.measurement().current_a);
        // İ ≈ K1·u/τ at the start: the delayed twin misses about 20 µs of it.
        let expected = ib * (80e-6 / 100e-6);
        assert!((ia - expected).abs() < 0.05 * ib, "{ia} vs {expected}");
    }

    /// |y/x| of the mode for a sine command at `f_hz`, sampled at 100 kHz, in steady state.
    fn mode_gain(f_hz: f64) -> f64 {
        let mut p = nominal();
        p.structural_mode = Some(StructuralMode { frequency_hz: 1800.0, damping: 0.04 });
        p.max_substep_s = 2.5e-6;
        p.sample_period_s = 1e-5;
        let mut twin = Twin::new(p).unwrap();
        let (mut peak_x, mut peak_y) = (0.0f64, 0.0f64);
        for k in 0..20_000 {
            let t = k as f64 * 1e-5;
            twin.advance(10.0 * (2.0 * PI * f_hz * t).sin());
            if k > 10_000 {
                // Remove the slow drift of the hysteretic mean by looking at the 1 ms differences.
                peak_x = peak_x.max(twin.stage_displacement_m().abs());
                peak_y = peak_y.max(twin.measurement().displacement_m.abs());
            }
        }
        peak_y / peak_x
    }

    #[test]
    fn structural_mode_resonates_at_its_frequency() {
        // ω_r²/(s² + 2ζω_r s + ω_r²): |·| = 1/(2ζ) = 12.5 at f_r, 1/|1 − 0.25 + 0.04j| ≈ 1.33 at f_r/2.
        let at_resonance = mode_gain(1800.0);
        let below = mode_gain(900.0);
        assert!((at_resonance / 12.5 - 1.0).abs() < 0.1, "gain at f_r {at_resonance}");
        assert!((below / 1.333 - 1.0).abs() < 0.1, "gain at f_r/2 {below}");
    }

    #[test]
    fn disturbance_voltage_moves_the_stage() {
        let mut p = nominal();
        p.disturbance_v = Sines::new(&[Sine { amplitude: 0.4, frequency_hz: 15.0, phase_rad: 0.0 }]).unwrap();
        let mut twin = Twin::new(p).unwrap();
        let mut peak: f64 = 0.0;
        for _ in 0..5000 {
            twin.advance(0.0);
            peak = peak.max(twin.measurement().displacement_m.abs());
        }
        assert!(peak > 1e-8, "peak {peak}");
    }

    #[test]
    fn rejects_bad_parameters() {
        let mut p = nominal();
        p.transport_delay_s = 2e-4;
        assert!(matches!(Twin::new(p).unwrap_err(), TwinError::BadParameter { name: "transport_delay_s", .. }));
        let mut p = nominal();
        p.hysteresis.n = 0.0;
        assert!(matches!(Twin::new(p).unwrap_err(), TwinError::BadParameter { name: "hysteresis.n", .. }));
    }

    #[test]
    fn a_span_switching_at_the_transport_delay_is_advance() {
        // One switch at the delay edge is the fixed-period model: same substeps, same state.
        let mut p = nominal();
        p.transport_delay_s = 20e-6;
        p.structural_mode = Some(StructuralMode { frequency_hz: 1800.0, damping: 0.04 });
        let (mut a, mut b) = (Twin::new(p.clone()).unwrap(), Twin::new(p).unwrap());
        for k in 0..2000 {
            let u = 5.0 * (k as f64 * 0.01).sin();
            a.advance(u);
            let r = b.advance_span(1e-4, &[Switch { offset_s: 20e-6, command_v: u }]);
            assert!((r.outputs().iter().map(|o| o.1).sum::<f64>() - 1e-4).abs() < 1e-15);
        }
        let (ma, mb) = (a.measurement(), b.measurement());
        assert!((ma.displacement_m - mb.displacement_m).abs() <= 1e-12 * ma.displacement_m.abs().max(1e-12), "{ma:?} {mb:?}");
        assert_eq!(ma.current_a, mb.current_a);
    }

    #[test]
    fn a_later_switch_applies_the_old_command_longer() {
        // u steps 0 → 1 V: switching at 60 µs instead of 20 µs gives less current, by the
        // charge missed in those 40 µs (İ ≈ K1·u/τ at the start).
        let mut p = nominal();
        p.transport_delay_s = 20e-6;
        let (mut early, mut late) = (Twin::new(p.clone()).unwrap(), Twin::new(p).unwrap());
        let r_early = early.advance_span(1e-4, &[Switch { offset_s: 20e-6, command_v: 1.0 }]);
        let r_late = late.advance_span(1e-4, &[Switch { offset_s: 60e-6, command_v: 1.0 }]);
        assert!((r_early.applied_s(1.0) - 80e-6).abs() < 1e-15 && (r_late.applied_s(1.0) - 40e-6).abs() < 1e-15);
        assert!((r_late.applied_s(0.0) - 60e-6).abs() < 1e-15);
        let (ie, il) = (early.measurement().current_a, late.measurement().current_a);
        assert!((il / ie - 0.5).abs() < 0.02, "{il} vs {ie}");
        // No switch: the DAC holds its output for the whole period.
        let r = late.advance_span(1e-4, &[]);
        assert_eq!(r.outputs(), &[(1.0, 1e-4)]);
    }

    #[test]
    fn record_merges_beyond_its_slots() {
        let mut twin = Twin::new(nominal()).unwrap();
        let switches: Vec<Switch> = (1..=6).map(|i| Switch { offset_s: i as f64 * 10e-6, command_v: i as f64 }).collect();
        let r = twin.advance_span(1e-4, &switches);
        assert_eq!(r.count, RECORD_OUTPUTS);
        assert!((r.outputs().iter().map(|o| o.1).sum::<f64>() - 1e-4).abs() < 1e-15);
        assert_eq!(r.outputs()[RECORD_OUTPUTS - 1].0, 6.0);
        assert_eq!(twin.held_output_v(), 6.0);
    }

    #[test]
    fn spans_of_any_length_add_up() {
        // Two half periods with the same command are one period (the integrator is exact to
        // rounding for a constant input); the disturbance follows the span clock.
        let mut p = nominal();
        p.disturbance_v = Sines::new(&[Sine { amplitude: 0.4, frequency_hz: 15.0, phase_rad: 0.0 }]).unwrap();
        let (mut whole, mut halves) = (Twin::new(p.clone()).unwrap(), Twin::new(p).unwrap());
        for _ in 0..500 {
            whole.advance_span(1e-4, &[Switch { offset_s: 0.0, command_v: 2.0 }]);
            halves.advance_span(0.5e-4, &[Switch { offset_s: 0.0, command_v: 2.0 }]);
            halves.advance_span(0.5e-4, &[]);
        }
        let (a, b) = (whole.stage_displacement_m(), halves.stage_displacement_m());
        assert!((a - b).abs() < 1e-6 * a.abs(), "{a} vs {b}");
    }

    #[test]
    fn static_amplifier_tracks_the_command_instantly() {
        let mut p = nominal();
        p.amplifier.time_constant_s = 0.0;
        let mut twin = Twin::new(p).unwrap();
        twin.advance(1.0);
        assert!((twin.measurement().current_a - 0.2).abs() < 1e-15);
    }
}
