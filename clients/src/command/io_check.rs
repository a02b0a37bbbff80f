//! `galfenol io-check`: check a running I/O process against every rule of the I/O contract (the
//! session and the verdicts live in `galfenol_io::check`); prints the table and maps it to the exit
//! status: 0 every rule holds, 1 one fails (or the session could not run), 2 bad input.

use crate::cli::IoCheckArgs;
use crate::exit::BadInput;
use comfy_table::{ContentArrangement, Table, presets::UTF8_FULL_CONDENSED};
use galfenol_bus::ServiceNames;
use galfenol_io::check::{CheckOptions, RunIds, plan::MIN_CEILING_V};
use std::process::ExitCode;

pub fn run(args: IoCheckArgs) -> anyhow::Result<ExitCode> {
    let names = ServiceNames::new(&args.instance).map_err(|e| BadInput(format!("--instance: {e}")))?;
    let config = super::load_config(&args.config)?;
    let period_ns = (config.sample_period_s() * 1e9).round() as u64;
    if period_ns == 0 {
        return Err(BadInput(format!("{}: controller.sample_rate_hz gives a period below 1 ns", args.config.display())).into());
    }
    let (command_ceiling_v, ceiling_from) = match args.command_ceiling_v {
        Some(v) => (v, "--command-ceiling-v".to_owned()),
        None => (config.plant_sim.command_ceiling_v, format!("{}: plant_sim.command_ceiling_v", args.config.display())),
    };
    if !(command_ceiling_v.is_finite() && command_ceiling_v >= MIN_CEILING_V) {
        return Err(BadInput(format!(
            "{ceiling_from}: io-check tests a command ceiling of at least {} V (its own commands go up to ±0.5 V), got {command_ceiling_v}",
            MIN_CEILING_V
        ))
        .into());
    }
    let opts = CheckOptions {
        names,
        period_ns,
        actuation_timeout_ns: config.plant_sim.actuation_timeout_ns,
        command_ceiling_v,
        hardware: args.hardware,
        priority: args.priority,
        run_ids: RunIds::within(u32::try_from(config.scenarios.len()).unwrap_or(u32::MAX)),
    };
    let stop = galfenol_edge::stop_on_signals()?;
    println!(
        "galfenol io-check: instance \"{}\", T = {} µs, actuation timeout {} ms, command ceiling ±{} V, {}",
        args.instance,
        period_ns as f64 / 1e3,
        opts.actuation_timeout_ns / 1_000_000,
        opts.command_ceiling_v,
        if args.hardware { "hardware (LOCKSTEP must be refused)" } else { "simulator (LOCKSTEP must be answered)" }
    );
    let outcome = galfenol_io::check::check(&opts, &stop)?;
    let report = &outcome.report;

    let mut table = Table::new();
    table.load_preset(UTF8_FULL_CONDENSED).set_content_arrangement(ContentArrangement::Dynamic).set_header(["rule", "verdict", "evidence"]);
    if table.width().is_none() {
        table.set_width(140);
    }
    for row in &report.rows {
        table.add_row([format!("{}. {}", row.rule.number(), row.rule.title()), row.verdict.name().to_owned(), row.evidence.clone()]);
    }
    println!("{table}");
    for note in &report.notes {
        println!("note: {note}");
    }
    println!("{}", outcome.watchdog.declared);
    if let Some(warning) = &outcome.watchdog.warning {
        println!("WARNING: {warning}");
    }
    println!("{}", report.summary());
    Ok(if report.holds() { ExitCode::SUCCESS } else { ExitCode::FAILURE })
}
