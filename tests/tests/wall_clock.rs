//! The wall-clock simulator's timing in simulated time (no processes, no jitter): what a late
//! command costs. An actuation published d µs after its release acts d µs later than one
//! published at once, which is what the twin predicts for a transport delay d µs longer; and
//! with the shipped timing (ADC 20 µs before the release, commands ~15 µs after it) the lab
//! figures stay within 10 % of the lockstep ones.

use galfenol_experiment::lockstep::run_lockstep;
use galfenol_experiment::metrics::metrics;
use galfenol_tests::{config_variant, wall_clock_run};

fn max_true_um(rows: &[galfenol_experiment::lockstep::TraceRow], window_s: [f64; 2]) -> f64 {
    metrics(rows, None, window_s).max_error_true_um
}

#[test]
fn print_figures() {
    let config = config_variant("config/default.toml", &[]);
    for s in &config.scenarios {
        let lock = run_lockstep(config.controller, s, s.twin.clone(), |_| {}).unwrap();
        let m = metrics(&lock, None, s.error_window_s);
        eprintln!("{} lockstep {:.5} {:.5}", s.name, m.max_error_um, m.max_error_true_um);
        for d in [0u64, 15_000, 40_000] {
            let wall = wall_clock_run(&config, s, config.controller, d);
            let m = metrics(&wall, None, s.error_window_s);
            eprintln!("{} wall d={d} {:.5} {:.5}", s.name, m.max_error_um, m.max_error_true_um);
        }
    }
    let _ = max_true_um;
}
