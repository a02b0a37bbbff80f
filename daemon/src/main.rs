//! `galfenold`: the real-time daemon. Parses arguments and hands them to the library
//! ([`galfenol_daemon::Daemon`]); the exit status says how it went (0, 1 failed, 2 bad input).

use clap::Parser;
use galfenol_control::ControllerKind;
use galfenol_daemon::{Daemon, Options, Outcome};
use galfenol_settings::TimingMode;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, Parser)]
#[command(name = "galfenold", version, about = "The galfenol real-time control daemon (HOB+DOB over iceoryx2)")]
struct Args {
    /// Configuration file (the same format as the experiments).
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    /// Instance prefix of the bus services [default: bus.instance of the file].
    #[arg(long, value_name = "NAME")]
    instance: Option<String>,
    /// "realtime" or "lockstep" [default: daemon.mode of the file].
    #[arg(long, value_name = "MODE", value_parser = mode)]
    mode: Option<TimingMode>,
    /// Run only these scenarios, in this order (repeatable) [default: all, in file order].
    #[arg(long = "scenario", value_name = "NAME", num_args = 1..)]
    scenarios: Vec<String>,
    /// Controller: nocomp, pid, hob, hobdob or excite [default: controller.kind of the file].
    #[arg(long, value_name = "NAME", value_parser = controller)]
    controller: Option<ControllerKind>,
    /// Run without learning control even where [controller.learning] enables it (the DOB keeps
    /// its own bandwidth).
    #[arg(long)]
    no_learning: bool,
    /// Write each run's trace (experiment CSV format) and runs.csv into this directory.
    #[arg(long, value_name = "DIR")]
    trace_dir: Option<PathBuf>,
    /// Skip the real-time set-up (normal scheduler, no memory locking): runs degraded, says so.
    #[arg(long)]
    no_rt: bool,
    /// Run the scenarios again and again until SIGTERM (service mode).
    #[arg(long)]
    forever: bool,
    /// Test only: hold every actuation this many µs before publishing it (an injected delay).
    #[arg(long, value_name = "US", default_value_t = 0, hide = true)]
    test_actuation_delay_us: u64,
    /// Test only: at the first tick at or after this release of every run (real time; the tick
    /// of the reference's time), the loop misses `--test-stall-ticks` releases after its
    /// actuation (an injected stall of the controller, DESIGN §13).
    #[arg(long, value_name = "K", requires = "test_stall_ticks", hide = true)]
    test_stall_at_tick: Option<u64>,
    /// Test only: with --test-stall-at-tick, the releases missed.
    #[arg(long, value_name = "L", requires = "test_stall_at_tick", hide = true)]
    test_stall_ticks: Option<u64>,
}

fn mode(name: &str) -> Result<TimingMode, String> {
    TimingMode::from_name(name).ok_or_else(|| format!("unknown mode \"{name}\"; expected {}", TimingMode::choice_list()))
}

fn controller(name: &str) -> Result<ControllerKind, String> {
    ControllerKind::parse_among(name, &ControllerKind::NAMED).map_err(|e| e.to_string())
}

fn main() -> ExitCode {
    galfenol_edge::init_logging("info");
    let args = Args::parse();
    let options = Options {
        instance: args.instance,
        mode: args.mode,
        scenarios: args.scenarios,
        controller: args.controller,
        trace_dir: args.trace_dir,
        no_rt: args.no_rt,
        no_learning: args.no_learning,
        forever: args.forever,
        test_actuation_delay_us: args.test_actuation_delay_us,
        test_stall: args.test_stall_at_tick.zip(args.test_stall_ticks),
        ..Options::default()
    };
    match Daemon::start(&args.config, options).and_then(Daemon::run) {
        Ok(Outcome::Done) => ExitCode::SUCCESS,
        Ok(Outcome::Aborted) => ExitCode::FAILURE,
        Err(e) => galfenol_edge::report("galfenold", &e, e.is_bad_input()),
    }
}
