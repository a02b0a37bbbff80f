//! The metrics of DESIGN §6 from one run (and, for command noise, its noise-free twin run).
//!
//! Pure functions of traces; nothing else.

use crate::lockstep::TraceRow;

/// One row of the results table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Metrics {
    /// max |x_d(t_k) − y_meas[k]| over the window, in µm (as the paper measured).
    pub max_error_um: f64,
    /// max |x_d(t_k) − y(t_k)| over the window against the noise-free position, in µm.
    pub max_error_true_um: f64,
    /// rms(u_noisy − u_clean) over the window, in V (0 without a clean run).
    pub command_noise_v_rms: f64,
    /// max |u_c| over the whole run, in V.
    pub peak_command_v: f64,
    /// Samples where the clamp changed the command, over the whole run.
    pub clamped_samples: u64,
}

fn in_window(t_s: f64, window_s: [f64; 2]) -> bool {
    // Tick times are k·T, so allow for rounding at both edges.
    let eps = 1e-9;
    t_s >= window_s[0] - eps && t_s <= window_s[1] + eps
}

/// Metrics of `run`; `clean` is the same run without sensor noise, if there was noise.
pub fn metrics(run: &[TraceRow], clean: Option<&[TraceRow]>, window_s: [f64; 2]) -> Metrics {
    let window = || run.iter().filter(|r| in_window(r.t_s, window_s));
    let max_error_m = window().map(|r| (r.reference_m - r.measured_m).abs()).fold(0.0, f64::max);
    let max_error_true_m = window().map(|r| (r.reference_m - r.true_m).abs()).fold(0.0, f64::max);
    let command_noise_v_rms = clean.map_or(0.0, |clean| {
        let (sum, n) = run
            .iter()
            .zip(clean)
            .filter(|(r, _)| in_window(r.t_s, window_s))
            .fold((0.0, 0usize), |(s, n), (a, b)| (s + (a.command_v - b.command_v).powi(2), n + 1));
        if n == 0 { 0.0 } else { (sum / n as f64).sqrt() }
    });
    Metrics {
        max_error_um: max_error_m * 1e6,
        max_error_true_um: max_error_true_m * 1e6,
        command_noise_v_rms,
        peak_command_v: run.iter().map(|r| r.command_v.abs()).fold(0.0, f64::max),
        clamped_samples: run.iter().filter(|r| r.clamped).count() as u64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(t: f64, x: f64, y: f64, u: f64) -> TraceRow {
        TraceRow { t_s: t, reference_m: x, measured_m: y, true_m: y * 0.5, command_v: u, clamped: u > 9.0, ..Default::default() }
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
}
