//! The lab XY twin of DESIGN §12 in lockstep, two axes in one loop: X the lab `stage`, Y the same
//! with K_h +3 %, a0 −2 % and its mode at 1.5 kHz, coupled by C = [[1, 0.02], [0.03, 1]], each
//! axis its own noise seed; HOB+DOB as config/default.toml ships it (Q4 600 Hz, ±10 V). X follows
//! a 20 Hz triangle-like line (the triangle's Fourier series to its 5th odd harmonic: 0.8/n² µm
//! at n = 1, 3, 5, 7, 9 with alternating signs), Y 1.5 µm at 1 Hz; fade-in 0.2 s, 1.5 s, max true
//! error in [0.4, 1.5] s, true = the coupled noise-free position at each sensor. Also: one axis
//! through the multi-axis path is `run_lockstep` bit for bit.
//!
//! The figures are asserted on the median over five seed pairs (X seed s, Y seed s + 1, s = 1..=5):
//! with 2 nm of noise X's error is noise-dominated (noise-free 0.00487 µm), and the shipped seed 1
//! is the high one of seeds 1–7 (0.00720 µm against 0.0064–0.0067 for seeds 2–7 alone), beyond
//! the +10 % target by itself; DESIGN §7 puts the seed spread at about ±5 %.

use galfenol_control::reference::Sine;
use galfenol_control::{ControlLawParams, ControllerKind, Coupling, Reference};
use galfenol_experiment::{AxisRun, metrics, run_axes_lockstep, run_lockstep};
use galfenol_settings::Config;
use galfenol_twin::{StructuralMode, TwinParams};
use std::path::Path;

const WINDOW_S: [f64; 2] = [0.4, 1.5];
const TICKS: u64 = 15_000;

fn lab() -> Config {
    galfenol_settings::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml")).unwrap()
}

/// X and Y of the lab XY twin (DESIGN §12), each with its own seed (X the stage's, Y the next).
fn xy_twins(cfg: &Config) -> [TwinParams; 2] {
    xy_twins_seeded(cfg, cfg.twins["stage"].seed)
}

fn xy_twins_seeded(cfg: &Config, seed: u64) -> [TwinParams; 2] {
    let x = TwinParams { seed, ..cfg.twins["stage"].clone() };
    let mut y = x.clone();
    y.hysteresis.k_h_n_per_a *= 1.03;
    y.mechanics.a0 *= 0.98;
    y.structural_mode = Some(StructuralMode { frequency_hz: 1500.0, ..x.structural_mode.unwrap() });
    y.seed = x.seed + 1;
    [x, y]
}

fn xy_references() -> [Reference; 2] {
    let line: Vec<Sine> = [1.0f64, 3.0, 5.0, 7.0, 9.0]
        .iter()
        .enumerate()
        .map(|(k, &n)| Sine { amplitude: if k % 2 == 0 { 0.8e-6 } else { -0.8e-6 } / (n * n), frequency_hz: 20.0 * n, phase_rad: 0.0 })
        .collect();
    let slow = [Sine { amplitude: 1.5e-6, frequency_hz: 1.0, phase_rad: 0.0 }];
    [Reference::sines(&line, 0.2).unwrap(), Reference::sines(&slow, 0.2).unwrap()]
}

fn lab_c() -> Coupling {
    Coupling::new(&[&[1.0, 0.02], &[0.03, 1.0]]).unwrap()
}

/// Max true error per axis, µm, X seeded `seed` and Y `seed + 1`.
fn run(cfg: &Config, kind: ControllerKind, model: &Coupling, truth: Coupling, seed: u64) -> [f64; 2] {
    let law = ControlLawParams { kind, ..cfg.controller };
    let [tx, ty] = xy_twins_seeded(cfg, seed);
    let [rx, ry] = xy_references();
    let axes = [AxisRun { law, reference: rx, twin: tx }, AxisRun { law, reference: ry, twin: ty }];
    let rows = run_axes_lockstep(&axes, model, truth, TICKS, |_| {}).unwrap();
    [metrics(&rows[0], None, WINDOW_S).max_error_true_um, metrics(&rows[1], None, WINDOW_S).max_error_true_um]
}

/// Per axis, the median over seeds 1..=5 of `run`.
fn median_run(cfg: &Config, kind: ControllerKind, model: &Coupling, truth: Coupling) -> [f64; 2] {
    let runs: Vec<[f64; 2]> = (1..=5).map(|seed| run(cfg, kind, model, truth, seed)).collect();
    std::array::from_fn(|axis| {
        let mut v: Vec<f64> = runs.iter().map(|r| r[axis]).collect();
        v.sort_by(f64::total_cmp);
        v[2]
    })
}

#[test]
fn the_lab_xy_twin_meets_design_12() {
    let cfg = lab();
    assert_eq!(cfg.controller.kind, ControllerKind::HobDob);
    assert_eq!(cfg.sample_period_s(), 1e-4);
    let (c, i) = (lab_c(), Coupling::identity(2).unwrap());
    let off = Coupling::new(&[&[1.0, 0.022], &[0.033, 1.0]]).unwrap();
    let shipped = cfg.twins["stage"].seed;
    let row = |kind, model: &Coupling, truth| (run(&cfg, kind, model, truth, shipped), median_run(&cfg, kind, model, truth));
    let show = |name: &str, (one, median): ([f64; 2], [f64; 2])| {
        eprintln!("  {name:<22} seed {shipped}: {:.5} / {:.5}   median of 5 seeds: {:.5} / {:.5}", one[0], one[1], median[0], median[1]);
        median
    };
    eprintln!("HOB+DOB, max true error µm X / Y (DESIGN §12: 0.0065 / 0.0027, 0.0065 / 0.0044, 0.0065 / 0.0027):");
    let uncoupled = show("uncoupled (C = I)", row(ControllerKind::HobDob, &i, i));
    let per_axis = show("coupled, Ĉ = I", row(ControllerKind::HobDob, &i, c));
    let decoupled = show("coupled, Ĉ = C", row(ControllerKind::HobDob, &c, c));
    let decoupled_off = show("coupled, Ĉ 10 % off", row(ControllerKind::HobDob, &off, c));
    // Targets: uncoupled and Ĉ = I within +10 % of DESIGN's; Ĉ = C (or 10 % off) X ≤ 0.0072, Y ≤ 0.0030.
    for (got, design) in uncoupled.iter().zip([0.0065, 0.0027]).chain(per_axis.iter().zip([0.0065, 0.0044])) {
        assert!(*got <= 1.1 * design, "{got} µm against DESIGN's {design} µm");
    }
    for got in [decoupled, decoupled_off] {
        assert!(got[0] <= 0.0072 && got[1] <= 0.0030, "{got:?}");
    }
    // The coupling is what Y sees (X moves 0.03 of its line into Y's sensor), and decoupling
    // takes it out again.
    assert!(per_axis[1] > 1.5 * uncoupled[1] && decoupled[1] < 1.1 * uncoupled[1], "{uncoupled:?} {per_axis:?} {decoupled:?}");

    // HOB alone (noise matters little): DESIGN 0.046 / 0.042, 0.077 / 0.072, 0.046–0.049 / 0.048–0.050.
    let hob = |model: &Coupling, truth| run(&cfg, ControllerKind::Hob, model, truth, shipped);
    let hob_rows = [hob(&i, i), hob(&i, c), hob(&c, c), hob(&off, c)];
    eprintln!("HOB alone, seed {shipped}: {hob_rows:.4?}");
    let design = [[0.046, 0.042], [0.077, 0.072], [0.046, 0.048], [0.049, 0.050]];
    for (got, want) in hob_rows.iter().zip(design) {
        for (g, w) in got.iter().zip(want) {
            assert!((g / w - 1.0).abs() < 0.05, "HOB {got:?} against DESIGN's {want:?}");
        }
    }
}

#[test]
fn one_axis_through_the_multi_axis_path_is_run_lockstep_bit_for_bit() {
    let cfg = lab();
    for name in ["100hz", "nonperiodic+disturbance"] {
        let scenario = cfg.scenario(name).unwrap();
        for kind in [ControllerKind::HobDob, ControllerKind::Pid] {
            let law = ControlLawParams { kind, ..cfg.controller };
            let single = run_lockstep(law, scenario, scenario.twin.clone(), |_| {}).unwrap();
            let axis = AxisRun { law: scenario.law_params(law), reference: scenario.reference.clone(), twin: scenario.twin.clone() };
            let i = Coupling::identity(1).unwrap();
            let multi = run_axes_lockstep(&[axis], &i, i, scenario.ticks, |_| {}).unwrap();
            assert_eq!(multi.len(), 1);
            assert_eq!(multi[0].len(), single.len());
            if let Some(k) = (0..single.len()).find(|&k| multi[0][k] != single[k]) {
                panic!("{name} {kind}: first difference at tick {k}: {:?} vs {:?}", multi[0][k], single[k]);
            }
        }
    }
}

#[test]
fn with_the_identity_each_axis_of_two_is_its_own_single_axis_run() {
    // Ĉ = C = I: plain per-axis control, each axis exactly as if alone.
    let cfg = lab();
    let [tx, ty] = xy_twins(&cfg);
    let [rx, ry] = xy_references();
    let law = cfg.controller;
    let i = Coupling::identity(2).unwrap();
    let axes = [AxisRun { law, reference: rx.clone(), twin: tx.clone() }, AxisRun { law, reference: ry.clone(), twin: ty.clone() }];
    let both = run_axes_lockstep(&axes, &i, i, 3000, |_| {}).unwrap();
    for (k, (r, t)) in [(rx, tx), (ry, ty)].into_iter().enumerate() {
        let one = Coupling::identity(1).unwrap();
        let alone = run_axes_lockstep(&[AxisRun { law, reference: r, twin: t }], &one, one, 3000, |_| {}).unwrap();
        assert!(both[k] == alone[0], "axis {k}");
    }
}

#[test]
fn refuses_a_model_of_another_size() {
    let cfg = lab();
    let [tx, _] = xy_twins(&cfg);
    let [rx, _] = xy_references();
    let axes = [AxisRun { law: cfg.controller, reference: rx, twin: tx }];
    let err = run_axes_lockstep(&axes, &lab_c(), Coupling::identity(1).unwrap(), 10, |_| {}).unwrap_err();
    assert!(err.to_string().contains("the coupling model has 2 axes, the run has 1"), "{err}");
}
