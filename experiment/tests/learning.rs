//! Learning control in the law (issue 15, DESIGN §9), in-process against a twin: on the nominal
//! twin without noise the repeating error of the lab 100 Hz reference is learned away, period by
//! period; a reference that is not periodic in samples is refused.

use galfenol_control::learning::{LearningError, LearningParams};
use galfenol_control::{ControlLaw, ControlLawError, ControlLawParams, ControllerKind, QFilterKind, Reference, Sine};
use galfenol_twin::{Twin, TwinParams};

fn lab() -> galfenol_settings::Config {
    galfenol_settings::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../config/default.toml"))).unwrap()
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
    let mut law = ControlLaw::new(law, reference).unwrap();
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
    let reference = Reference::new(&[Sine { amplitude: 0.2e-6, frequency_hz: 100.0, phase_rad: 0.0 }], 0.02).unwrap();
    let nominal = TwinParams::nominal(&config.controller.model, 1e-4, config.controller.command_limit_v);
    let without = per_period_true_max_m(ControlLawParams { learning: None, ..learning_law(&config) }, reference, nominal.clone(), 100, 60);
    let with = per_period_true_max_m(learning_law(&config), reference, nominal, 100, 60);
    let last = |v: &[f64]| v[50..].iter().fold(0.0f64, |m, &e| m.max(e));
    eprintln!("per period, µm: {:?}", with.iter().map(|e| e * 1e6).collect::<Vec<_>>());
    eprintln!("without learning, last 10: {} µm; with: {} µm", last(&without) * 1e6, last(&with) * 1e6);
    // Noise-free on its own model the loop already tracks well; learning takes the rest to
    // ≤ 1e-5 µm (the issue's test), and it does so monotonically after the first periods.
    assert!(last(&with) <= 1e-11, "last 10 periods: {} µm", last(&with) * 1e6);
    assert!(last(&with) < 0.1 * last(&without));
}

#[test]
fn a_reference_not_periodic_in_samples_or_a_feedback_only_kind_is_refused() {
    let config = lab();
    let odd = Reference::new(&[Sine { amplitude: 0.2e-6, frequency_hz: std::f64::consts::PI, phase_rad: 0.0 }], 0.02).unwrap();
    let e = ControlLaw::new(learning_law(&config), odd).unwrap_err();
    assert!(matches!(e, ControlLawError::Learning(LearningError::NotPeriodic { .. })), "{e}");
    assert!(e.to_string().contains("not periodic in samples"), "{e}");
    let pid = ControlLawParams { kind: ControllerKind::Pid, ..learning_law(&config) };
    let sine = Reference::new(&[Sine { amplitude: 0.2e-6, frequency_hz: 100.0, phase_rad: 0.0 }], 0.02).unwrap();
    assert_eq!(ControlLaw::new(pid, sine).unwrap_err(), ControlLawError::LearningWithKind(ControllerKind::Pid));
}

#[test]
fn on_the_lab_twin_100hz_learning_reaches_the_issue_figure() {
    // Lab twin, 2 nm noise: DESIGN §9's reference run (50 periods, the last 20 scored) gave
    // 0.0020 µm true; the issue asks ≤ 0.0025 µm. Without learning the same loop gives 0.017.
    let config = lab();
    let reference = Reference::new(&[Sine { amplitude: 0.2e-6, frequency_hz: 100.0, phase_rad: 0.0 }], 0.02).unwrap();
    let twin = config.twins["stage"].clone();
    let mut scored = Vec::new();
    for learning in [false, true] {
        let mut p = learning_law(&config);
        if !learning {
            p.learning = None;
        }
        let v = per_period_true_max_m(p, reference, twin.clone(), 100, 50);
        let last = v[30..].iter().fold(0.0f64, |m, &e| m.max(e));
        eprintln!(
            "learning {learning}: true max per period, µm: {:?}",
            v.iter().take(12).map(|e| format!("{:.4}", e * 1e6)).collect::<Vec<_>>()
        );
        eprintln!("learning {learning}: last 20 periods: {:.4} µm", last * 1e6);
        scored.push(last);
    }
    assert!(scored[1] <= 0.0025e-6, "with learning: {} µm", scored[1] * 1e6);
    assert!(scored[0] > 4.0 * scored[1], "without {} µm, with {} µm", scored[0] * 1e6, scored[1] * 1e6);
}
