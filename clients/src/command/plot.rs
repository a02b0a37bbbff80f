//! `galfenol plot`: figures from an experiment's output directory (tracking per run, hysteresis
//! loop per scenario) or from a recording (tracking per run, latency percentiles from its .hlog).

use crate::cli::PlotArgs;
use crate::exit::BadInput;
use crate::plots::{self, Series};
use anyhow::Context;
use galfenol_experiment::output::{TRACE_HEADER, read_trace};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

pub fn run(args: PlotArgs) -> anyhow::Result<()> {
    let input = &args.input;
    if !input.exists() && !input.with_extension("csv").exists() {
        return Err(BadInput(format!(
            "--input: {} does not exist (an experiment's output directory, or a recording's PREFIX)",
            input.display()
        ))
        .into());
    }
    std::fs::create_dir_all(&args.out).map_err(|e| BadInput(format!("--out: cannot create {}: {e}", args.out.display())))?;
    let written = if input.is_dir() { experiment(input, &args.out)? } else { recording(input, &args.out)? };
    for f in &written {
        println!("wrote {}", f.display());
    }
    Ok(())
}

fn experiment(dir: &Path, out: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut traces: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "csv") && p.file_name().is_some_and(|n| n != "summary.csv" && n != "runs.csv"))
        .filter(|p| std::fs::read_to_string(p).ok().and_then(|t| t.lines().next().map(|l| l == TRACE_HEADER.join(","))).unwrap_or(false))
        .collect();
    traces.sort();
    if traces.is_empty() {
        return Err(
            BadInput(format!("{} holds no experiment traces (files with the header {})", dir.display(), TRACE_HEADER.join(","))).into()
        );
    }
    let mut written = Vec::new();
    // family-scenario → (controller, rows)
    let mut groups: BTreeMap<String, Vec<(String, Vec<galfenol_experiment::TraceRow>)>> = BTreeMap::new();
    for path in &traces {
        let stem = path.file_stem().unwrap().to_string_lossy().into_owned();
        let rows = read_trace(path)?;
        let um = |f: fn(&galfenol_experiment::TraceRow) -> f64| rows.iter().map(|r| (r.t_s, f(r) * 1e6)).collect::<Vec<_>>();
        written.extend(plots::tracking(
            &out.join(&stem),
            &stem,
            &Series { name: "reference x_d".into(), points: um(|r| r.signals.reference_m) },
            &Series { name: "output y".into(), points: um(|r| r.signals.measured_m) },
            &Series { name: "error".into(), points: um(|r| r.signals.reference_m - r.signals.measured_m) },
        )?);
        let (group, controller) = stem.rsplit_once('-').map(|(g, c)| (g.to_owned(), c.to_owned())).unwrap_or((stem.clone(), String::new()));
        groups.entry(group).or_default().push((controller, rows));
    }
    for (group, runs) in groups {
        // The loop after the fade-in: the second half of the run.
        let tail = |rows: &[galfenol_experiment::TraceRow]| rows.len() / 2;
        let current: Vec<Series> = runs
            .iter()
            .filter(|(c, _)| c != "pid")
            .map(|(c, rows)| Series {
                name: c.clone(),
                points: rows[tail(rows)..].iter().map(|r| (r.signals.current_estimate_a, r.signals.measured_m * 1e6)).collect(),
            })
            .collect();
        let io: Vec<Series> = runs
            .iter()
            .map(|(c, rows)| Series {
                name: c.clone(),
                points: rows[tail(rows)..].iter().map(|r| (r.signals.reference_m * 1e6, r.signals.measured_m * 1e6)).collect(),
            })
            .collect();
        written.extend(plots::hysteresis(&out.join(format!("hysteresis-{group}")), &current, &io)?);
    }
    Ok(written)
}

fn recording(prefix: &Path, out: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let csv_path = prefix.with_extension("csv");
    let mut reader = csv::Reader::from_path(&csv_path).with_context(|| format!("reading {}", csv_path.display()))?;
    let header: Vec<String> = reader.headers()?.iter().map(str::to_owned).collect();
    if header != crate::command::record::record_header() {
        return Err(BadInput(format!("{} is not a galfenol recording (header {:?})", csv_path.display(), header)).into());
    }
    /// Per run: reference, output and error against time, µm.
    type Curves = (Vec<(f64, f64)>, Vec<(f64, f64)>, Vec<(f64, f64)>);
    let mut runs: BTreeMap<u32, Curves> = BTreeMap::new();
    for (line, rec) in reader.records().enumerate() {
        let rec = rec?;
        let f = |i: usize| {
            rec[i]
                .parse::<f64>()
                .map_err(|_| BadInput(format!("{}:{}: column {} is not a number", csv_path.display(), line + 2, header[i])))
        };
        let run = f(0)? as u32;
        let t = f(2)?;
        let entry = runs.entry(run).or_default();
        entry.0.push((t, f(8)? * 1e6));
        entry.1.push((t, f(9)? * 1e6));
        entry.2.push((t, f(10)? * 1e6));
    }
    let name = prefix.file_name().map_or("recording".into(), |n| n.to_string_lossy().into_owned());
    let mut written = Vec::new();
    for (run, (x, y, e)) in runs {
        written.extend(plots::tracking(
            &out.join(format!("{name}-run{run}")),
            &format!("{name}, run {run}"),
            &Series { name: "reference x_d".into(), points: x },
            &Series { name: "output y".into(), points: y },
            &Series { name: "error".into(), points: e },
        )?);
    }
    let hlog = prefix.with_extension("hlog");
    if hlog.exists() {
        let merged = crate::telemetry::read_hlog(&hlog)?;
        let spectra: Vec<Series> =
            merged.iter().filter(|(_, h)| !h.is_empty()).map(|(tag, h)| Series { name: tag.clone(), points: plots::spectrum(h) }).collect();
        if !spectra.is_empty() {
            written.extend(plots::latency(&out.join(format!("{name}-latency")), &format!("{name}: latency percentiles"), &spectra)?);
        }
    }
    Ok(written)
}
