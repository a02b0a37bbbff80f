//! `galfenol plot`: figures from an experiment's output directory (tracking per run, hysteresis
//! loop per scenario, and learning control's error per period when it wrote `learning.csv`) or
//! from a recording (tracking per run, latency percentiles from its .hlog).

use crate::cli::PlotArgs;
use crate::exit::BadInput;
use crate::plots::{self, PeriodErrors, Series};
use anyhow::Context;
use galfenol_experiment::output::{LEARNING_HEADER, TRACE_HEADER, read_trace};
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
        .filter(|p| {
            p.extension().is_some_and(|e| e == "csv")
                && p.file_name().is_some_and(|n| n != "summary.csv" && n != "runs.csv" && n != "learning.csv")
        })
        .filter(|p| std::fs::read_to_string(p).ok().and_then(|t| t.lines().next().map(|l| l == TRACE_HEADER.join(","))).unwrap_or(false))
        .collect();
    traces.sort();
    if traces.is_empty() {
        return Err(
            BadInput(format!("{} holds no experiment traces (files with the header {})", dir.display(), TRACE_HEADER.join(","))).into()
        );
    }
    // Read before drawing anything: a broken learning.csv stops the command before the figures.
    let learning_csv = dir.join("learning.csv");
    let learning = if learning_csv.is_file() { read_learning(&learning_csv)? } else { BTreeMap::new() };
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
    for (group, curves) in learning {
        if !curves.iter().any(|c| !c.true_max_um.is_empty() || !c.measured_max_um.is_empty()) {
            eprintln!(
                "warning: {}: {group}: no period has a finite, positive max error (no true position, or all 0): no learning figure",
                learning_csv.display()
            );
            continue;
        }
        written.extend(plots::learning(
            &out.join(format!("learning-{group}")),
            &format!("{group}: learning, max error per period"),
            &curves,
        )?);
    }
    Ok(written)
}

/// Read `learning.csv` (header [`LEARNING_HEADER`], one row per learned period): per
/// family-scenario, per controller in the order of the file, the max error of each period, true
/// and measured, in µm. Values a log axis cannot show (NaN: no true position; 0) are left out. A
/// wrong header, a row of the wrong length or a value that is not a number is bad input naming
/// the file and the line.
fn read_learning(path: &Path) -> anyhow::Result<BTreeMap<String, Vec<PeriodErrors>>> {
    let mut reader = csv::Reader::from_path(path).map_err(|e| BadInput(format!("cannot read {}: {e}", path.display())))?;
    let header: Vec<String> =
        reader.headers().map_err(|e| BadInput(format!("{}:1: {e}", path.display())))?.iter().map(str::to_owned).collect();
    if header != LEARNING_HEADER {
        return Err(BadInput(format!(
            "{}:1: the header is {}, not {} (learning.csv as `galfenol experiment` writes it)",
            path.display(),
            header.join(","),
            LEARNING_HEADER.join(",")
        ))
        .into());
    }
    let column = |name: &str| LEARNING_HEADER.iter().position(|c| *c == name).expect("a column of LEARNING_HEADER");
    let mut groups: BTreeMap<String, Vec<PeriodErrors>> = BTreeMap::new();
    let mut record = csv::StringRecord::new();
    loop {
        let at = reader.position().line();
        match reader.read_record(&mut record) {
            Ok(true) => {}
            Ok(false) => break,
            Err(e) => {
                let line = e.position().map_or(at, |p| p.line());
                return Err(BadInput(format!("{}:{line}: {e}", path.display())).into());
            }
        }
        let line = record.position().map_or(at, |p| p.line());
        let bad = |name: &str, what: &str| {
            BadInput(format!("{}:{line}: column {name} is not {what}: {:?}", path.display(), &record[column(name)]))
        };
        let number = |name: &str| record[column(name)].trim().parse::<f64>().map_err(|_| bad(name, "a number"));
        let count = |name: &str| record[column(name)].trim().parse::<u64>().map_err(|_| bad(name, "a whole number"));
        let period = count("period")? as f64;
        // Checked though not drawn: a file broken there is broken.
        number("start_s")?;
        number("rms_error_um")?;
        count("clamped_samples")?;
        count("period_samples")?;
        let (measured_um, true_um) = (number("max_error_um")?, number("max_error_true_um")?);
        let group = format!("{}-{}", &record[column("family")], &record[column("scenario")]);
        let controller = &record[column("controller")];
        let curves = groups.entry(group).or_default();
        let at = match curves.iter().position(|c| c.controller == controller) {
            Some(i) => i,
            None => {
                curves.push(PeriodErrors { controller: controller.to_owned(), true_max_um: Vec::new(), measured_max_um: Vec::new() });
                curves.len() - 1
            }
        };
        let c = &mut curves[at];
        if plots::on_log_axis(true_um) {
            c.true_max_um.push((period, true_um));
        }
        if plots::on_log_axis(measured_um) {
            c.measured_max_um.push((period, measured_um));
        }
    }
    Ok(groups)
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
