//! End to end on the twins of config/default.toml (issue 14's acceptance): the lab stage and a
//! second stage with a different truth are identified within the tolerances, and the controller
//! given the identified model reaches the figures; identification holds far from its start.

use galfenol_control::{ControllerKind, NominalModel};
use galfenol_experiment::model_fit::{Protocol, model_fit};
use galfenol_experiment::{Plan, run_plan};
use galfenol_ident::identify::{Identification, identify, map_to_held};
use galfenol_ident::program::{Program, ProgramSpec};
use galfenol_ident::record::run_on_twin;
use galfenol_settings::Config;
use galfenol_twin::TwinParams;

fn config() -> Config {
    galfenol_settings::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/default.toml"))).unwrap()
}

fn truth_of(twin: &TwinParams, start: &NominalModel) -> NominalModel {
    map_to_held(&NominalModel { amplifier: twin.amplifier, hysteresis: twin.hysteresis, mechanics: twin.mechanics }, start)
}

fn identify_twin(config: &Config, twin: &TwinParams) -> Identification {
    let program = Program::build(&ProgramSpec::standard(twin.sample_period_s, config.controller.command_limit_v)).unwrap();
    assert!(program.duration_s() < 60.0, "under 60 s of excitation: {}", program.duration_s());
    let record = run_on_twin(&program, twin.clone()).unwrap();
    identify(&program, &record, config.controller.model, 2).unwrap()
}

/// Relative error of each identified parameter against the mapped truth, with the issue's
/// tolerance: K1, τ 1 %; K_l, K_h, a1, a0 3 %; β, γ, n 10 %.
fn assert_within_tolerances(id: &Identification, truth: &NominalModel) {
    let (m, t) = (&id.model, truth);
    let checks = [
        ("K1", m.amplifier.gain_a_per_v, t.amplifier.gain_a_per_v, 0.01),
        ("tau", m.amplifier.time_constant_s, t.amplifier.time_constant_s, 0.01),
        ("K_l", m.hysteresis.k_l_n_per_a, t.hysteresis.k_l_n_per_a, 0.03),
        ("K_h", m.hysteresis.k_h_n_per_a, t.hysteresis.k_h_n_per_a, 0.03),
        ("a1", m.mechanics.a1, t.mechanics.a1, 0.03),
        ("a0", m.mechanics.a0, t.mechanics.a0, 0.03),
        ("beta", m.hysteresis.beta, t.hysteresis.beta, 0.10),
        ("gamma", m.hysteresis.gamma, t.hysteresis.gamma, 0.10),
        ("n", m.hysteresis.n, t.hysteresis.n, 0.10),
    ];
    for (name, got, want, tol) in checks {
        assert!((got / want - 1.0).abs() <= tol, "{name}: identified {got}, truth {want} (tolerance {tol})");
    }
    assert_eq!((m.mechanics.b0, m.hysteresis.alpha), (id.start.mechanics.b0, id.start.hysteresis.alpha), "b0 and α held");
}

/// (HOB, HOB+DOB) max true error on lab nonperiodic with `model`, against `twin`, µm.
fn nonperiodic_true_um(config: &Config, model: NominalModel, twin: &TwinParams) -> (f64, f64) {
    let mut plan = Plan::new(config, &["nonperiodic".to_owned()], &[ControllerKind::Hob, ControllerKind::HobDob]).unwrap();
    plan.controller.model = model;
    for s in &mut plan.scenarios {
        s.twin = twin.clone();
    }
    let r = run_plan(&plan, 2, &|_| {}).unwrap();
    (r[0].metrics.max_error_true_um, r[1].metrics.max_error_true_um)
}

#[test]
fn the_lab_stage_is_identified_and_its_controller_reaches_the_oracle() {
    let config = config();
    let twin = config.twins["stage"].clone();
    let id = identify_twin(&config, &twin);
    let truth = truth_of(&twin, &config.controller.model);
    assert_within_tolerances(&id, &truth);
    // The residual is the sensor's 2 nm, on the fitted and on the held-out data alike.
    let noise = id.noise_rms_m.unwrap();
    assert!((1.8e-9..2.2e-9).contains(&noise), "noise from the repeated periods: {noise:e}");
    assert_eq!(id.residual_at_noise(1.2), Some(true), "{:e}", id.stage.residual_rms_m);
    let (start_val, fitted_val) = id.validation_rms_m.unwrap();
    assert!(fitted_val < 1.2 * noise && start_val > 10.0 * noise, "held out: {fitted_val:e} vs start {start_val:e}");
    // Hysteresis shows as odd-line distortion far above the noise; even lines hold only noise.
    let d = id.frf_displacement.as_ref().unwrap().distortion();
    assert!(d.odd_db > d.noise_db + 20.0 && (d.even_db - d.noise_db).abs() < 6.0, "{d:?}");

    // The controller with the identified model (issue 14: ≤ 0.008 / ≤ 0.005 µm true; Table 1's
    // model gives 0.032 / 0.0085).
    let (hob, hobdob) = nonperiodic_true_um(&config, id.model, &config.scenarios[0].twin);
    assert!(hob <= 0.008 && hobdob <= 0.005, "identified: HOB {hob}, HOB+DOB {hobdob}");
    let (hob_t1, hobdob_t1) = nonperiodic_true_um(&config, config.controller.model, &config.scenarios[0].twin);
    assert!(hob_t1 > 3.0 * hob && hobdob_t1 > hobdob, "Table 1: HOB {hob_t1}, HOB+DOB {hobdob_t1}");
    // Fig. 6 analogue: ≤ 0.01 µm at 1 Hz and 100 Hz (Table 1: 0.096 / 0.014).
    for f in [1.0, 100.0] {
        let fit = model_fit(&id.model, &twin, Protocol::for_frequency(&config.scenarios, f), 10.0).unwrap();
        assert!(fit.with_amplifier_um <= 0.01, "{f} Hz: {}", fit.with_amplifier_um);
    }
}

#[test]
fn a_second_stage_with_another_truth_is_identified_and_its_controller_improves_the_same_way() {
    let config = config();
    let twin = config.twins["stage_b"].clone();
    let id = identify_twin(&config, &twin);
    assert_within_tolerances(&id, &truth_of(&twin, &config.controller.model));
    let (hob, hobdob) = nonperiodic_true_um(&config, id.model, &twin);
    let (hob_t1, hobdob_t1) = nonperiodic_true_um(&config, config.controller.model, &twin);
    assert!(hob <= 0.008 && hob_t1 > 10.0 * hob, "HOB: identified {hob}, Table 1 {hob_t1}");
    assert!(hobdob < 0.5 * hobdob_t1, "HOB+DOB: identified {hobdob}, Table 1 {hobdob_t1}");
}

#[test]
fn identification_holds_with_every_parameter_35_to_70_percent_from_its_start() {
    // stage_b's deviations from the nominal model, seven times over.
    let config = config();
    let start = config.controller.model;
    let mut twin = config.twins["stage_b"].clone();
    let far = |truth: f64, nominal: f64| nominal * (1.0 + 7.0 * (truth / nominal - 1.0));
    let (h, n) = (&mut twin.hysteresis, &start.hysteresis);
    (h.k_l_n_per_a, h.k_h_n_per_a) = (far(h.k_l_n_per_a, n.k_l_n_per_a), far(h.k_h_n_per_a, n.k_h_n_per_a));
    (h.alpha, h.beta, h.gamma, h.n) = (far(h.alpha, n.alpha), far(h.beta, n.beta), far(h.gamma, n.gamma), far(h.n, n.n));
    let m = &mut twin.mechanics;
    (m.b0, m.a1, m.a0) = (far(m.b0, start.mechanics.b0), far(m.a1, start.mechanics.a1), far(m.a0, start.mechanics.a0));
    let a = &mut twin.amplifier;
    (a.gain_a_per_v, a.time_constant_s) =
        (far(a.gain_a_per_v, start.amplifier.gain_a_per_v), far(a.time_constant_s, start.amplifier.time_constant_s));
    let id = identify_twin(&config, &twin);
    assert_within_tolerances(&id, &truth_of(&twin, &start));
    assert_eq!(id.residual_at_noise(1.5), Some(true));
}

#[test]
fn the_same_record_gives_the_same_model() {
    let config = config();
    let twin = config.twins["stage"].clone();
    assert_eq!(identify_twin(&config, &twin).model, identify_twin(&config, &twin).model);
}

#[test]
fn model_toml_applies_to_the_configuration_and_gives_the_identified_model_exactly() {
    let config = config();
    let id = identify_twin(&config, &config.twins["stage"]);
    // A command line holding a newline and a table must stay a comment (no injected key).
    let hostile = "Command: galfenol identify --out \"x\n[model]\nx = 1\"\r\u{1b}[2J".to_owned();
    let text = galfenol_ident::model_file::model_toml(&id, &["test".to_owned(), hostile]);
    assert!(text.starts_with("# Identified by `galfenol identify`") && text.contains("# test\n"), "{text}");
    assert!(text.contains("# Command: galfenol identify --out \"x\\n[model]\\nx = 1\"\\r\\u{1b}[2J\n"), "{text}");
    assert!(!text.lines().any(|l| l.starts_with("x = ")), "{text}");
    let config_text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/default.toml")).unwrap();
    let live = galfenol_settings::live::LiveConfig::new(config_text, config).apply(std::path::Path::new("model.toml"), &text).unwrap();
    assert_eq!(live.config.controller.model, id.model);
}
