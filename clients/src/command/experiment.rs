//! `galfenol experiment`: scenarios × controllers in-process, a results table beside the paper's
//! Table 2 and the reference simulation, traces and summary.csv on disk.

use crate::cli::ExperimentArgs;
use crate::exit::BadInput;
use comfy_table::{Cell, CellAlignment, Table, presets::UTF8_FULL_CONDENSED};
use galfenol_control::ControllerKind;
use galfenol_experiment::{Plan, output, paper, run_plan};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;

pub fn run(args: ExperimentArgs) -> anyhow::Result<()> {
    let config = super::load_config_with_model(&args.config, args.model.as_deref())?;
    let controllers = args
        .controllers
        .iter()
        .map(|name| {
            ControllerKind::from_name(name.trim()).ok_or_else(|| {
                BadInput(format!(
                    "--controller: unknown controller \"{name}\"; expected a comma-separated list of nocomp, pid, hob, hobdob"
                ))
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let mut plan = Plan::new(&config, &args.scenarios, &controllers).map_err(|e| BadInput(format!("--scenario: {e}")))?;
    if let Some(name) = &args.twin {
        let twin = config.twins.get(name).ok_or_else(|| {
            BadInput(format!(
                "--twin: {} has no [twin.{name}] (it has: {})",
                args.config.display(),
                config.twins.keys().cloned().collect::<Vec<_>>().join(", ")
            ))
        })?;
        for s in &mut plan.scenarios {
            // The scenario's disturbance stays: only the stage changes.
            let disturbance = s.twin.disturbance_v;
            s.twin = twin.clone();
            s.twin.disturbance_v = disturbance;
            s.twin_name = name.clone();
        }
    }
    plan.seed = args.seed;
    plan.noise_free = args.noise_free;
    let out_dir = args.out.unwrap_or_else(|| PathBuf::from("out").join(&config.family));
    super::prepare_out_dir(&out_dir)?;
    let threads = match args.threads {
        Some(0) => return Err(BadInput("--threads must be at least 1".into()).into()),
        Some(n) => n,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    };

    eprintln!(
        "running {} run(s) of family \"{}\" from {} ({} scenario(s) × {} controller(s){}) {}",
        plan.runs(),
        config.family,
        args.config.display(),
        plan.scenarios.len(),
        plan.controllers.len(),
        if plan.noise_free { ", noise-free" } else { "" },
        if args.ipc {
            "through galfenol-plant-sim and galfenold (lockstep over iceoryx2)".to_owned()
        } else {
            format!("in-process on {threads} thread(s)")
        }
    );
    let results = if args.ipc {
        let spinner = ProgressBar::new_spinner();
        spinner.enable_steady_tick(std::time::Duration::from_millis(200));
        let results = super::ipc::run_ipc(&plan, &args.config, args.no_rt, &|msg| spinner.set_message(msg.to_owned()))?;
        spinner.finish_and_clear();
        results
    } else {
        let bar = ProgressBar::new(plan.total_ticks());
        bar.set_style(
            ProgressStyle::with_template("{bar:40} {percent:>3}% {pos}/{len} ticks, {per_sec}, eta {eta}")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        let results = run_plan(&plan, threads, &|ticks| bar.inc(ticks))?;
        bar.finish_and_clear();
        results
    };

    let written = output::write_all(&out_dir, &results)?;
    println!("{}", table(&results, plan.noise_free));
    println!("wrote {} trace(s) and summary.csv to {}", written.len() - 1, out_dir.display());
    Ok(())
}

fn fmt(v: f64, digits: usize) -> String {
    format!("{v:.digits$}")
}

fn table(results: &[galfenol_experiment::RunResult], noise_free: bool) -> Table {
    let mut t = Table::new();
    t.load_preset(UTF8_FULL_CONDENSED);
    t.set_header([
        "family",
        "scenario",
        "controller",
        "max error µm",
        "max error (true) µm",
        "paper Table 2 µm",
        if noise_free { "design sim, noise-free µm" } else { "design sim, 2 nm noise µm" },
        "command noise V rms",
        "peak |u| V",
        "clamped",
    ]);
    for r in results {
        let m = &r.metrics;
        let paper = paper::table_2_um(&r.family, &r.scenario, r.controller);
        let design = if noise_free {
            paper::reference_simulation_noise_free_um(&r.family, &r.scenario, r.controller)
        } else {
            paper::reference_simulation_noisy_um(&r.family, &r.scenario, r.controller)
        };
        let opt = |v: Option<f64>| v.map_or_else(|| "—".to_owned(), |v| fmt(v, if noise_free { 5 } else { 3 }));
        let row = [
            Cell::new(&r.family),
            Cell::new(&r.scenario),
            Cell::new(r.controller.name()),
            Cell::new(fmt(m.max_error_um, 5)).set_alignment(CellAlignment::Right),
            Cell::new(fmt(m.max_error_true_um, 5)).set_alignment(CellAlignment::Right),
            Cell::new(opt(paper)).set_alignment(CellAlignment::Right),
            Cell::new(opt(design)).set_alignment(CellAlignment::Right),
            Cell::new(fmt(m.command_noise_v_rms, 2)).set_alignment(CellAlignment::Right),
            Cell::new(fmt(m.peak_command_v, 2)).set_alignment(CellAlignment::Right),
            Cell::new(m.clamped_samples).set_alignment(CellAlignment::Right),
        ];
        t.add_row(row);
    }
    t
}
