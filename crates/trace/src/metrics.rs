//! The metrics of DESIGN §6 from one run (and, for command noise, its noise-free twin run).
//!
//! One definition, two ways in: [`metrics`] over stored rows, and [`MetricsAccumulator`] fed row
//! by row (the daemon does not keep a run's rows in memory). Pure; nothing else.

use crate::row::TraceRow;

/// One row of the results table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Metrics {
    /// max |x_d(t_k) − y_meas[k]| over the window, in µm (as the paper measured).
    pub max_error_um: f64,
    /// max |x_d(t_k) − y(t_k)| over the window against the noise-free position, in µm (NaN if no
    /// row of the run had a true position).
    pub max_error_true_um: f64,
    /// rms(u_noisy − u_clean) over the window, in V (0 without a clean run).
    pub command_noise_v_rms: f64,
    /// max |u_c| over the whole run, in V.
    pub peak_command_v: f64,
    /// Samples where the clamp changed the command, over the whole run.
    pub clamped_samples: u64,
}

/// Tick times are k·T: a window's edges allow this much rounding, s.
pub const WINDOW_EPS_S: f64 = 1e-9;

/// Whether tick time `t_s` is inside `window_s` (edges widened by [`WINDOW_EPS_S`]).
pub fn in_window(t_s: f64, window_s: [f64; 2]) -> bool {
    t_s >= window_s[0] - WINDOW_EPS_S && t_s <= window_s[1] + WINDOW_EPS_S
}

/// The metrics of a run, fed one row at a time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MetricsAccumulator {
    window_s: [f64; 2],
    max_error_m: f64,
    max_error_true_m: f64,
    any_true: bool,
    noise_sum_v2: f64,
    noise_rows: u64,
    peak_command_v: f64,
    clamped_samples: u64,
}

impl MetricsAccumulator {
    pub fn new(window_s: [f64; 2]) -> Self {
        Self {
            window_s,
            max_error_m: 0.0,
            max_error_true_m: 0.0,
            any_true: false,
            noise_sum_v2: 0.0,
            noise_rows: 0,
            peak_command_v: 0.0,
            clamped_samples: 0,
        }
    }

    /// Add one row of the run; `clean` is the same tick of the noise-free run, if there is one.
    pub fn add(&mut self, r: &TraceRow, clean: Option<&TraceRow>) {
        let s = &r.signals;
        self.peak_command_v = self.peak_command_v.max(s.command_v.abs());
        self.clamped_samples += u64::from(r.clamped);
        self.any_true |= !s.true_m.is_nan();
        if !in_window(r.t_s, self.window_s) {
            return;
        }
        // f64::max ignores NaN: ticks without a true position do not count.
        self.max_error_m = self.max_error_m.max(s.error_m().abs());
        self.max_error_true_m = self.max_error_true_m.max(s.true_error_m().abs());
        if let Some(c) = clean {
            self.noise_sum_v2 += (s.command_v - c.signals.command_v).powi(2);
            self.noise_rows += 1;
        }
    }

    pub fn finish(&self) -> Metrics {
        Metrics {
            max_error_um: self.max_error_m * 1e6,
            max_error_true_um: if self.any_true { self.max_error_true_m * 1e6 } else { f64::NAN },
            command_noise_v_rms: if self.noise_rows == 0 { 0.0 } else { (self.noise_sum_v2 / self.noise_rows as f64).sqrt() },
            peak_command_v: self.peak_command_v,
            clamped_samples: self.clamped_samples,
        }
    }
}

/// Metrics of `run`; `clean` is the same run without sensor noise, if there was noise.
pub fn metrics(run: &[TraceRow], clean: Option<&[TraceRow]>, window_s: [f64; 2]) -> Metrics {
    let mut acc = MetricsAccumulator::new(window_s);
    match clean {
        Some(clean) => run.iter().zip(clean).for_each(|(r, c)| acc.add(r, Some(c))),
        None => run.iter().for_each(|r| acc.add(r, None)),
    }
    acc.finish()
}

#[cfg(test)]
mod tests {
    use super::*;
    use galfenol_bus::telemetry::TickSignals;

    fn row(t: f64, x: f64, y: f64, u: f64) -> TraceRow {
        TraceRow {
            t_s: t,
            signals: TickSignals { reference_m: x, measured_m: y, true_m: y * 0.5, command_v: u, ..Default::default() },
            clamped: u > 9.0,
        }
    }

    #[test]
    fn metrics_respect_the_window() {
        let run = vec![row(0.0, 1e-6, 0.0, 10.0), row(0.1, 1e-6, 0.9e-6, 1.0), row(0.2, 1e-6, 0.8e-6, -2.0), row(0.3, 0.0, 5e-6, 0.0)];
        let clean = vec![row(0.0, 0.0, 0.0, 10.0), row(0.1, 0.0, 0.0, 0.0), row(0.2, 0.0, 0.0, -1.0), row(0.3, 0.0, 0.0, 0.0)];
        let m = metrics(&run, Some(&clean), [0.1, 0.2]);
        assert!((m.max_error_um - 0.2).abs() < 1e-9);
        assert!((m.max_error_true_um - 0.6).abs() < 1e-9);
        assert!((m.command_noise_v_rms - 1.0).abs() < 1e-12);
        assert_eq!(m.peak_command_v, 10.0);
        assert_eq!(m.clamped_samples, 1);
    }

    #[test]
    fn a_run_without_true_positions_has_no_true_error() {
        let mut r = row(0.1, 1e-6, 0.0, 0.0);
        r.signals.true_m = f64::NAN;
        let m = metrics(&[r], None, [0.0, 1.0]);
        assert!(m.max_error_true_um.is_nan());
        assert!((m.max_error_um - 1.0).abs() < 1e-9);
        // A stale tick (NaN) among good ones does not hide the others' true error.
        let good = row(0.2, 1e-6, 0.0, 0.0);
        let m = metrics(&[r, good], None, [0.0, 1.0]);
        assert!((m.max_error_true_um - 1.0).abs() < 1e-9);
    }
}

/// One period of a run that learns (DESIGN §9): its figures over exactly one period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeriodFigures {
    /// 0 for the first learned period.
    pub index: u64,
    /// t of its first tick, s.
    pub start_s: f64,
    /// max and rms |x_d − y_meas|, m.
    pub max_error_m: f64,
    pub rms_error_m: f64,
    /// max |x_d − y_true|, m (NaN without a true position).
    pub max_error_true_m: f64,
    /// Ticks the clamp acted on.
    pub clamped: u64,
}

/// The figures of every complete period of `period` ticks from tick `start_tick` (the learning
/// schedule), row k being tick k.
pub fn per_period(rows: &[TraceRow], start_tick: u64, period: usize) -> Vec<PeriodFigures> {
    let start = usize::try_from(start_tick).unwrap_or(usize::MAX);
    if period == 0 || start >= rows.len() {
        return Vec::new();
    }
    rows[start..]
        .chunks_exact(period)
        .enumerate()
        .map(|(i, chunk)| {
            let mut f = PeriodFigures {
                index: i as u64,
                start_s: chunk[0].t_s,
                max_error_m: 0.0,
                rms_error_m: 0.0,
                max_error_true_m: f64::NAN,
                clamped: 0,
            };
            let mut sum_sq = 0.0;
            for r in chunk {
                let e = r.signals.error_m();
                sum_sq += e * e;
                f.max_error_m = f.max_error_m.max(e.abs());
                // NaN.max(x) is x: NaN stays only if no row has a true position.
                f.max_error_true_m = f.max_error_true_m.max(r.signals.true_error_m().abs());
                f.clamped += u64::from(r.clamped);
            }
            f.rms_error_m = (sum_sq / period as f64).sqrt();
            f
        })
        .collect()
}
