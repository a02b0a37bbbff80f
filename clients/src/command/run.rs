//! `galfenol run`: the main job. Starts the plant simulator and the daemon (real time by default),
//! runs the scenarios one after the other with the daemon printing each result, and stops both
//! cleanly, on completion or on Ctrl-C. With `--stall-at-s`, the daemon's injected stall
//! (`--test-stall-at-tick`, DESIGN §13), checked here before anything starts.

use crate::cli::RunArgs;
use crate::exit::BadInput;
use crate::launch::{Guarded, sibling, start_plant_sim};
use galfenol_settings::{Config, Scenario, TimingMode};
use std::process::Command;
use std::sync::atomic::Ordering;
use std::time::Duration;

pub fn run(args: RunArgs) -> anyhow::Result<()> {
    // Validate before anything starts: a broken file starts nothing.
    let config = super::load_config(&args.config.path)?;
    let instance = args.instance.clone().unwrap_or_else(|| config.instance.clone());
    // The check before anything moves (the daemon repeats it): nothing starts for a refused scenario.
    let kind = super::check_reference::controller_kind(&config, args.controller.as_deref())?;
    super::check_reference::before_running(&config, kind, &args.scenarios)?;
    let stall = match (&args.stall_at_s, args.stall_ticks) {
        (Some(at), Some(ticks)) => Some(stall_knob(&config, &args, at, ticks)?),
        _ => None,
    };
    // Ctrl-C reaches the whole process group: both children stop themselves; we only wait.
    let interrupted = galfenol_edge::stop_on_signals()?;
    let config_arg = args.config.path.display().to_string();
    let mut sim_args = vec!["--config".to_owned(), config_arg.clone(), "--instance".to_owned(), instance.clone()];
    let mut daemon_args = sim_args.clone();
    if args.no_rt {
        sim_args.push("--no-rt".into());
        daemon_args.push("--no-rt".into());
    }
    if let Some(mode) = &args.mode {
        daemon_args.extend(["--mode".into(), mode.clone()]);
    }
    if let Some(c) = &args.controller {
        daemon_args.extend(["--controller".into(), c.clone()]);
    }
    if args.no_learning {
        daemon_args.push("--no-learning".into());
    }
    if !args.scenarios.is_empty() {
        daemon_args.push("--scenario".into());
        daemon_args.extend(args.scenarios.iter().cloned());
    }
    if let Some(dir) = &args.trace_dir {
        daemon_args.extend(["--trace-dir".into(), dir.display().to_string()]);
    }
    if let Some(s) = stall {
        daemon_args.extend(["--test-stall-at-tick".into(), s.after_tick.to_string(), "--test-stall-ticks".into(), s.ticks.to_string()]);
        eprintln!(
            "stall: in every run the loop misses {} releases after tick {} (ticks {}..={}, from t = {} s); {}",
            s.ticks,
            s.after_tick,
            s.after_tick + 1,
            s.after_tick + s.ticks,
            (s.after_tick + 1) as f64 * config.sample_period_s(),
            if config.controller.lookahead.is_some() {
                "[controller.lookahead] is on: the I/O side plays the predicted commands"
            } else {
                "no [controller.lookahead]: the I/O side holds the last command"
            }
        );
    }
    eprintln!("starting galfenol-plant-sim and galfenold on instance \"{instance}\" ({})", args.config.path.display());
    let mut sim = start_plant_sim(&sim_args)?;
    let daemon = Guarded::spawn("galfenold", Command::new(sibling("galfenold")?).args(&daemon_args))?;
    let daemon_status = daemon.wait(Duration::from_secs(24 * 3600))?;
    sim.terminate();
    let sim_status = sim.wait(Duration::from_secs(5))?;
    if interrupted.load(Ordering::Relaxed) {
        eprintln!("stopped by Ctrl-C: both processes exited (daemon {daemon_status}, simulator {sim_status})");
        return Ok(());
    }
    if !daemon_status.success() {
        anyhow::bail!("galfenold failed ({daemon_status}); its messages are above");
    }
    if !sim_status.success() {
        anyhow::bail!("galfenol-plant-sim failed ({sim_status}); its messages are above");
    }
    Ok(())
}

/// The daemon's injected stall: the loop runs tick `after_tick` and misses the `ticks` releases
/// after it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Stall {
    after_tick: u64,
    ticks: u64,
}

/// `--stall-at-s S|steepest --stall-ticks L` as the daemon's stall: the first stalled tick is the
/// one at S (round(S/T)), as in `galfenol experiment`, so the loop's last tick before it is one
/// earlier. Refused: L = 0, S not a time >= one period, a lockstep run, a stall that does not end
/// before the last tick of every run, and `steepest` for scenarios whose steepest ticks differ
/// (the daemon stalls at the same tick of every run).
fn stall_knob(config: &Config, args: &RunArgs, at: &str, ticks: u64) -> Result<Stall, BadInput> {
    use galfenol_experiment::{plan::STALL_RECOVERY_ROOM_TICKS, stall::steepest_tick};
    if ticks == 0 {
        return Err(BadInput("--stall-ticks must be at least 1".into()));
    }
    let mode = match &args.mode {
        Some(name) => TimingMode::from_name(name)
            .ok_or_else(|| BadInput(format!("--mode: unknown mode \"{name}\"; expected {}", TimingMode::choice_list())))?,
        None => config.daemon.mode,
    };
    if mode != TimingMode::Realtime {
        return Err(BadInput(format!(
            "--stall-at-s: the stall is injected in real time only, and this run is {} (--mode or daemon.mode)",
            mode.name()
        )));
    }
    let scenarios: Vec<&Scenario> = if args.scenarios.is_empty() {
        config.scenarios.iter().collect()
    } else {
        args.scenarios.iter().filter_map(|n| config.scenario(n)).collect()
    };
    let period_s = config.sample_period_s();
    let first = match at.trim() {
        "steepest" => {
            let ticks_of: Vec<(&str, u64)> =
                scenarios.iter().map(|s| (s.name.as_str(), steepest_tick(s, period_s, ticks + STALL_RECOVERY_ROOM_TICKS))).collect();
            match ticks_of.as_slice() {
                [] => return Err(BadInput("--stall-at-s steepest: no scenario to run".into())),
                [(_, k), rest @ ..] if rest.iter().all(|(_, r)| r == k) => *k,
                _ => {
                    return Err(BadInput(format!(
                        "--stall-at-s steepest: the daemon stalls at the same tick of every run, and the scenarios' steepest ticks differ ({}); run one --scenario, or give a time in s",
                        ticks_of.iter().map(|(n, k)| format!("{n} {k}")).collect::<Vec<_>>().join(", ")
                    )));
                }
            }
        }
        s => match s.parse::<f64>() {
            Ok(v) if v.is_finite() && v >= 0.0 => {
                let k = (v / period_s).round() as u64;
                if k == 0 {
                    return Err(BadInput(format!(
                        "--stall-at-s {s}: the loop runs the first tick before it can miss a release: at least {period_s} s"
                    )));
                }
                k
            }
            _ => return Err(BadInput(format!("--stall-at-s: a time in s >= 0 or \"steepest\", got \"{s}\""))),
        },
    };
    if let Some(short) = scenarios.iter().find(|s| first.saturating_add(ticks) >= s.ticks) {
        return Err(BadInput(format!(
            "--stall-at-s {} --stall-ticks {ticks}: the stall (ticks {first}..={}) does not end before the last tick of scenario \"{}\" ({} ticks, {} s)",
            at.trim(),
            first + ticks - 1,
            short.name,
            short.ticks,
            short.duration_s
        )));
    }
    Ok(Stall { after_tick: first - 1, ticks })
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    fn args(extra: &[&str]) -> RunArgs {
        let cli = crate::cli::Cli::try_parse_from([&["galfenol", "run", "--config", "config/default.toml"][..], extra].concat()).unwrap();
        match cli.command {
            crate::cli::Command::Run(a) => a,
            other => panic!("{other:?}"),
        }
    }

    fn lab() -> Config {
        galfenol_settings::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/default.toml")).unwrap()
    }

    #[test]
    fn a_time_is_the_first_stalled_tick_and_steepest_is_the_experiments() {
        let config = lab();
        // 10 kHz: t = 0.1 s is tick 1000, so the loop runs tick 999 and misses 1000..=1029.
        assert_eq!(stall_knob(&config, &args(&["--scenario", "1hz"]), "0.1", 30).unwrap(), Stall { after_tick: 999, ticks: 30 });
        let scenario = config.scenario("100hz").unwrap();
        let steepest = galfenol_experiment::stall::steepest_tick(
            scenario,
            config.sample_period_s(),
            30 + galfenol_experiment::plan::STALL_RECOVERY_ROOM_TICKS,
        );
        assert_eq!(
            stall_knob(&config, &args(&["--scenario", "100hz"]), "steepest", 30).unwrap(),
            Stall { after_tick: steepest - 1, ticks: 30 }
        );
    }

    #[test]
    fn bad_stalls_are_refused_naming_what_is_wrong() {
        let config = lab();
        let refused = |extra: &[&str], at: &str, ticks: u64| stall_knob(&config, &args(extra), at, ticks).unwrap_err().to_string();
        assert!(refused(&[], "1", 0).contains("--stall-ticks must be at least 1"));
        for bad in ["-0.5", "soon", "NaN", "inf"] {
            let e = refused(&["--scenario", "1hz"], bad, 30);
            assert!(e.contains("--stall-at-s") && e.contains(&format!("\"{bad}\"")), "{bad}: {e}");
        }
        assert!(refused(&["--scenario", "1hz"], "0", 30).contains("before it can miss a release"));
        // 1hz is 30 000 ticks: a stall from tick 29 990 for 10 ticks leaves no tick to come back on.
        let e = refused(&["--scenario", "1hz"], "2.999", 10);
        assert!(e.contains("does not end before the last tick of scenario \"1hz\"") && e.contains("30000 ticks"), "{e}");
        assert!(stall_knob(&config, &args(&["--scenario", "1hz"]), "2.999", 9).is_ok(), "ends on the tick before the last");
        // Every run stalls at the same tick: 0.2 s is inside 1hz (3 s), beyond 100hz (0.25 s) once long enough.
        let e = refused(&["--scenario", "1hz", "--scenario", "100hz"], "0.2", 600);
        assert!(e.contains("scenario \"100hz\""), "{e}");
        let e = refused(&["--scenario", "1hz", "--scenario", "100hz"], "steepest", 30);
        assert!(e.contains("steepest ticks differ") && e.contains("1hz ") && e.contains("100hz "), "{e}");
        let e = refused(&["--scenario", "1hz", "--mode", "lockstep"], "1", 30);
        assert!(e.contains("real time only") && e.contains("lockstep"), "{e}");
        assert!(refused(&["--scenario", "1hz", "--mode", "fast"], "1", 30).contains("--mode: unknown mode \"fast\""));
    }
}
