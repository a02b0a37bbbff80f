//! Identification timing (issue 14: the fit under 10 s on this machine). A bench binary that
//! prints its figures: the lab twin's standard program (excitation seconds at 10 kHz), the time to
//! play it into the twin in-process (the baseline of this run), the FRFs, and the whole fit, on
//! one thread and on two. `cargo bench -p galfenol-ident`.

use galfenol_ident::identify::{frfs, identify};
use galfenol_ident::program::{Program, ProgramSpec};
use galfenol_ident::record::run_on_twin;
use std::time::Instant;

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    let config =
        galfenol_settings::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/default.toml"))).expect("config");
    let twin = config.twins["stage"].clone();
    let program = Program::build(&ProgramSpec::standard(twin.sample_period_s, config.controller.command_limit_v)).expect("program");
    let best = |f: &mut dyn FnMut()| {
        (0..3)
            .map(|_| {
                let t0 = Instant::now();
                f();
                t0.elapsed().as_secs_f64()
            })
            .fold(f64::INFINITY, f64::min)
    };
    let mut record = None;
    let play_s = best(&mut || record = Some(run_on_twin(&program, twin.clone()).expect("twin")));
    let record = record.expect("ran");
    let frf_s = best(&mut || {
        frfs(&program, &record).expect("frf");
    });
    println!(
        "excitation: {:.1} s of command at {} Hz ({} samples)",
        program.duration_s(),
        (1.0 / twin.sample_period_s).round(),
        record.len()
    );
    println!("baseline, playing it into the twin in-process: {play_s:.3} s");
    println!("FRFs of u → I and u → y: {frf_s:.4} s ({:.3}× the baseline)", frf_s / play_s);
    for threads in [1, 2] {
        let mut evals = 0;
        let fit_s = best(&mut || evals = identify(&program, &record, config.controller.model, threads).expect("fit").stage.evaluations);
        println!(
            "whole identification on {threads} thread(s): {fit_s:.2} s ({:.1}× the baseline; {evals} evaluations; target < 10 s)",
            fit_s / play_s
        );
    }
}
