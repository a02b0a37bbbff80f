//! `galfenol experiment --ipc`: the experiment plan run through the real processes in lockstep
//! (one plant simulator per noise setting, one daemon per controller), the daemon's traces read
//! back and measured by the same code as in-process runs, so both give the same files.

use crate::launch::{Guarded, sibling, start_plant_sim};
use anyhow::{Context, bail};
use galfenol_experiment::output::{read_trace, trace_file_name};
use galfenol_experiment::{Plan, RunResult, metrics};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

/// Run `plan` (from `config_path`) through the processes; `no_rt` passes `--no-rt` to both.
pub fn run_ipc(plan: &Plan, config_path: &Path, no_rt: bool, progress: &dyn Fn(&str)) -> anyhow::Result<Vec<RunResult>> {
    let work = tempdir()?;
    let has_noise = !plan.noise_free && plan.scenarios.iter().any(|s| s.twin.sensor_noise_rms_m > 0.0);
    let mut passes = vec![("noisy", plan.noise_free)];
    if has_noise {
        passes.push(("clean", true));
    }
    for (pass, noise_free) in &passes {
        let instance = format!("exp-{}-{pass}", std::process::id());
        let mut common = vec!["--config".to_owned(), config_path.display().to_string(), "--instance".to_owned(), instance.clone()];
        if no_rt {
            common.push("--no-rt".into());
        }
        let mut sim_args = common.clone();
        if let Some(seed) = plan.seed {
            sim_args.extend(["--seed".into(), seed.to_string()]);
        }
        if *noise_free {
            sim_args.push("--noise-free".into());
        }
        let mut sim = start_plant_sim(&sim_args)?;
        for kind in &plan.controllers {
            progress(&format!("{pass} pass, {kind}: galfenold in lockstep on instance {instance}"));
            let dir = work.path.join(pass).join(kind.name());
            let mut daemon_args = common.clone();
            daemon_args.extend([
                "--mode".into(),
                "lockstep".into(),
                "--controller".into(),
                kind.name().into(),
                "--trace-dir".into(),
                dir.display().to_string(),
            ]);
            // Learning as the in-process plan has it (only hob and hobdob learn).
            if plan.scenarios.first().is_none_or(|s| plan.law(s, *kind).learning.is_none()) {
                daemon_args.push("--no-learning".into());
            }
            daemon_args.push("--scenario".into());
            daemon_args.extend(plan.scenarios.iter().map(|s| s.name.clone()));
            let daemon =
                Guarded::spawn("galfenold", Command::new(sibling("galfenold")?).args(&daemon_args).stdout(std::process::Stdio::null()))?;
            let status = daemon.wait(Duration::from_secs(3600))?;
            if !status.success() {
                bail!("galfenold ({kind}, {pass} pass) failed: {status}; its messages are above");
            }
        }
        sim.terminate();
        sim.wait(Duration::from_secs(5))?;
    }

    let mut results = Vec::new();
    for scenario in &plan.scenarios {
        for kind in &plan.controllers {
            let file = trace_file_name(&plan.family, &scenario.name, kind.name());
            let noisy_dir = work.path.join("noisy").join(kind.name());
            let trace = read_trace(&noisy_dir.join(&file))?;
            let clean = if has_noise { Some(read_trace(&work.path.join("clean").join(kind.name()).join(&file))?) } else { None };
            let mut m = metrics(&trace, clean.as_deref(), scenario.error_window_s);
            m.clamped_samples = clamped(&noisy_dir.join("runs.csv"), &scenario.name)?;
            let learning = galfenol_experiment::LearningRun::of(&plan.law(scenario, *kind), scenario, &trace);
            results.push(RunResult {
                family: plan.family.clone(),
                scenario: scenario.name.clone(),
                controller: *kind,
                metrics: m,
                trace,
                learning,
                stall: None,
            });
        }
    }
    Ok(results)
}

/// The clamped-sample count of `scenario` from the daemon's runs.csv.
fn clamped(runs_csv: &Path, scenario: &str) -> anyhow::Result<u64> {
    let mut r = csv::Reader::from_path(runs_csv).with_context(|| format!("reading {}", runs_csv.display()))?;
    let header: HashMap<String, usize> = r.headers()?.iter().enumerate().map(|(i, h)| (h.to_owned(), i)).collect();
    let column = |name: &str| header.get(name).copied().ok_or_else(|| anyhow::anyhow!("{}: no column \"{name}\"", runs_csv.display()));
    let (si, ci) = (column("scenario")?, column("clamped")?);
    for (line, rec) in r.records().enumerate() {
        let rec = rec?;
        let field =
            |i: usize, name: &str| rec.get(i).ok_or_else(|| anyhow::anyhow!("{}: row {} has no \"{name}\"", runs_csv.display(), line + 2));
        if field(si, "scenario")? == scenario {
            let value = field(ci, "clamped")?;
            return value.parse().with_context(|| format!("{}: row {}: clamped = \"{value}\"", runs_csv.display(), line + 2));
        }
    }
    bail!("{} has no run of scenario {scenario}", runs_csv.display())
}

struct TempDir {
    path: PathBuf,
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.path);
    }
}

fn tempdir() -> anyhow::Result<TempDir> {
    let path = std::env::temp_dir().join(format!("galfenol-ipc-{}", std::process::id()));
    std::fs::create_dir_all(&path).with_context(|| format!("creating {}", path.display()))?;
    Ok(TempDir { path })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_runs_csv_without_the_column_or_with_a_short_row_is_an_error_that_names_it() {
        let dir = tempdir().unwrap();
        let path = dir.path.join("runs.csv");
        std::fs::write(&path, "family,scenario\nlab,1hz\n").unwrap();
        let e = clamped(&path, "1hz").unwrap_err().to_string();
        assert!(e.contains("no column \"clamped\""), "{e}");
        std::fs::write(&path, "scenario,clamped\n1hz,3\n100hz\n").unwrap();
        assert_eq!(clamped(&path, "1hz").unwrap(), 3);
        // A ragged row: the csv reader's own error names the line.
        let e = format!("{:#}", clamped(&path, "100hz").unwrap_err());
        assert!(e.contains("line: 3"), "{e}");
        std::fs::write(&path, "scenario,clamped\n1hz,lots\n").unwrap();
        let e = format!("{:#}", clamped(&path, "1hz").unwrap_err());
        assert!(e.contains("clamped = \"lots\""), "{e}");
    }
}
