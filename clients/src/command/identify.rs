//! `galfenol identify`: build the excitation program from the arguments (refused before anything
//! moves), play it into the twin, identify (`galfenol-ident`), and write DIR/model.toml, the record,
//! the FRF table and the report figures; print the parameter table and the residuals. Every file
//! is written whole (a temporary file renamed into place, `galfenol_trace::durable`): on a full
//! disk or a read-only directory the error names the file and the OS error, and an older file of
//! the same name is left as it was.

use crate::cli::IdentifyArgs;
use crate::exit::BadInput;
use crate::plots::{self, BodePanel, Series};
use comfy_table::{Table, presets::UTF8_FULL_CONDENSED};
use galfenol_control::NominalModel;
use galfenol_control::excitation::Spectrum;
use galfenol_ident::frf::Frf;
use galfenol_ident::identify::{Identification, frfs, identify, map_to_held, model_record, predicted_displacement_m};
use galfenol_ident::model_file::{RESIDUAL_WARNING_FACTOR, model_toml};
use galfenol_ident::program::{LoopsSegment, MultisineSegment, Program, ProgramSpec, read_command_csv};
use galfenol_ident::record::{Record, run_on_twin};
use galfenol_ident::stage::PARAMETER_NAMES;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// `LO..HI` in Hz.
pub(crate) fn parse_band(text: &str) -> Result<[f64; 2], BadInput> {
    let bad = || BadInput(format!("--band: \"{text}\" is not LO..HI in Hz (like 5..500)"));
    let (lo, hi) = text.split_once("..").ok_or_else(bad)?;
    let lo: f64 = lo.trim().parse().map_err(|_| bad())?;
    let hi: f64 = hi.trim().parse().map_err(|_| bad())?;
    Ok([lo, hi])
}

pub(crate) fn parse_spectrum(text: &str) -> Result<Spectrum, BadInput> {
    match text.split_once(':') {
        None if text == "flat" => Ok(Spectrum::Flat),
        Some(("power", slope)) => match slope.parse::<f64>() {
            Ok(slope) if slope.is_finite() => Ok(Spectrum::PowerLaw { slope }),
            _ => Err(BadInput(format!("--spectrum: slope \"{slope}\" is not a number"))),
        },
        _ => Err(BadInput(format!("--spectrum: \"{text}\" is neither flat nor power:SLOPE"))),
    }
}

/// The program the arguments ask for.
fn program_spec(args: &IdentifyArgs, sample_period_s: f64, limit_v: f64) -> Result<ProgramSpec, BadInput> {
    if !(args.period_s.is_finite() && args.period_s > 0.0) {
        return Err(BadInput(format!("--period-s must be a positive number of seconds, got {}", args.period_s)));
    }
    let period_samples = (args.period_s / sample_period_s).round() as usize;
    let mut spec = ProgramSpec::standard(sample_period_s, limit_v);
    spec.multisine = Some(MultisineSegment {
        period_samples,
        band_hz: parse_band(&args.band)?,
        spectrum: parse_spectrum(&args.spectrum)?,
        peak_v: args.amplitude_v.unwrap_or(0.6 * limit_v),
        transient_periods: 1,
        measured_periods: args.periods,
        seed: args.phase_seed,
    });
    spec.loops = match args.loops_v {
        Some(0.0) => None,
        v => Some(LoopsSegment {
            frequency_hz: args.loops_hz,
            first_peak_v: v.unwrap_or(0.95 * limit_v),
            last_peak_v: 0.2 * limit_v,
            cycles: args.loops_cycles,
        }),
    };
    if let Some(path) = &args.command_csv {
        spec.user = Some(read_command_csv(path, sample_period_s).map_err(|e| BadInput(e.to_string()))?);
    }
    Ok(spec)
}

pub fn run(args: IdentifyArgs) -> anyhow::Result<()> {
    let config = super::load_config(&args.config)?;
    let threads = match args.threads {
        Some(0) => return Err(BadInput("--threads must be at least 1".into()).into()),
        Some(n) => n,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let limit_v = config.controller.command_limit_v;
    let period_s = config.controller.sample_period_s;
    let spec = program_spec(&args, period_s, limit_v)?;
    let program = Program::build(&spec).map_err(|e| BadInput(format!("excitation refused: {e}")))?;
    let twin_name = args.twin.clone().unwrap_or_else(|| config.scenarios[0].twin_name.clone());
    let mut twin = config.twins.get(&twin_name).cloned().ok_or_else(|| {
        BadInput(format!(
            "--twin: {} has no [twin.{twin_name}] (it has: {})",
            args.config.display(),
            config.twins.keys().cloned().collect::<Vec<_>>().join(", ")
        ))
    })?;
    if let Some(seed) = args.seed {
        twin.seed = seed;
    }
    if args.ipc && args.command_csv.is_some() {
        return Err(BadInput(
            "--command-csv works in-process only for now: through the processes the daemon builds its program from [controller.excitation], which names no file".into(),
        )
        .into());
    }
    let ipc_config =
        if args.ipc { Some(ipc_config_text(&args.config, &config, &spec, &twin_name, program.command_v.len())?) } else { None };
    let out_dir = args.out.clone().unwrap_or_else(|| PathBuf::from("out").join(&config.family).join("identify"));
    super::prepare_out_dir(&out_dir)?;

    let path = match (&ipc_config, args.realtime) {
        (None, _) => "in-process".to_owned(),
        (Some(_), false) => "through galfenol-plant-sim and galfenold (lockstep over iceoryx2)".to_owned(),
        (Some(_), true) => format!("through galfenol-plant-sim and galfenold (real time at {} Hz)", (1.0 / period_s).round()),
    };
    eprintln!(
        "playing {:.1} s of excitation ({}) into twin \"{twin_name}\" {path}, open loop, within ±{limit_v} V",
        program.duration_s(),
        program.segments.iter().map(|s| s.name).collect::<Vec<_>>().join(", ")
    );
    let record = match &ipc_config {
        None => run_on_twin(&program, twin.clone())?,
        Some(text) => {
            let rows = run_through_processes(text, &config.family, args.seed, args.realtime, args.no_rt)?;
            if rows.len() != program.command_v.len() {
                anyhow::bail!("the daemon's trace has {} ticks, the program {}", rows.len(), program.command_v.len());
            }
            Record::from_trace(&rows, period_s)
        }
    };
    let invalid = record.valid.iter().filter(|v| !**v).count();
    if invalid > 0 {
        eprintln!("{invalid} tick(s) had no good sample (late or lost): the fits skip them");
    }
    let start = config.controller.model;
    let t0 = Instant::now();
    let id = identify(&program, &record, start, threads)?;
    let fit_s = t0.elapsed().as_secs_f64();
    let truth = map_to_held(&NominalModel { amplifier: twin.amplifier, hysteresis: twin.hysteresis, mechanics: twin.mechanics }, &start);

    let provenance = vec![
        format!("{} UTC, from {} (twin \"{twin_name}\", {path}, noise seed {}).", utc_now(), args.config.display(), twin.seed),
        // As given (not UTF-8 is shown lossily); model_toml escapes what could end the comment.
        format!(
            "Command: galfenol {}",
            std::env::args_os().skip(1).map(|a| a.to_string_lossy().into_owned()).collect::<Vec<_>>().join(" ")
        ),
        format!(
            "Excitation: {:.1} s at {} Hz ({}); fit on {} samples, validated on the held-out segment.",
            program.duration_s(),
            (1.0 / period_s).round(),
            program.segments.iter().map(|s| format!("{} {:.2} s", s.name, s.len as f64 * period_s)).collect::<Vec<_>>().join(", "),
            id.stage.samples
        ),
    ];
    let model_path = out_dir.join("model.toml");
    galfenol_trace::durable::write_atomically(&model_path, model_toml(&id, &provenance).as_bytes())?;
    write_record(&out_dir.join("identify-record.csv"), &program, &record, &id)?;
    let delay_s = id.amplifier.delay_s.value;
    let (fit_current, fit_displacement) = frfs(&program, &model_record(&program, &id.model, delay_s)?)?;
    let (start_current, start_displacement) = frfs(&program, &model_record(&program, &start, 0.0)?)?;
    write_frf(
        &out_dir.join("identify-frf.csv"),
        &[
            ("u_to_current_a_per_v", id.frf_current.as_ref(), fit_current.as_ref(), start_current.as_ref()),
            ("u_to_displacement_m_per_v", id.frf_displacement.as_ref(), fit_displacement.as_ref(), start_displacement.as_ref()),
        ],
    )?;
    let mut figures = Vec::new();
    figures.extend(bode(&out_dir.join("identify-bode"), &id, [&fit_current, &start_current], [&fit_displacement, &start_displacement])?);
    figures.extend(loops_figure(&out_dir.join("identify-loops"), &program, &record, &id)?);
    figures.extend(residuals_figure(&out_dir.join("identify-residuals"), &program, &record, &id)?);

    print_summary(&id, Some(&truth), &record, &program, fit_s);
    println!("wrote {} and, in {}: identify-record.csv, identify-frf.csv, {}", model_path.display(), out_dir.display(), names(&figures));
    println!(
        "apply it: galfenol experiment --config {} --model {}   (or live: galfenol apply {})",
        args.config.display(),
        model_path.display(),
        model_path.display()
    );
    Ok(())
}

/// Scenario the `--ipc` run plays the program in.
const IPC_SCENARIO: &str = "identify-excitation";

/// The configuration the processes run with: the user's, with `controller.kind = "excite"`, the
/// program's signals in `[controller.excitation]`, and one scenario as long as the program on
/// the chosen twin. Checked by the configuration's own validator before anything starts.
fn ipc_config_text(
    path: &Path,
    config: &galfenol_settings::Config,
    spec: &ProgramSpec,
    twin: &str,
    ticks: usize,
) -> anyhow::Result<String> {
    let text = std::fs::read_to_string(path).map_err(|e| BadInput(format!("cannot read {}: {e}", path.display())))?;
    let mut keys = vec!["controller.kind=\"excite\"".to_owned(), format!("controller.excitation.validation={}", spec.validation)];
    let e = "controller.excitation";
    match &spec.multisine {
        Some(m) => keys.extend([
            format!("{e}.band_hz=[{:?}, {:?}]", m.band_hz[0], m.band_hz[1]),
            format!("{e}.peak_v={:?}", m.peak_v),
            format!("{e}.period_s={:?}", m.period_samples as f64 * spec.sample_period_s),
            format!("{e}.transient_periods={}", m.transient_periods),
            format!("{e}.measured_periods={}", m.measured_periods),
            format!(
                "{e}.spectrum_slope={:?}",
                match m.spectrum {
                    Spectrum::Flat => 0.0,
                    Spectrum::PowerLaw { slope } => slope,
                }
            ),
            format!("{e}.phase_seed={}", m.seed),
        ]),
        None => keys.push(format!("{e}.peak_v=0.0")),
    }
    match &spec.loops {
        Some(l) => keys.extend([
            format!("{e}.loops_first_peak_v={:?}", l.first_peak_v),
            format!("{e}.loops_last_peak_v={:?}", l.last_peak_v),
            format!("{e}.loops_frequency_hz={:?}", l.frequency_hz),
            format!("{e}.loops_cycles={}", l.cycles),
        ]),
        None => keys.push(format!("{e}.loops_first_peak_v=0.0")),
    }
    let live = galfenol_settings::live::LiveConfig::new(text, config.clone()).set(&keys).map_err(|r| {
        BadInput(format!(
            "the excitation does not fit {}: {}",
            path.display(),
            r.iter().map(ToString::to_string).collect::<Vec<_>>().join("; ")
        ))
    })?;
    // The record must be on the stage's sample grid: the fit simulates the model from the measured
    // current at one sample per period. Skipping releases after an overrun would drop slots from
    // the trace (rows numbered by tick, samples taken by slot) and time-warp the record: on a
    // stalled host, +33 % on K_l, K_h and a0. Catching up keeps tick k on slot k; the ticks whose
    // sample was lost are marked and skipped by the fits.
    let mut doc: toml_edit::DocumentMut =
        live.text.parse().map_err(|e| anyhow::anyhow!("the configuration for the processes does not parse: {e}"))?;
    doc["daemon"]["overrun_policy"] = toml_edit::value("catch_up");
    let duration_s = ticks as f64 * spec.sample_period_s;
    let text = format!(
        "{}\n# Added by `galfenol identify --ipc`: the excitation's run.\n[[scenario]]\nname = \"{IPC_SCENARIO}\"\ntwin = \"{twin}\"\nfade_in_s = 0.0\nduration_s = {duration_s:?}\nerror_window_s = [0.0, {duration_s:?}]\nsine = [{{ amplitude_um = 0.0, frequency_hz = 1.0, phase_rad = 0.0 }}]\n",
        doc
    );
    let checked =
        galfenol_settings::parse(path, &text).map_err(|e| BadInput(format!("the configuration for the processes is refused: {e}")))?;
    let scenario = checked.scenario(IPC_SCENARIO).ok_or_else(|| anyhow::anyhow!("the added scenario is missing"))?;
    if scenario.ticks as usize != ticks {
        anyhow::bail!("the added scenario has {} ticks, the program {ticks}", scenario.ticks);
    }
    Ok(text)
}

/// Run the excitation through galfenol-plant-sim and galfenold and read back the daemon's trace.
fn run_through_processes(
    config_text: &str,
    family: &str,
    seed: Option<u64>,
    realtime: bool,
    no_rt: bool,
) -> anyhow::Result<Vec<galfenol_trace::TraceRow>> {
    use crate::launch::{Guarded, sibling, start_plant_sim};
    let work = std::env::temp_dir().join(format!("galfenol-identify-{}", std::process::id()));
    std::fs::create_dir_all(&work).map_err(|e| anyhow::anyhow!("creating {}: {e}", work.display()))?;
    struct Cleanup(PathBuf);
    impl Drop for Cleanup {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
    let _cleanup = Cleanup(work.clone());
    let config_path = work.join("config.toml");
    std::fs::write(&config_path, config_text)?;
    let instance = format!("identify-{}", std::process::id());
    let mut common = vec!["--config".to_owned(), config_path.display().to_string(), "--instance".to_owned(), instance];
    if no_rt {
        common.push("--no-rt".into());
    }
    let mut sim_args = common.clone();
    if let Some(seed) = seed {
        sim_args.extend(["--seed".into(), seed.to_string()]);
    }
    let mut sim = start_plant_sim(&sim_args)?;
    let trace_dir = work.join("trace");
    let mut daemon_args = common;
    daemon_args.extend(
        [
            "--mode",
            if realtime { "realtime" } else { "lockstep" },
            "--controller",
            "excite",
            "--trace-dir",
            &trace_dir.display().to_string(),
            "--scenario",
            IPC_SCENARIO,
        ]
        .map(str::to_owned),
    );
    let daemon = Guarded::spawn(
        "galfenold",
        std::process::Command::new(sibling("galfenold")?).args(&daemon_args).stdout(std::process::Stdio::null()),
    )?;
    let status = daemon.wait(std::time::Duration::from_secs(3600))?;
    sim.terminate();
    sim.wait(std::time::Duration::from_secs(5))?;
    if !status.success() {
        anyhow::bail!("galfenold failed: {status}; its messages are above");
    }
    let file = trace_dir.join(galfenol_trace::trace_file_name(family, IPC_SCENARIO, "excite"));
    Ok(galfenol_trace::read_trace(&file)?)
}

fn names(paths: &[PathBuf]) -> String {
    paths.iter().filter_map(|p| p.file_name()).map(|n| n.to_string_lossy().into_owned()).collect::<Vec<_>>().join(", ")
}

/// The summary on stdout: the parameter table, residuals, distortion, timing.
fn print_summary(id: &Identification, truth: Option<&NominalModel>, record: &Record, program: &Program, fit_s: f64) {
    let mut table = Table::new();
    table.load_preset(UTF8_FULL_CONDENSED);
    let mut header = vec!["parameter", "configured (start)", "identified", "± 95 %"];
    if truth.is_some() {
        header.extend(["twin truth (held b0, α)", "error"]);
    }
    table.set_header(header);
    let m = |model: &NominalModel| {
        let (h, k) = (&model.hysteresis, &model.mechanics);
        [model.amplifier.gain_a_per_v, model.amplifier.time_constant_s, h.k_l_n_per_a, h.k_h_n_per_a, h.beta, h.gamma, h.n, k.a1, k.a0]
    };
    let names = ["gain_a_per_v (K1)", "time_constant_s (τ)"].into_iter().chain(PARAMETER_NAMES);
    let a = &id.amplifier;
    let intervals: Vec<f64> = [a.gain_a_per_v.half_width_95, a.time_constant_s.half_width_95]
        .into_iter()
        .chain(id.stage.estimates.iter().map(|e| e.half_width_95))
        .collect();
    let (start, fitted) = (m(&id.start), m(&id.model));
    let truth = truth.map(m);
    for (i, name) in names.enumerate() {
        let mut row = vec![name.to_owned(), format!("{:.6e}", start[i]), format!("{:.6e}", fitted[i]), format!("{:.2e}", intervals[i])];
        if let Some(t) = &truth {
            row.push(format!("{:.6e}", t[i]));
            row.push(format!("{:+.2} %", (fitted[i] / t[i] - 1.0) * 100.0));
        }
        table.add_row(row);
    }
    println!("{table}");
    println!(
        "held: b0 = {} and alpha = {} (the configured values: force is never measured, and h has a free scale)",
        id.model.mechanics.b0, id.model.hysteresis.alpha
    );
    println!(
        "amplifier: delay {:.2} µs ± {:.2}, equation residual {:.2e} A rms over {} samples",
        a.delay_s.value * 1e6,
        a.delay_s.half_width_95 * 1e6,
        a.residual_rms_a,
        a.samples
    );
    println!(
        "output error, rms: fitted {:.3} nm (start model {:.3} nm) over {} samples; {} evaluations, {}",
        id.stage.residual_rms_m * 1e9,
        id.start_residual_rms_m * 1e9,
        id.stage.samples,
        id.stage.evaluations,
        id.stage.termination
    );
    if let Some((s, f)) = id.validation_rms_m {
        println!("held-out validation, rms: fitted {:.3} nm (start model {:.3} nm)", f * 1e9, s * 1e9);
    }
    if let Some(noise) = id.noise_rms_m {
        println!("measurement noise from the repeated periods: {:.3} nm rms", noise * 1e9);
        if id.residual_at_noise(RESIDUAL_WARNING_FACTOR) == Some(false) {
            eprintln!(
                "warning: the fitted residual is {:.0}× the noise: the fit did not reach this stage (start from a closer [model]) or the stage has structure the model lacks; check the report before applying it",
                id.stage.residual_rms_m / noise
            );
        }
    }
    let strongest = strongest_correlation(id);
    println!("strongest correlation between estimates: {} / {} ρ = {:+.3}", strongest.0, strongest.1, strongest.2);
    if let Some(frf) = &id.frf_displacement {
        let d = frf.distortion();
        println!(
            "u → y over {} lines, {} periods: odd-line distortion {:.1} dB, even-line {:.1} dB, noise {:.1} dB (re the excited output){}",
            frf.lines.len(),
            frf.periods,
            d.odd_db,
            d.even_db,
            d.noise_db,
            if d.odd_db > d.noise_db + 6.0 { ": odd-order distortion well above the noise, the hysteresis" } else { "" }
        );
    }
    println!(
        "excitation {:.1} s ({} samples at {} Hz); fit {:.2} s",
        program.duration_s(),
        record.len(),
        (1.0 / record.sample_period_s).round(),
        fit_s
    );
}

fn strongest_correlation(id: &Identification) -> (&'static str, &'static str, f64) {
    let mut best = ("", "", 0.0f64);
    for (i, (a, row)) in PARAMETER_NAMES.iter().zip(&id.stage.correlation).enumerate() {
        for (b, &r) in PARAMETER_NAMES.iter().zip(row).skip(i + 1) {
            if r.abs() > best.2.abs() {
                best = (a, b, r);
            }
        }
    }
    best
}

fn write_record(path: &Path, program: &Program, record: &Record, id: &Identification) -> anyhow::Result<()> {
    let fitted = predicted_displacement_m(&id.model, record);
    let start = predicted_displacement_m(&id.start, record);
    let opt = |v: Option<&Vec<f64>>, k: usize| v.map_or(String::new(), |v| v[k].to_string());
    galfenol_trace::durable::write_atomically_with(path, |out| {
        let mut w = csv::Writer::from_writer(out);
        w.write_record(["t_s", "segment", "command_v", "displacement_m", "current_a", "true_displacement_m", "fitted_m", "start_model_m"])?;
        for seg in &program.segments {
            for k in seg.range() {
                w.write_record([
                    (k as f64 * record.sample_period_s).to_string(),
                    seg.name.to_owned(),
                    record.command_v[k].to_string(),
                    record.displacement_m[k].to_string(),
                    opt(record.current_a.as_ref(), k),
                    opt(record.true_displacement_m.as_ref(), k),
                    opt(fitted.as_ref(), k),
                    opt(start.as_ref(), k),
                ])?;
            }
        }
        w.flush()
    })?;
    Ok(())
}

type FrfRow<'a> = (&'a str, Option<&'a Frf>, Option<&'a Frf>, Option<&'a Frf>);

fn write_frf(path: &Path, rows: &[FrfRow<'_>]) -> anyhow::Result<()> {
    galfenol_trace::durable::write_atomically_with(path, |out| {
        let mut w = csv::Writer::from_writer(out);
        w.write_record(["response", "frequency_hz", "re", "im", "std", "fitted_re", "fitted_im", "start_model_re", "start_model_im"])?;
        for (name, measured, fitted, start) in rows {
            let Some(measured) = measured else { continue };
            for (i, l) in measured.lines.iter().enumerate() {
                let pick = |f: &Option<&Frf>| {
                    f.map_or((String::new(), String::new()), |f| (f.lines[i].response.re.to_string(), f.lines[i].response.im.to_string()))
                };
                let (fr, fi) = pick(fitted);
                let (sr, si) = pick(start);
                w.write_record([
                    name.to_string(),
                    l.frequency_hz.to_string(),
                    l.response.re.to_string(),
                    l.response.im.to_string(),
                    l.std.to_string(),
                    fr,
                    fi,
                    sr,
                    si,
                ])?;
            }
        }
        w.flush()
    })?;
    Ok(())
}

fn bode(
    stem: &Path,
    id: &Identification,
    current_models: [&Option<Frf>; 2],
    displacement_models: [&Option<Frf>; 2],
) -> anyhow::Result<Vec<PathBuf>> {
    let panel = |title: &str, unit: &str, scale: f64, measured: &Frf, models: [&Option<Frf>; 2]| BodePanel {
        title: title.to_owned(),
        unit: unit.to_owned(),
        measured: measured.lines.iter().map(|l| (l.frequency_hz, l.response * scale, l.std * scale)).collect(),
        models: ["identified model", "configured model"]
            .into_iter()
            .zip(models)
            .filter_map(|(name, f)| {
                f.as_ref().map(|f| (name.to_owned(), f.lines.iter().map(|l| (l.frequency_hz, l.response * scale)).collect()))
            })
            .collect(),
    };
    let mut panels = Vec::new();
    if let Some(f) = &id.frf_current {
        panels.push(panel("amplifier u → I", "A/V", 1.0, f, current_models));
    }
    if let Some(f) = &id.frf_displacement {
        panels.push(panel("stage u → y (best linear approximation)", "µm/V", 1e6, f, displacement_models));
    }
    plots::bode(stem, &panels)
}

/// Measured and predicted displacement against the measured current over the loops (or, without
/// loops, over everything fitted).
fn loops_figure(stem: &Path, program: &Program, record: &Record, id: &Identification) -> anyhow::Result<Vec<PathBuf>> {
    let Some(current) = &record.current_a else { return Ok(Vec::new()) };
    let range = program.segments.iter().find(|s| s.name == "loops").or_else(|| program.segments.first()).map(|s| s.range()).unwrap_or(0..0);
    let fitted = predicted_displacement_m(&id.model, record).unwrap_or_default();
    let start = predicted_displacement_m(&id.start, record).unwrap_or_default();
    let series = |name: &str, y: &[f64]| Series {
        name: name.to_owned(),
        points: range.clone().step_by(5).map(|k| (current[k], y[k] * 1e6)).collect(),
    };
    let error = |name: &str, y: &[f64]| Series {
        name: name.to_owned(),
        points: range.clone().step_by(5).map(|k| (current[k], (record.displacement_m[k] - y[k]) * 1e9)).collect(),
    };
    plots::grid(
        stem,
        (1, 2),
        &[
            (
                "hysteresis loops: displacement vs measured current".to_owned(),
                "current I [A]".to_owned(),
                "displacement [µm]".to_owned(),
                vec![series("measured y", &record.displacement_m), series("identified model", &fitted), series("configured model", &start)],
            ),
            (
                "what each model misses".to_owned(),
                "current I [A]".to_owned(),
                "y − model [nm]".to_owned(),
                vec![error("identified model", &fitted), error("configured model", &start)],
            ),
        ],
    )
}

fn residuals_figure(stem: &Path, program: &Program, record: &Record, id: &Identification) -> anyhow::Result<Vec<PathBuf>> {
    let (Some(fitted), Some(start)) = (predicted_displacement_m(&id.model, record), predicted_displacement_m(&id.start, record)) else {
        return Ok(Vec::new());
    };
    let t = record.sample_period_s;
    let series = |name: &str, y: &[f64]| Series {
        name: name.to_owned(),
        points: envelope(&(0..record.len()).map(|k| (record.displacement_m[k] - y[k]) * 1e9).collect::<Vec<_>>(), t),
    };
    let segments = program.segments.iter().map(|s| format!("{} {:.1} s", s.name, s.start as f64 * t)).collect::<Vec<_>>().join(", ");
    plots::grid(
        stem,
        (2, 1),
        &[
            (
                "residual y − model, identified".to_owned(),
                format!("t [s]; segments from: {segments}"),
                "[nm]".to_owned(),
                vec![series("identified model", &fitted)],
            ),
            (
                "residual y − model, configured".to_owned(),
                format!("t [s]; segments from: {segments}"),
                "[nm]".to_owned(),
                vec![series("configured model", &start)],
            ),
        ],
    )
}

/// A dense signal as its min and max per block of samples (about 1500 blocks), so that a plot
/// shows every excursion without drawing every sample.
fn envelope(x: &[f64], period_s: f64) -> Vec<(f64, f64)> {
    let block = (x.len() / 1500).max(1);
    x.chunks(block)
        .enumerate()
        .flat_map(|(i, c)| {
            // Min and max half a block apart: plotters draws a thick exactly vertical segment
            // far past its ends.
            let t = (i * block) as f64 * period_s;
            let (lo, hi) = c.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
            [(t, lo), (t + 0.5 * block as f64 * period_s, hi)]
        })
        .collect()
}

/// Now, as `YYYY-MM-DD HH:MM:SS` (UTC), from the system clock (civil-from-days, H. Hinnant).
fn utc_now() -> String {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs()) as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}-{m:02}-{d:02} {:02}:{:02}:{:02}", rem / 3600, rem % 3600 / 60, rem % 60)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bands_and_spectra_parse_or_say_why_not() {
        assert_eq!(parse_band("5..500").unwrap(), [5.0, 500.0]);
        assert!(parse_band("5-500").unwrap_err().0.contains("LO..HI"));
        assert_eq!(parse_spectrum("power:1.5").unwrap(), Spectrum::PowerLaw { slope: 1.5 });
        assert!(parse_spectrum("pink").is_err());
        assert!(parse_spectrum("power:x").is_err());
    }

    #[test]
    fn the_processes_catch_up_after_an_overrun_whatever_the_file_says() {
        // config/default.toml skips releases; the identification run must not (its record would
        // lose slots).
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/default.toml");
        let config = galfenol_settings::load(&path).unwrap();
        assert_eq!(config.daemon.overrun_policy, galfenol_settings::OverrunPolicy::Skip);
        let spec = ProgramSpec::standard(config.controller.sample_period_s, config.controller.command_limit_v);
        let ticks = Program::build(&spec).unwrap().command_v.len();
        let text = ipc_config_text(&path, &config, &spec, "stage", ticks).unwrap();
        let checked = galfenol_settings::parse(&path, &text).unwrap();
        assert_eq!(checked.daemon.overrun_policy, galfenol_settings::OverrunPolicy::CatchUp);
        assert_eq!(checked.controller.kind, galfenol_control::ControllerKind::Excite);
    }
}
