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
    let config = super::load_config_with(&args.config.path, args.model.as_deref(), args.no_learning)?;
    let controllers = args
        .controllers
        .iter()
        .map(|name| {
            ControllerKind::parse_among(name.trim(), &ControllerKind::ALL)
                .map_err(|e| BadInput(format!("--controller: {e} (a comma-separated list)")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let mut plan = Plan::new(&config, &args.scenarios, &controllers).map_err(|e| BadInput(format!("--scenario: {e}")))?;
    if let Some(name) = &args.twin {
        let twin = config.twins.get(name).ok_or_else(|| {
            BadInput(format!(
                "--twin: {} has no [twin.{name}] (it has: {})",
                args.config.path.display(),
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
    // The check before anything moves, against the DOB of hobdob when it runs.
    let check_kind = if controllers.contains(&ControllerKind::HobDob) { ControllerKind::HobDob } else { config.controller.kind };
    super::check_reference::before_running(&config, check_kind, &plan.scenarios.iter().map(|s| s.name.clone()).collect::<Vec<_>>())?;
    plan.seed = args.seed;
    plan.noise_free = args.noise_free;
    plan.stall = stall_at(&args)?;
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
        args.config.path.display(),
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
        let results = super::ipc::run_ipc(&plan, &args.config.path, args.no_rt, &|msg| spinner.set_message(msg.to_owned()))?;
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
    let learned = results.iter().any(|r| r.learning.is_some());
    if learned {
        println!("{}", learning_table(&results));
    }
    if let Some(t) = moves_table(&plan, &results) {
        println!("{t}");
    }
    if plan.stall.is_some() {
        println!("{}", stall_table(&results, config.controller.lookahead.is_some()));
    }
    let traces = written.len() - 1 - usize::from(learned);
    println!(
        "wrote {traces} trace(s), summary.csv{} to {}",
        if learned { " and learning.csv (every period)" } else { "" },
        out_dir.display()
    );
    Ok(())
}

/// `--stall-at-s S|steepest` with `--stall-ticks L` (clap makes each require the other).
fn stall_at(args: &ExperimentArgs) -> anyhow::Result<Option<galfenol_experiment::plan::StallAt>> {
    use galfenol_experiment::plan::{StallAt, StallPoint};
    let (Some(at), Some(ticks)) = (&args.stall_at_s, args.stall_ticks) else { return Ok(None) };
    let at = match at.trim() {
        "steepest" => StallPoint::Steepest,
        s => match s.parse::<f64>() {
            Ok(v) if v.is_finite() && v >= 0.0 => StallPoint::AtS(v),
            _ => return Err(BadInput(format!("--stall-at-s: a time in s >= 0 or \"steepest\", got \"{s}\"")).into()),
        },
    };
    if ticks == 0 {
        return Err(BadInput("--stall-ticks must be at least 1".into()).into());
    }
    Ok(Some(StallAt { at, ticks }))
}

/// What each run's stall gave the stage, and its true max error.
fn stall_table(results: &[galfenol_experiment::RunResult], lookahead: bool) -> Table {
    let mut t = Table::new();
    t.load_preset(UTF8_FULL_CONDENSED);
    t.set_header([
        "scenario".to_owned(),
        "controller".into(),
        format!("stall (look-ahead {})", if lookahead { "on" } else { "off: held" }),
        "predicted".into(),
        "held".into(),
        "safe state".into(),
        "max true error µm".into(),
    ]);
    for r in results {
        let Some((stall, counts)) = r.stall else { continue };
        t.add_row([
            Cell::new(&r.scenario),
            Cell::new(r.controller.name()),
            Cell::new(format!("{} ticks from tick {}", stall.ticks, stall.at_tick)),
            Cell::new(counts.predicted).set_alignment(CellAlignment::Right),
            Cell::new(counts.held).set_alignment(CellAlignment::Right),
            Cell::new(counts.safe_state).set_alignment(CellAlignment::Right),
            Cell::new(format!("{:.4}", r.metrics.max_error_true_um)).set_alignment(CellAlignment::Right),
        ]);
    }
    t
}

/// Point-to-point figures of the `moves` scenarios (worst over their moves, true position).
fn moves_table(plan: &Plan, results: &[galfenol_experiment::RunResult]) -> Option<Table> {
    use galfenol_experiment::moves::{SETTLING_BAND_FRACTION, move_figures};
    let mut t = Table::new();
    t.load_preset(UTF8_FULL_CONDENSED);
    t.set_header([
        "scenario".to_owned(),
        "controller".into(),
        "moves".into(),
        "max overshoot nm".into(),
        format!("max settling ms (±{:.0} % of the step)", 100.0 * SETTLING_BAND_FRACTION),
        "max settled error nm (dwell's 2nd half)".into(),
    ]);
    let mut any = false;
    for r in results {
        let Some(scenario) = plan.scenarios.iter().find(|s| s.name == r.scenario) else { continue };
        let Some(figures) = move_figures(scenario, &r.trace) else { continue };
        any = true;
        let overshoot = figures.iter().map(|f| f.overshoot_m).fold(0.0, f64::max);
        let settled = figures.iter().map(|f| f.settled_error_m).fold(0.0, f64::max);
        let settling = if figures.iter().any(|f| f.settling_s.is_none()) {
            "not within the dwell".to_owned()
        } else {
            fmt(figures.iter().filter_map(|f| f.settling_s).fold(0.0, f64::max) * 1e3, 2)
        };
        t.add_row([
            Cell::new(&r.scenario),
            Cell::new(r.controller.name()),
            Cell::new(figures.len()).set_alignment(CellAlignment::Right),
            Cell::new(fmt(overshoot * 1e9, 2)).set_alignment(CellAlignment::Right),
            Cell::new(settling).set_alignment(CellAlignment::Right),
            Cell::new(fmt(settled * 1e9, 2)).set_alignment(CellAlignment::Right),
        ]);
    }
    any.then_some(t)
}

/// Learning control's convergence (DESIGN §9): true max error per period, µm.
fn learning_table(results: &[galfenol_experiment::RunResult]) -> Table {
    let mut t = Table::new();
    t.load_preset(UTF8_FULL_CONDENSED);
    let shown = [0usize, 1, 2, 3, 5, 10];
    let mut header: Vec<String> = vec!["scenario".into(), "controller".into(), "periods".into()];
    header.extend(shown.iter().map(|p| if *p == 0 { "period 0 (plain) µm".to_owned() } else { format!("{p}") }));
    header.extend(["last µm".into(), "first ≤ 2× final (later above)".into(), "DESIGN §9 true µm".into()]);
    t.set_header(header);
    for r in results {
        let Some(l) = &r.learning else { continue };
        let at = |i: usize| l.periods.get(i).map_or_else(|| "—".to_owned(), |p| fmt(p.max_error_true_m * 1e6, 4));
        let mut row = vec![Cell::new(&r.scenario), Cell::new(r.controller.name()), Cell::new(l.periods.len())];
        row.extend(shown.iter().map(|&i| Cell::new(at(i)).set_alignment(CellAlignment::Right)));
        row.push(Cell::new(l.periods.len().checked_sub(1).map_or_else(|| "—".to_owned(), at)).set_alignment(CellAlignment::Right));
        // "Final": the scored periods' worst (at least the last 2).
        let scored = l.scored_periods.max(2);
        let settled = l.first_within(2.0, scored).map_or_else(|| "—".to_owned(), |(p, above)| format!("{p} ({above})"));
        row.push(Cell::new(settled).set_alignment(CellAlignment::Right));
        let design = paper::learning_reference(&r.family, &r.scenario, r.controller);
        row.push(Cell::new(design.map_or_else(|| "—".to_owned(), |(_, t, _)| fmt(t, 4))).set_alignment(CellAlignment::Right));
        t.add_row(row);
    }
    t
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
