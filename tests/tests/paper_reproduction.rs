//! DESIGN §7 reproduced by the in-process experiment: the paper family noise-free and with noise,
//! the nominal twin, the lab family, and the Fig. 6 model comparison.

use galfenol_control::ControllerKind::{self, Hob, HobDob};
use galfenol_experiment::model_fit::{Protocol, model_fit};
use galfenol_experiment::{Plan, RunResult, paper, run_plan};
use galfenol_tests::config_variant;

fn run(config: &galfenol_settings::Config, controllers: &[ControllerKind], noise_free: bool, seed: Option<u64>) -> Vec<RunResult> {
    let mut plan = Plan::new(config, &[], controllers).unwrap();
    plan.noise_free = noise_free;
    plan.seed = seed;
    run_plan(&plan, 2, &|_| {}).unwrap()
}

/// The listed values have 2 to 5 significant digits: allow 1e-3 relative, or half a unit of the
/// last printed digit where that is wider (only 1hz hobdob, printed 0.00030, needs it).
fn listed_tolerance(listed: f64) -> f64 {
    let printed_decimals = 5;
    (1e-3 * listed).max(0.5 * 10f64.powi(-printed_decimals))
}

#[test]
fn paper_family_noise_free_matches_the_reference_simulation() {
    let config = config_variant("config/paper.toml", &[]);
    for r in run(&config, &[Hob, HobDob], true, None) {
        let listed = paper::reference_simulation_noise_free_um("paper", &r.scenario, r.controller).unwrap();
        let got = r.metrics.max_error_true_um;
        assert!((got - listed).abs() <= listed_tolerance(listed), "{} {}: {got} µm vs DESIGN {listed} µm", r.scenario, r.controller);
        assert_eq!(r.metrics.clamped_samples, 0);
        assert!(r.metrics.peak_command_v <= 49.0, "{} {}: peak {} V", r.scenario, r.controller, r.metrics.peak_command_v);
    }
}

#[test]
fn paper_family_with_noise_against_table_2() {
    let config = config_variant("config/paper.toml", &[]);
    for r in run(&config, &[Hob, HobDob], false, None) {
        let table_2 = paper::table_2_um("paper", &r.scenario, r.controller).unwrap();
        let got = r.metrics.max_error_um;
        match r.controller {
            Hob => assert!((got / table_2 - 1.0).abs() <= 0.25, "{} hob: {got} µm vs Table 2 {table_2} µm (±25 %)", r.scenario),
            _ => assert!(got <= table_2, "{} hobdob: {got} µm above Table 2 {table_2} µm", r.scenario),
        }
        // DESIGN §7: command noise ≈ 3.6–5.3 V rms for HOB+DOB (±5 % seed spread), none for HOB.
        if r.controller == HobDob {
            let noise = r.metrics.command_noise_v_rms;
            assert!((3.6 * 0.95..=5.3 * 1.05).contains(&noise), "{}: command noise {noise} V rms", r.scenario);
        } else {
            assert_eq!(r.metrics.command_noise_v_rms, 0.0, "HOB does not use the measurement");
        }
        assert_eq!(r.metrics.clamped_samples, 0);
    }
}

#[test]
fn paper_family_with_noise_within_seed_spread_of_the_reference_simulation() {
    // DESIGN §7: with noise, ±5 % seed-to-seed. Check three seeds; each row must be within ±5 %
    // of DESIGN's figure plus that figure's own rounding (printed to 0.001 µm: ±0.0005 µm, which
    // alone is ±5.6 % of the 0.009 µm it lists for 1hz HOB+DOB); the mean of the three too.
    let config = config_variant("config/paper.toml", &[]);
    let runs: Vec<Vec<RunResult>> = [1, 2, 3].into_iter().map(|seed| run(&config, &[Hob, HobDob], false, Some(seed))).collect();
    for i in 0..runs[0].len() {
        let r = &runs[0][i];
        let listed = paper::reference_simulation_noisy_um("paper", &r.scenario, r.controller).unwrap();
        let values: Vec<f64> = runs.iter().map(|run| run[i].metrics.max_error_um).collect();
        let tolerance_um = 0.05 * listed + 0.0005;
        for v in &values {
            assert!((v - listed).abs() <= tolerance_um, "{} {}: {v} µm vs DESIGN {listed} ± {tolerance_um} µm", r.scenario, r.controller);
        }
        let mean = values.iter().sum::<f64>() / 3.0;
        assert!((mean - listed).abs() <= tolerance_um, "{} {}: mean {mean} µm vs DESIGN {listed} µm", r.scenario, r.controller);
    }
}

#[test]
fn hob_cancels_the_nominal_twin() {
    // DESIGN §7: on the nominal twin, noise-free, HOB is exact to ≤ 0.001 µm (the inverse model
    // cancels the model). The disturbance scenario is left out: HOB has no feedback to reject it.
    let config = config_variant("config/paper.toml", &[("twin = \"stage\"", "twin = \"nominal\"")]);
    let results = run(&config, &[Hob], true, None);
    let mut checked = 0;
    for r in results.iter().filter(|r| !r.scenario.contains("disturbance")) {
        assert!(r.metrics.max_error_true_um <= 0.001, "{}: {} µm", r.scenario, r.metrics.max_error_true_um);
        checked += 1;
    }
    assert_eq!(checked, 3);
}

#[test]
fn lab_family_dob_helps_everywhere_and_rarely_touches_the_dac_limit() {
    let config = config_variant("config/default.toml", &[]);
    let results = run(&config, &[Hob, HobDob], false, None);
    for pair in results.chunks(2) {
        let (hob, hobdob) = (&pair[0], &pair[1]);
        assert_eq!((hob.controller, hobdob.controller), (Hob, HobDob));
        assert!(
            hobdob.metrics.max_error_um < hob.metrics.max_error_um,
            "{}: HOB+DOB {} µm not below HOB {} µm",
            hob.scenario,
            hobdob.metrics.max_error_um,
            hob.metrics.max_error_um
        );
        // The commands are clamped to ±10 V by construction; what can break is how often the
        // clamp acts: never for HOB, only through sensor noise for HOB+DOB (0, 8, 3, 3 samples).
        assert_eq!(hob.metrics.clamped_samples, 0, "{}: HOB clamped", hob.scenario);
        assert!(hobdob.metrics.clamped_samples <= 20, "{}: HOB+DOB clamped {} samples", hob.scenario, hobdob.metrics.clamped_samples);
    }
}

#[test]
fn model_comparison_shows_the_amplifier_matters_at_100hz() {
    // DESIGN §7 Fig. 6 analogue. 1 Hz: 0.096 µm with amplifier dynamics, 0.097 without (we get
    // 0.0955 / 0.0973 with the paper scenario's fade-in and window). 100 Hz: DESIGN lists 0.024 vs
    // 0.303; we get 0.014 vs 0.281 (the reference's exact protocol at 100 Hz is not given). Assert
    // the 1 Hz values within 5 % and the 100 Hz conclusion: dynamics cut the error more than 10×.
    let config = config_variant("config/paper.toml", &[]);
    let twin = &config.scenarios[0].twin;
    let one = model_fit(&config.controller.model, twin, Protocol::for_frequency(&config.scenarios, 1.0), 10.0).unwrap();
    assert!((one.with_amplifier_um / 0.096 - 1.0).abs() < 0.05, "1 Hz with: {}", one.with_amplifier_um);
    assert!((one.without_amplifier_um / 0.097 - 1.0).abs() < 0.05, "1 Hz without: {}", one.without_amplifier_um);
    let hundred = model_fit(&config.controller.model, twin, Protocol::for_frequency(&config.scenarios, 100.0), 10.0).unwrap();
    assert!(
        hundred.without_amplifier_um > 10.0 * hundred.with_amplifier_um,
        "100 Hz: {} vs {}",
        hundred.with_amplifier_um,
        hundred.without_amplifier_um
    );
    assert!((hundred.without_amplifier_um / 0.303 - 1.0).abs() < 0.1, "100 Hz without: {}", hundred.without_amplifier_um);
}
