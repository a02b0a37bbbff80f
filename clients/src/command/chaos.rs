//! `galfenol chaos`: run the chaos soak (`crate::chaos`) and print its table; the work is there.

use crate::chaos::{self, Options, schedule::Budget};
use crate::cli::ChaosArgs;
use std::process::ExitCode;

pub fn run(args: ChaosArgs) -> anyhow::Result<ExitCode> {
    let budget = match (args.duration_s, args.faults) {
        (Some(s), _) => Budget::DurationS(s as f64),
        (None, n) => Budget::Faults(n.unwrap_or(16) as usize),
    };
    let opts = Options {
        config: args.config,
        instance: args.instance,
        seed: args.seed,
        budget,
        out: args.out.clone(),
        keep_trace: args.keep_trace,
    };
    let outcome = chaos::run(opts)?;
    print!("{}", chaos::render(&outcome));
    println!("files: {}/chaos.csv (one row per fault), chaos-summary.csv, daemon.log, daemon/runs.csv, sim-*.log", args.out.display());
    Ok(if outcome.passed() { ExitCode::SUCCESS } else { ExitCode::FAILURE })
}
