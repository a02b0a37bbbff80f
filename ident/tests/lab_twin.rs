//! Exploration: identify the lab twin.
use galfenol_ident::identify::{identify, map_to_held};
use galfenol_ident::program::{Program, ProgramSpec};
use galfenol_ident::record::run_on_twin;
use galfenol_control::NominalModel;

#[test]
fn lab_twin() {
    let config = galfenol_settings::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../config/default.toml"))).unwrap();
    let twin = config.scenarios[0].twin.clone();
    let start = config.controller.model;
    let program = Program::build(&ProgramSpec::standard(twin.sample_period_s, config.controller.command_limit_v)).unwrap();
    let record = run_on_twin(&program, twin.clone()).unwrap();
    let t0 = std::time::Instant::now();
    let id = identify(&program, &record, start, 2).unwrap();
    eprintln!("fit took {:?}", t0.elapsed());
    let truth = map_to_held(&NominalModel { amplifier: twin.amplifier, hysteresis: twin.hysteresis, mechanics: twin.mechanics }, &start);
    eprintln!("amp {:?}", id.amplifier);
    eprintln!("truth {:?}", truth);
    eprintln!("fit {:?}", id.model);
    let tv = [truth.hysteresis.k_l_n_per_a, truth.hysteresis.k_h_n_per_a, truth.hysteresis.beta, truth.hysteresis.gamma, truth.hysteresis.n, truth.mechanics.a1, truth.mechanics.a0];
    for (i, e) in id.stage.estimates.iter().enumerate() {
        eprintln!("{:12} truth {:12.6e} fit {:12.6e} ± {:10.3e}  err {:+.3} %", galfenol_ident::stage::PARAMETER_NAMES[i], tv[i], e.value, e.half_width_95, (e.value / tv[i] - 1.0) * 100.0);
    }
    eprintln!("resid {:e} start {:e} val {:?} evals {} {}", id.stage.residual_rms_m, id.start_residual_rms_m, id.validation_rms_m, id.stage.evaluations, id.stage.termination);
    eprintln!("dist {:?}", id.frf_displacement.as_ref().map(|f| f.distortion()));
}

#[test]
fn lab_control() {
    use galfenol_experiment::{Plan, run_plan};
    use galfenol_experiment::model_fit::{Protocol, model_fit};
    use galfenol_control::ControllerKind;
    let config = galfenol_settings::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../config/default.toml"))).unwrap();
    let twin = config.scenarios[0].twin.clone();
    let start = config.controller.model;
    let program = Program::build(&ProgramSpec::standard(twin.sample_period_s, config.controller.command_limit_v)).unwrap();
    let record = run_on_twin(&program, twin.clone()).unwrap();
    let id = identify(&program, &record, start, 2).unwrap();
    let truth = map_to_held(&NominalModel { amplifier: twin.amplifier, hysteresis: twin.hysteresis, mechanics: twin.mechanics }, &start);
    for (name, model) in [("table1", start), ("identified", id.model), ("truth", truth)] {
        let mut plan = Plan::new(&config, &[], &[ControllerKind::Hob, ControllerKind::HobDob]).unwrap();
        plan.controller.model = model;
        let results = run_plan(&plan, 2, &|_| {}).unwrap();
        for r in &results {
            eprintln!("{name:10} {:24} {:7} meas {:.4} true {:.4} noise {:.2} clamp {}", r.scenario, r.controller.name(), r.metrics.max_error_um, r.metrics.max_error_true_um, r.metrics.command_noise_v_rms, r.metrics.clamped_samples);
        }
        for f in [1.0, 100.0] {
            let fit = model_fit(&model, &twin, Protocol::for_frequency(&config.scenarios, f), 10.0).unwrap();
            eprintln!("{name:10} fig6 {f} Hz: {:.4}", fit.with_amplifier_um);
        }
    }
}
