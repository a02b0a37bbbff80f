//! The wall-clock simulator's timing in simulated time (the `galfenol-io` contract and the twin
//! device, no processes, no jitter): what a late command costs.
//!
//! - An actuation published d µs later acts d µs later: the error is the twin's prediction for
//!   a transport delay d µs longer (same twin, in-process).
//! - Commands published at once and sampled at the release reproduce the lockstep experiment.
//! - The later the commands, the larger the error (monotonic over 0–60 µs at 100 Hz).

use galfenol_experiment::run_lockstep;
use galfenol_settings::Config;
use galfenol_tests::{config_variant, wall_clock_run};
use galfenol_trace::TraceRow;
use galfenol_trace::metrics;

fn lab(replacements: &[(&str, &str)]) -> Config {
    config_variant("config/default.toml", replacements)
}

fn noise_free(mut c: Config) -> Config {
    for s in &mut c.scenarios {
        s.twin.sensor_noise_rms_m = 0.0;
    }
    c
}

fn error_true_um(c: &Config, scenario: &str, rows: &[TraceRow]) -> f64 {
    metrics(rows, None, c.scenario(scenario).unwrap().error_window_s).max_error_true_um
}

fn wall(c: &Config, scenario: &str, publish_after_ns: u64) -> Vec<TraceRow> {
    wall_clock_run(c, c.scenario(scenario).unwrap(), c.controller, publish_after_ns)
}

#[test]
fn an_actuation_delay_costs_what_a_longer_transport_delay_costs() {
    // Sampled at the release (offset 0) so that the only difference is when commands act.
    let c = noise_free(lab(&[("adc_offset_us = -20", "adc_offset_us = 0")]));
    for scenario in ["100hz", "nonperiodic+disturbance"] {
        for delay_us in [15u64, 40] {
            let delayed = wall(&c, scenario, delay_us * 1000);
            let mut longer = c.clone();
            for s in &mut longer.scenarios {
                s.twin.transport_delay_s += delay_us as f64 * 1e-6;
            }
            let predicted = wall(&longer, scenario, 0);
            let (got, want) = (error_true_um(&c, scenario, &delayed), error_true_um(&longer, scenario, &predicted));
            let base = error_true_um(&c, scenario, &wall(&c, scenario, 0));
            eprintln!(
                "{scenario}: no delay {base:.5} µm; {delay_us} µs late {got:.5} µm; twin with +{delay_us} µs transport delay {want:.5} µm"
            );
            assert!(got > base, "{scenario}: a late command must cost tracking ({got} vs {base})");
            assert!((got - want).abs() <= 1e-3 * want, "{scenario}, {delay_us} µs: {got} vs the twin's {want}");
        }
    }
}

#[test]
fn on_time_commands_sampled_at_the_release_are_the_lockstep_experiment() {
    let c = lab(&[("adc_offset_us = -20", "adc_offset_us = 0")]);
    for s in &c.scenarios {
        let lock = metrics(&run_lockstep(c.controller, s, s.twin.clone(), |_| {}).unwrap(), None, s.error_window_s);
        let w = metrics(&wall(&c, &s.name, 0), None, s.error_window_s);
        eprintln!(
            "{}: lockstep {:.5} / {:.5} µm, wall clock {:.5} / {:.5} µm",
            s.name, lock.max_error_um, lock.max_error_true_um, w.max_error_um, w.max_error_true_um
        );
        // Same noise draws, same switch instants; only the disturbance's evaluation differs.
        assert!((w.max_error_um - lock.max_error_um).abs() <= 0.02 * lock.max_error_um, "{}", s.name);
    }
}

#[test]
fn later_commands_cost_more_and_the_shipped_timing_is_reported() {
    let c = noise_free(lab(&[]));
    let errors: Vec<f64> = [0u64, 20, 40, 60].iter().map(|d| error_true_um(&c, "100hz", &wall(&c, "100hz", d * 1000))).collect();
    eprintln!("lab 100hz, ADC 20 µs before the release, commands 0/20/40/60 µs after it: {errors:.5?} µm (true)");
    assert!(errors.windows(2).all(|w| w[1] > w[0]), "{errors:?}");
    let noisy = lab(&[]);
    for s in &noisy.scenarios {
        let lock = metrics(&run_lockstep(noisy.controller, s, s.twin.clone(), |_| {}).unwrap(), None, s.error_window_s);
        let w = metrics(&wall(&noisy, &s.name, 15_000), None, s.error_window_s);
        eprintln!(
            "{}: lockstep {:.5} / {:.5} µm; wall clock, ADC -20 µs, commands +15 µs: {:.5} / {:.5} µm ({:+.0} %)",
            s.name,
            lock.max_error_um,
            lock.max_error_true_um,
            w.max_error_um,
            w.max_error_true_um,
            100.0 * (w.max_error_um / lock.max_error_um - 1.0)
        );
    }
}
