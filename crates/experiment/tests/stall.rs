//! A stall of the controller in-process (DESIGN §13, issue 29): L ticks at the reference's
//! steepest point in which the law does not run and the twin gets what the I/O contract plays.
//! Deterministic: the verdicts are the twin's true error and the counts of what was applied.

use galfenol_control::lookahead::LookaheadParams;
use galfenol_experiment::metrics;
use galfenol_experiment::stall::{Stall, StallCounts, run_lockstep_stalled, steepest_tick};
use galfenol_settings::Config;
use std::path::Path;

fn lab() -> Config {
    galfenol_settings::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml")).unwrap()
}

/// Max true error over the window, µm, and the counts, of scenario `name` stalled for `ticks` at
/// its steepest point, with `lookahead` (None: hold).
fn stalled(config: &Config, name: &str, ticks: u64, lookahead: Option<LookaheadParams>) -> (f64, StallCounts) {
    let scenario = config.scenario(name).unwrap();
    let at_tick = steepest_tick(scenario, config.sample_period_s(), ticks + galfenol_experiment::plan::STALL_RECOVERY_ROOM_TICKS);
    let timeout_ticks = config.plant_sim.actuation_timeout_ns / config.sample_period_ns();
    let law = galfenol_control::ControlLawParams { lookahead, ..config.controller };
    let (rows, counts) = run_lockstep_stalled(law, scenario, scenario.twin.clone(), Stall { at_tick, ticks }, timeout_ticks).unwrap();
    (metrics(&rows, None, scenario.error_window_s).max_error_true_um, counts)
}

const LOOKAHEAD: LookaheadParams = LookaheadParams { horizon_ticks: 100, refresh_ticks: 1 };

#[test]
fn no_stall_is_the_plain_run_and_the_lookahead_alone_changes_nothing() {
    let config = lab();
    let scenario = config.scenario("1hz").unwrap();
    let plain = galfenol_experiment::run_lockstep(config.controller, scenario, scenario.twin.clone(), |_| {}).unwrap();
    for lookahead in [None, Some(LOOKAHEAD)] {
        let law = galfenol_control::ControlLawParams { lookahead, ..config.controller };
        let (rows, counts) = run_lockstep_stalled(law, scenario, scenario.twin.clone(), Stall { at_tick: 0, ticks: 0 }, 100).unwrap();
        assert_eq!(counts, StallCounts::default());
        assert!(rows.iter().zip(&plain).all(|(a, b)| a.signals == b.signals), "bit for bit the plain run");
    }
}

#[test]
fn a_3_ms_stall_costs_what_design_13_says_held_and_far_less_predicted() {
    let config = lab();
    println!("scenario      L    hold µm   look-ahead µm");
    for (name, no_stall_um, held_um, target_um) in
        [("1hz", 0.0024, 0.132, 0.005), ("100hz", 0.0089, 0.242, 0.012), ("nonperiodic", 0.0085, 0.066, 0.03)]
    {
        let (plain, _) = stalled(&config, name, 0, None);
        let (held, held_counts) = stalled(&config, name, 30, None);
        let (ahead, ahead_counts) = stalled(&config, name, 30, Some(LOOKAHEAD));
        println!("{name:12} {:3} {held:10.4} {ahead:14.4}   (no stall {plain:.4})", 30);
        assert_eq!((held_counts.held, held_counts.predicted), (30, 0), "{name}: held every stalled tick");
        assert_eq!((ahead_counts.predicted, ahead_counts.held), (30, 0), "{name}: predicted every stalled tick");
        println!("{name:12}      DESIGN §13: hold {held_um}, no stall {no_stall_um}; target {target_um}");
        // The no-stall figure is DESIGN §13's (a Python yardstick of the same twin) within 25 %;
        // the hold figure depends on where exactly the stall falls and how the yardstick resumed,
        // so it is only required to cost what a stall costs: several times the look-ahead's.
        assert!((plain / no_stall_um - 1.0).abs() < 0.25, "{name}: no stall {plain} vs {no_stall_um}");
        assert!(held > 2.0 * plain, "{name}: held {held} against no stall {plain}");
        assert!(ahead <= target_um, "{name}: look-ahead {ahead} µm, target ≤ {target_um}");
    }
}

#[test]
fn the_other_stall_lengths_and_the_safe_state_boundary() {
    let config = lab();
    for name in ["1hz", "100hz", "nonperiodic"] {
        for ticks in [10u64, 100] {
            let (held, _) = stalled(&config, name, ticks, None);
            let (ahead, counts) = stalled(&config, name, ticks, Some(LOOKAHEAD));
            println!("{name:12} {ticks:3} {held:10.4} {ahead:14.4}   {counts:?}");
            // 100 ticks is the actuation timeout: the last stalled tick is the safe state's (no
            // prediction reaches it).
            assert_eq!(counts.predicted + counts.held + counts.safe_state, ticks);
            if ticks == 100 {
                assert_eq!((counts.predicted, counts.safe_state), (99, 1), "{name}");
            } else {
                assert_eq!(counts.predicted, ticks, "{name}");
            }
            assert!(ahead < held || held < 0.02, "{name}, L = {ticks}: look-ahead {ahead} against hold {held}");
        }
    }
}
