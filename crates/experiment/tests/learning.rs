//! Learning control in the law (issue 15, DESIGN §9), in-process against a twin: on the nominal
//! twin without noise the repeating error of the lab 100 Hz reference is learned away, period by
//! period; a reference that is not periodic in samples is refused; on the lab twin with noise
//! (config/learning.toml, as `galfenol experiment` runs it) the acceptance figures hold,
//! 2000 periods do not drift, a model 5 % off still converges, and a learning gain and filter that
//! make the error grow freeze learning and withdraw the correction.

use galfenol_control::learning::{LearningError, LearningParams};
use galfenol_control::{ControlLaw, ControlLawError, ControlLawParams, ControllerKind, QFilterKind, Reference, Sine};
use galfenol_twin::{Twin, TwinParams};

fn lab() -> galfenol_settings::Config {
    galfenol_settings::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/default.toml"))).unwrap()
}

/// hobdob with a 200 Hz DOB and learning (γ 0.3, f_c 350 Hz), as DESIGN §9's reference run.
fn learning_law(config: &galfenol_settings::Config) -> ControlLawParams {
    let mut p = ControlLawParams { kind: ControllerKind::HobDob, ..config.controller };
    p.dob.q = QFilterKind::FourthOrder { bandwidth_hz: 200.0, damping: 0.8 };
    p.learning = Some(LearningParams::new(0.3, 350.0));
    p
}

/// True max |error| of each period of `n` ticks over `periods` periods.
fn per_period_true_max_m(law: ControlLawParams, reference: Reference, twin: TwinParams, n: usize, periods: usize) -> Vec<f64> {
    let mut law = ControlLaw::new(law, reference.clone()).unwrap();
    let mut twin = Twin::new(twin).unwrap();
    let mut out = vec![0.0f64; periods];
    for k in 0..(n * periods) as u64 {
        let m = twin.measurement();
        let step = law.step(k, m.displacement_m);
        twin.advance(step.command_v);
        let p = k as usize / n;
        out[p] = out[p].max((reference.value(k as f64 * 1e-4) - m.true_displacement_m).abs());
    }
    out
}

#[test]
fn on_the_nominal_twin_the_repeating_error_is_learned_away() {
    let config = lab();
    let reference = Reference::sines(&[Sine { amplitude: 0.2e-6, frequency_hz: 100.0, phase_rad: 0.0 }], 0.02).unwrap();
    let nominal = TwinParams::nominal(&config.controller.model, 1e-4, config.controller.command_limit_v);
    let without =
        per_period_true_max_m(ControlLawParams { learning: None, ..learning_law(&config) }, reference.clone(), nominal.clone(), 100, 60);
    let with = per_period_true_max_m(learning_law(&config), reference, nominal, 100, 60);
    let last = |v: &[f64]| v[50..].iter().fold(0.0f64, |m, &e| m.max(e));
    eprintln!("per period, µm: {:?}", with.iter().map(|e| e * 1e6).collect::<Vec<_>>());
    eprintln!("without learning, last 10: {} µm; with: {} µm", last(&without) * 1e6, last(&with) * 1e6);
    // Noise-free on its own model the loop already tracks well; learning takes the rest to
    // ≤ 1e-5 µm (the test), and it does so monotonically after the first periods.
    assert!(last(&with) <= 1e-11, "last 10 periods: {} µm", last(&with) * 1e6);
    assert!(last(&with) < 0.1 * last(&without));
}

/// Issue 17: a raster scan whose period is whole in samples is learned like a sine; one whose
/// period is not, a move sequence or a burst is refused by name.
#[test]
fn a_triangle_scan_is_learned_and_references_that_do_not_repeat_are_refused() {
    use galfenol_control::reference::{Envelope, Move, MoveLimits, Moves, Shape, Sines, Triangle};
    let config = lab();
    let scan = Reference::new(Shape::Triangle(Triangle::new(1e-6, 10.0, 0.0, 0.1).unwrap()), 0.1).unwrap();
    let nominal = TwinParams::nominal(&config.controller.model, 1e-4, config.controller.command_limit_v);
    let law = ControlLawParams { learning: Some(LearningParams::new(0.3, 350.0)), ..learning_law(&config) };
    assert_eq!(ControlLaw::new(law, scan.clone()).unwrap().learning().unwrap().period_samples(), 1000);
    let without = per_period_true_max_m(ControlLawParams { learning: None, ..law }, scan.clone(), nominal.clone(), 1000, 30);
    let with = per_period_true_max_m(law, scan, nominal, 1000, 30);
    let last = |v: &[f64]| v[25..].iter().fold(0.0f64, |m, &e| m.max(e));
    eprintln!("triangle: last 5 periods {} µm with learning, {} µm without", last(&with) * 1e6, last(&without) * 1e6);
    assert!(last(&with) < 0.1 * last(&without), "with {} µm, without {} µm", last(&with) * 1e6, last(&without) * 1e6);
    let refused = |shape: Shape| ControlLaw::new(law, Reference::new(shape, 0.0).unwrap()).unwrap_err().to_string();
    assert!(refused(Shape::Triangle(Triangle::new(1e-6, 30.0, 0.0, 0.1).unwrap())).contains("not periodic in samples"));
    let limits = MoveLimits { velocity_m_per_s: 1e-4, acceleration_m_per_s2: 0.05, jerk_m_per_s3: f64::INFINITY };
    assert!(
        refused(Shape::Moves(Moves::new(0.0, &[Move { target_m: 1e-6, dwell_s: 0.1 }], limits).unwrap()))
            .contains("a moves reference does not repeat")
    );
    let burst = Sines::with_envelopes(&[(
        Sine { amplitude: 1e-7, frequency_hz: 50.0, phase_rad: 0.0 },
        Some(Envelope { start_s: 0.1, end_s: 0.5, ramp_s: 0.05 }),
    )])
    .unwrap();
    assert!(refused(Shape::Sines(burst)).contains("burst"));
}

#[test]
fn a_reference_not_periodic_in_samples_or_a_feedback_only_kind_is_refused() {
    let config = lab();
    let odd = Reference::sines(&[Sine { amplitude: 0.2e-6, frequency_hz: std::f64::consts::PI, phase_rad: 0.0 }], 0.02).unwrap();
    let e = ControlLaw::new(learning_law(&config), odd).unwrap_err();
    assert!(matches!(e, ControlLawError::Learning(LearningError::NotPeriodic { .. })), "{e}");
    assert!(e.to_string().contains("not periodic in samples"), "{e}");
    let pid = ControlLawParams { kind: ControllerKind::Pid, ..learning_law(&config) };
    let sine = Reference::sines(&[Sine { amplitude: 0.2e-6, frequency_hz: 100.0, phase_rad: 0.0 }], 0.02).unwrap();
    assert_eq!(ControlLaw::new(pid, sine).unwrap_err(), ControlLawError::LearningWithKind(ControllerKind::Pid));
}

fn learning_config() -> galfenol_settings::Config {
    galfenol_settings::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/learning.toml"))).unwrap()
}

/// `config` with `[controller.learning]` off, as `--no-learning` makes it.
fn without_learning(config: galfenol_settings::Config) -> galfenol_settings::Config {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/learning.toml")).unwrap();
    galfenol_settings::live::LiveConfig::new(text, config).set(&["controller.learning.enabled=false".to_owned()]).unwrap().config
}

/// One run of `scenario` with `kind` as `galfenol experiment` makes it (seed 1, 2 nm noise).
fn experiment(config: &galfenol_settings::Config, scenario: &str, kind: ControllerKind) -> galfenol_experiment::RunResult {
    let plan = galfenol_experiment::Plan::new(config, &[scenario.to_owned()], &[kind]).unwrap();
    galfenol_experiment::run_plan(&plan, 1, &|_| {}).unwrap().remove(0)
}

/// The acceptance on one lab scenario: true max ≤ 0.0025 µm over the scored periods,
/// command noise ≤ 0.5 V rms, nothing clamped, within 2× of the final error by period 10, and
/// a true max `better`× below the same configuration without learning (and a command noise 3×
/// below it).
fn accepts(scenario: &str, periods: usize, scored: usize, better: f64) {
    let config = learning_config();
    let with = experiment(&config, scenario, ControllerKind::HobDob);
    let without = experiment(&without_learning(config), scenario, ControllerKind::HobDob);
    let l = with.learning.as_ref().expect("it learned");
    assert!(without.learning.is_none());
    let (m, w) = (&with.metrics, &without.metrics);
    eprintln!(
        "{scenario}: with learning {:.5} µm measured, {:.5} true, {:.2} V rms, {} clamped; without {:.5} / {:.5} / {:.2} V / {}",
        m.max_error_um,
        m.max_error_true_um,
        m.command_noise_v_rms,
        m.clamped_samples,
        w.max_error_um,
        w.max_error_true_um,
        w.command_noise_v_rms,
        w.clamped_samples
    );
    eprintln!(
        "{scenario}: true max per period, µm: {:?}",
        l.periods.iter().take(12).map(|p| format!("{:.4}", p.max_error_true_m * 1e6)).collect::<Vec<_>>()
    );
    assert_eq!((l.periods.len(), l.scored_periods), (periods, scored));
    assert!(m.max_error_true_um <= 0.0025, "{m:?}");
    assert!(m.command_noise_v_rms <= 0.5, "{m:?}");
    assert_eq!(m.clamped_samples, 0, "{m:?}");
    // The measured error sits at the sensor's noise floor (2 nm rms: ~0.008 µm max).
    assert!(m.max_error_um < 0.012, "{m:?}");
    let (first, _) = l.first_within(2.0, scored).expect("converges");
    assert!(first <= 10, "within 2× of the final error from period {first}");
    assert!(w.max_error_true_um > better * m.max_error_true_um && w.command_noise_v_rms > 3.0 * m.command_noise_v_rms, "{w:?} vs {m:?}");
}

#[test]
fn lab_100hz_learns_to_the_acceptance_figures() {
    // 0.00774 → 0.00106 µm true (7.3×).
    accepts("100hz", 200, 20, 4.0);
}

#[test]
fn lab_1hz_learns_to_the_acceptance_figures() {
    // The plain law is already close at 1 Hz: 0.00270 → 0.00119 µm true (2.3×).
    accepts("1hz", 30, 2, 2.0);
}

/// `ticks` of `law` on `scenario` against `twin`; the true max per learned period and the
/// learning status at the end.
fn long_run(
    law: ControlLawParams,
    scenario: &galfenol_settings::Scenario,
    twin: TwinParams,
    ticks: u64,
) -> (Vec<f64>, galfenol_control::learning::LearningStatus) {
    let mut law = ControlLaw::new(law, scenario.reference.clone()).unwrap();
    let (n, start) = {
        let l = law.learning().unwrap();
        (l.period_samples() as u64, l.start_tick())
    };
    let mut twin = Twin::new(twin).unwrap();
    let mut per_period = vec![0.0f64; ((ticks - start) / n) as usize];
    for k in 0..ticks {
        let m = twin.measurement();
        let out = law.step(k, m.displacement_m);
        twin.advance(out.command_v);
        if k >= start
            && let Some(p) = per_period.get_mut(((k - start) / n) as usize)
        {
            *p = p.max((out.reference_m - m.true_displacement_m).abs());
        }
    }
    (per_period, *law.learning().unwrap().status())
}

#[test]
fn two_thousand_periods_at_100hz_do_not_drift() {
    let config = learning_config();
    let scenario = config.scenario("100hz").unwrap();
    let law = scenario.law_params(config.controller);
    let (v, status) = long_run(law, scenario, scenario.twin.clone(), 200 + 2000 * 100);
    let worst = v[1000..].iter().fold(0.0f64, |a, &b| a.max(b));
    eprintln!("2000 periods: true max over the last 1000: {:.5} µm; {status:?}", worst * 1e6);
    assert_eq!(v.len(), 2000);
    assert!(worst <= 0.003e-6, "{} µm", worst * 1e6);
    assert!(!status.phase.is_frozen(), "{status:?}");
    assert_eq!(status.iteration, 1999);
}

#[test]
fn a_model_five_percent_off_still_converges() {
    // The controller believes K1 5 % higher and τ 5 % shorter than its configured model.
    let config = learning_config();
    let scenario = config.scenario("100hz").unwrap();
    let mut law = scenario.law_params(config.controller);
    law.model.amplifier.gain_a_per_v *= 1.05;
    law.model.amplifier.time_constant_s *= 0.95;
    let (v, status) = long_run(law, scenario, scenario.twin.clone(), 200 + 500 * 100);
    let plain = v[0];
    let last = v[400..].iter().fold(0.0f64, |a, &b| a.max(b));
    eprintln!("model off by 5 %: before learning {:.5} µm, last 100 periods {:.5} µm; {status:?}", plain * 1e6, last * 1e6);
    // A deterministic run: it converges (0.0231 → 0.0018 µm); a freeze here would be a change of
    // behaviour (the freezing itself is the next test's).
    assert!(!status.phase.is_frozen(), "{status:?}");
    assert!(last <= 0.003e-6 && last < 0.2 * plain, "converged: {} µm", last * 1e6);
}

#[test]
fn a_gain_and_filter_that_make_the_error_grow_freeze_learning_and_withdraw_the_correction() {
    // γ = 1 with the filter open to 4.5 kHz: the learned noise and the 1.8 kHz mode grow through
    // the steep plant inverse, period after period (DESIGN §9: already f_c 1050 Hz at γ 0.3 is
    // worse than no learning).
    let config = learning_config();
    let scenario = config.scenario("100hz").unwrap();
    let mut law = scenario.law_params(config.controller);
    // (A 10 µm bound, so that the divergence check is what stops it; with the shipped 0.2 µm the
    // bound does, one period earlier.)
    law.learning = law.learning.map(|l| LearningParams { gain: 1.0, cutoff_hz: 4500.0, limit_m: 10e-6, ..l });
    let (v, status) = long_run(law, scenario, scenario.twin.clone(), 200 + 300 * 100);
    eprintln!(
        "γ 1, f_c 4.5 kHz: {status:?}; true max per period (every 10th), µm: {:?}",
        v.iter().step_by(10).map(|e| format!("{:.4}", e * 1e6)).collect::<Vec<_>>()
    );
    assert_eq!(status.phase, galfenol_control::learning::LearningPhase::FrozenDivergence, "{status:?}");
    let worst = v.iter().fold(0.0f64, |a, &b| a.max(b));
    assert!(worst < 1e-6, "never without bound: {} µm", worst * 1e6);
    // Withdrawn: the last periods are the plain law's again.
    let last = v[v.len() - 20..].iter().fold(0.0f64, |a, &b| a.max(b));
    assert!(last <= 1.5 * v[0], "last {} µm, plain {} µm", last * 1e6, v[0] * 1e6);
}

#[test]
fn a_tick_without_a_sample_costs_little_when_the_law_predicts_its_measurement() {
    // One tick in 97 without a sample (as a real-time loop sees now and then): stepping it with
    // the last position held reads as an error jump of the reference's step since, which the DOB
    // and learning then chase; the law's prediction (the last error kept) costs next to nothing.
    let config = learning_config();
    let scenario = config.scenario("100hz").unwrap();
    let run = |mode: &str| {
        let mut law = ControlLaw::new(scenario.law_params(config.controller), scenario.reference.clone()).unwrap();
        let mut twin = Twin::new(scenario.twin.clone()).unwrap();
        let (mut held_m, mut worst) = (0.0, 0.0f64);
        let window = (scenario.error_window_s[0] / 1e-4).round() as u64;
        for k in 0..scenario.ticks {
            let m = twin.measurement();
            let missing = mode != "every sample" && k % 97 == 13 && k > 300;
            let y = match (missing, mode) {
                (false, _) => m.displacement_m,
                (true, "held") => held_m,
                _ => law.predicted_measurement_m(k),
            };
            let out = law.step(k, y);
            if !missing {
                held_m = m.displacement_m;
            }
            twin.advance(out.command_v);
            if k >= window {
                worst = worst.max((out.reference_m - m.true_displacement_m).abs());
            }
        }
        worst
    };
    let (all, held, predicted) = (run("every sample"), run("held"), run("predicted"));
    eprintln!("true max µm: every sample {:.5}, held {:.5}, predicted {:.5}", all * 1e6, held * 1e6, predicted * 1e6);
    assert!(predicted <= 1.1 * all, "predicted {} µm vs {} µm", predicted * 1e6, all * 1e6);
    assert!(held > 1.25 * all, "the held position costs: {} µm vs {} µm", held * 1e6, all * 1e6);
}
