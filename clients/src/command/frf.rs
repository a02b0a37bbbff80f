//! `galfenol frf`: the live frequency response of a running loop (issue 14, item 5). Sets the
//! daemon's `[controller.probe]` (a multisine added once to the running controller's command, a
//! live parameter set like any other), captures the ticks it played on from the trace, removes the
//! probe again (on every way out, Ctrl-C included), and estimates the plant u → y (and u → I), the
//! input sensitivity r → u and the process sensitivity r → y with `galfenol_ident::closed_loop`.
//! Writes frf.csv, frf-record.csv and a Bode figure; prints a summary.
//!
//! It never touches the loop but through the tuning service, and never waits on the daemon beyond
//! its replies: the trace is taken as it comes (safe overflow), and a lost batch only costs a retry.

use crate::cli::{ChangeArgs, FrfArgs, TuneArgs};
use crate::command::identify::{parse_band, parse_spectrum};
use crate::command::params::request;
use crate::exit::BadInput;
use crate::plots::{self, BodePanel};
use crate::telemetry::Client;
use galfenol_bus::params::{NO_TICK, ParamOp, ParamStatus};
use galfenol_bus::telemetry::{TraceBatch, TraceFlags};
use galfenol_control::excitation::Spectrum;
use galfenol_control::program::{MultisineSegment, Program};
use galfenol_ident::closed_loop::{Capture, CaptureError, CaptureSample, LoopFrf, loop_frf, measured_window};
use galfenol_ident::frf::{Frf, estimate};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// The configuration the daemon's live `[model]` is read into (for the model comparison).
const BASE_CONFIG: &str = include_str!("../../../config/default.toml");

/// The probe's keys as a parameter set.
fn probe_assignments(seg: &MultisineSegment, period_s: f64) -> Vec<String> {
    let slope = match seg.spectrum {
        Spectrum::Flat => 0.0,
        Spectrum::PowerLaw { slope } => slope,
    };
    vec![
        format!("controller.probe.amplitude_v={}", fmt_f64(seg.peak_v)),
        format!("controller.probe.band_hz=[{}, {}]", fmt_f64(seg.band_hz[0]), fmt_f64(seg.band_hz[1])),
        format!("controller.probe.period_s={}", fmt_f64(period_s)),
        format!("controller.probe.periods={}", seg.measured_periods),
        format!("controller.probe.spectrum_slope={}", fmt_f64(slope)),
        format!("controller.probe.seed={}", seg.seed),
    ]
}

/// A float as TOML reads it back (always with a decimal point or exponent).
fn fmt_f64(v: f64) -> String {
    let s = format!("{v:?}");
    if s.contains(['.', 'e', 'E', 'n', 'i']) { s } else { format!("{s}.0") }
}

/// Removes the probe when dropped, whatever the way out.
struct ProbeGuard<'a> {
    args: &'a FrfArgs,
    armed: bool,
}

/// How long waiting for the trace's first batch, and for each reply while taking the probe back,
/// lasts at least, whatever `--wait-s` says (it is the wait for the probe's own set: a short one
/// must not leave the probe on).
const MIN_WAIT_S: f64 = 5.0;

impl ProbeGuard<'_> {
    /// Set the probe's amplitude back to 0. A daemon in fault takes no parameter set, and one
    /// still applying the probe's own set (its reply lost) is busy: retry (10 s at most) rather
    /// than leave the probe in the live set.
    fn remove(&mut self) -> anyhow::Result<u64> {
        self.armed = false;
        let change = ChangeArgs { fade_ms: None, at_tick: None };
        let tune = TuneArgs { daemon: self.args.tune.daemon.clone(), wait_s: self.args.tune.wait_s.max(MIN_WAIT_S) };
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            let (reply, text) = request(&tune, &change, ParamOp::SET, "controller.probe.amplitude_v=0.0")?;
            match reply.status {
                ParamStatus::REFUSED if (text.contains("in fault") || text.starts_with("busy")) && Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(100));
                }
                ParamStatus::REFUSED => anyhow::bail!("the daemon refused to remove the probe: {text}"),
                _ => return Ok(reply.generation),
            }
        }
    }
}

impl Drop for ProbeGuard<'_> {
    fn drop(&mut self) {
        if self.armed {
            match self.remove() {
                Ok(g) => eprintln!("galfenol frf: probe removed (generation {g})"),
                Err(e) => eprintln!(
                    "galfenol frf: could not remove the probe: {e:#}; remove it with `galfenol set controller.probe.amplitude_v=0 --instance {}`",
                    self.args.tune.daemon.instance
                ),
            }
        }
    }
}

fn checked(args: &FrfArgs) -> anyhow::Result<(MultisineSegment, f64)> {
    if !(args.amplitude_v.is_finite() && args.amplitude_v > 0.0) {
        return Err(BadInput(format!("--amplitude-v: must be a positive peak in V, got {}", args.amplitude_v)).into());
    }
    if !(args.period_s.is_finite() && args.period_s > 0.0) {
        return Err(BadInput(format!("--period-s: must be a positive number of seconds, got {}", args.period_s)).into());
    }
    if !(args.settle_s.is_finite() && args.settle_s >= 0.0) {
        return Err(BadInput(format!("--settle-s: must be a number of seconds >= 0, got {}", args.settle_s)).into());
    }
    if !(args.timeout_s.is_finite() && args.timeout_s > 0.0) {
        return Err(BadInput(format!("--timeout-s: must be a positive number of seconds, got {}", args.timeout_s)).into());
    }
    let seg = MultisineSegment {
        period_samples: 0,
        band_hz: parse_band(&args.band)?,
        spectrum: parse_spectrum(&args.spectrum)?,
        peak_v: args.amplitude_v,
        transient_periods: 1,
        measured_periods: args.periods,
        seed: args.seed,
    };
    Ok((seg, args.period_s))
}

/// The first trace batch: the daemon is there and publishing; its sample period.
fn first_batch(client: &mut Client, instance: &str, wait_s: f64) -> anyhow::Result<f64> {
    let deadline = Instant::now() + Duration::from_secs_f64(wait_s);
    loop {
        let mut period_ns = None;
        client.poll(|_, _| {}, |b, _| period_ns = Some(b.period_ns))?;
        if let Some(p) = period_ns {
            return Ok(p as f64 * 1e-9);
        }
        if Instant::now() > deadline {
            return Err(BadInput(format!(
                "the daemon on instance \"{instance}\" published no trace within {wait_s} s: is a run in progress?"
            ))
            .into());
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn sample_of(b: &TraceBatch, i: usize) -> CaptureSample {
    let s = &b.samples[i];
    CaptureSample {
        run_id: b.run_id,
        sequence: s.sequence,
        generation: s.generation,
        faulted: s.flags & TraceFlags::FAULT != 0,
        stale: s.flags & (TraceFlags::STALE_SAMPLE | TraceFlags::REJECTED_SAMPLE) != 0,
        clamped: s.flags & TraceFlags::CLAMPED != 0,
        command_v: s.signals.command_v,
        displacement_m: s.signals.measured_m,
        current_a: s.signals.measured_current_a,
    }
}

/// The daemon's live `[model]`, read into the base configuration (None, said why, if it cannot).
fn live_model(args: &FrfArgs) -> Option<galfenol_control::NominalModel> {
    let why = |e: String| eprintln!("galfenol frf: no comparison with the controller's model: {e}");
    let text = match request(&args.tune, &ChangeArgs { fade_ms: None, at_tick: None }, ParamOp::GET, "") {
        Ok((_, t)) => t,
        Err(e) => {
            why(format!("{e:#}"));
            return None;
        }
    };
    let doc: toml_edit::DocumentMut = match text.parse() {
        Ok(d) => d,
        Err(e) => {
            why(format!("the live set does not parse: {e}"));
            return None;
        }
    };
    let mut model_only = toml_edit::DocumentMut::new();
    let Some(model) = doc.get("model") else {
        why("the live set has no [model]".into());
        return None;
    };
    model_only["model"] = model.clone();
    let base = match galfenol_settings::parse(Path::new("<built-in default>"), BASE_CONFIG) {
        Ok(c) => c,
        Err(e) => {
            why(e.to_string());
            return None;
        }
    };
    match galfenol_settings::live::LiveConfig::new(BASE_CONFIG.to_owned(), base).apply(Path::new("<live [model]>"), &model_only.to_string())
    {
        Ok(live) => Some(live.config.controller.model),
        Err(refused) => {
            why(refused.iter().map(ToString::to_string).collect::<Vec<_>>().join("; "));
            None
        }
    }
}

/// The model's u → y under the measured command: the nominal model (noise-free, no delay)
/// played the same command, estimated the same way.
fn model_plant(model: &galfenol_control::NominalModel, probe: &Program, command_v: &[f64]) -> Option<Frf> {
    let (lines, period, first, periods) = measured_window(probe)?;
    let limit = command_v.iter().fold(1.0f64, |m, v| m.max(v.abs() * 1.01));
    let program = Program { sample_period_s: probe.sample_period_s, limit_v: limit, command_v: command_v.to_vec(), segments: vec![] };
    let twin = galfenol_twin::TwinParams::nominal(model, probe.sample_period_s, limit);
    let record = galfenol_ident::record::run_on_twin(&program, twin).ok()?;
    estimate(&record.command_v, &record.displacement_m, probe.sample_period_s, first, period, periods, lines).ok()
}

/// How long the loop has run quietly: in the latest run, since its first tick this client saw or
/// its last tick in fault or ramping up. A tick number that goes backwards (the daemon's bytes
/// are not trusted) starts the count again; it never underflows.
#[derive(Debug, Default)]
struct Quiet {
    run_id: Option<u32>,
    since: u64,
    latest: u64,
}

impl Quiet {
    fn see(&mut self, b: &TraceBatch) {
        for s in b.samples.iter().take(b.count as usize) {
            self.see_tick(b.run_id, s.sequence, s.flags);
        }
    }

    fn see_tick(&mut self, run_id: u32, sequence: u64, flags: u32) {
        if self.run_id != Some(run_id) || flags & (TraceFlags::FAULT | TraceFlags::RAMP) != 0 || sequence < self.latest {
            self.run_id = Some(run_id);
            self.since = sequence;
        }
        self.latest = sequence;
    }

    fn ticks(&self) -> u64 {
        if self.run_id.is_some() { self.latest.saturating_sub(self.since) } else { 0 }
    }
}

/// Attempts at a probe before giving up (each one waits for the run in progress to settle).
const ATTEMPTS: u32 = 3;

/// Feed the trace to `capture` until it holds the whole probe.
fn capture_probe(client: &mut Client, mut capture: Capture, stop: &dyn Fn() -> Option<anyhow::Error>) -> anyhow::Result<Capture> {
    while !capture.is_complete() {
        if let Some(e) = stop() {
            return Err(e);
        }
        let mut error = None;
        client.poll(
            |_, _| {},
            |b, lost| {
                for i in 0..b.count as usize {
                    if error.is_none()
                        && let Err(e) = capture.see(&sample_of(b, i), if i == 0 { lost } else { 0 })
                    {
                        error = Some(e);
                    }
                }
            },
        )?;
        if let Some(e) = error {
            return Err(e.into());
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(capture)
}

pub fn run(args: FrfArgs) -> anyhow::Result<()> {
    let (mut segment, period_s) = checked(&args)?;
    let out_dir = args.out.clone().unwrap_or_else(|| PathBuf::from("out/frf"));
    let mut client = Client::attach(&args.tune.daemon.instance, "galfenol-frf")?.ok_or_else(|| {
        BadInput(format!("no daemon is running on instance \"{}\" (it has no telemetry services)", args.tune.daemon.instance))
    })?;
    let sample_period_s = first_batch(&mut client, &args.tune.daemon.instance, args.tune.wait_s.max(MIN_WAIT_S))?;
    segment.period_samples = (period_s / sample_period_s).round() as usize;
    // The same program the daemon builds from the same keys (the daemon checks it against its
    // command limit; here only what needs no limit).
    let probe = Program::probe(&segment, sample_period_s, segment.peak_v).map_err(|e| BadInput(format!("probe: {e}")))?;
    // Fail fast on a bad --out; a directory made here goes again if the daemon refuses the probe.
    let made_out_dir = !out_dir.exists();
    crate::command::prepare_out_dir(&out_dir)?;

    let interrupted = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        // The first one stops the probe cleanly (removed); a second one terminates at once.
        signal_hook::flag::register_conditional_default(signal, Arc::clone(&interrupted))?;
        signal_hook::flag::register(signal, Arc::clone(&interrupted))?;
    }
    let settle_ticks = (args.settle_s / sample_period_s).round() as u64;
    let deadline = Instant::now() + Duration::from_secs_f64(args.timeout_s);
    let stop = || -> Option<anyhow::Error> {
        if interrupted.load(Ordering::Relaxed) {
            return Some(anyhow::anyhow!("interrupted"));
        }
        (Instant::now() > deadline).then(|| anyhow::anyhow!("the probe was not captured within --timeout-s {}", args.timeout_s))
    };
    let change = ChangeArgs { fade_ms: None, at_tick: None };
    let duration_s = probe.duration_s();
    let mut attempt = 0u32;
    let capture = loop {
        attempt += 1;
        // Arm once the loop has run `settle_s` in one run without a fault or a resume ramp (past
        // the reference's fade-in and the loop's start, or its recovery).
        let mut quiet = Quiet::default();
        while quiet.ticks() < settle_ticks {
            if let Some(e) = stop() {
                return Err(e);
            }
            client.poll(|_, _| {}, |b, _| quiet.see(b))?;
            std::thread::sleep(Duration::from_millis(5));
        }
        let (reply, text) = match request(&args.tune, &change, ParamOp::SET, &probe_assignments(&segment, period_s).join("\n")) {
            Ok(r) => r,
            Err(e) => {
                // No reply: the daemon may still have taken the probe. Take it back (the guard).
                drop(ProbeGuard { args: &args, armed: true });
                return Err(e);
            }
        };
        if reply.status == ParamStatus::REFUSED {
            if made_out_dir {
                let _ = std::fs::remove_dir(&out_dir);
            }
            return Err(BadInput(format!("refused by the daemon, nothing changed:\n{text}")).into());
        }
        let mut guard = ProbeGuard { args: &args, armed: true };
        let outcome = if reply.status != ParamStatus::APPLIED || reply.applied_at_tick == NO_TICK {
            Err(anyhow::Error::new(CaptureError::RunEnded { run_id: quiet.run_id.unwrap_or(0) }))
        } else {
            println!("probe on: generation {} at tick {}, {duration_s:.2} s", reply.generation, reply.applied_at_tick);
            capture_probe(&mut client, Capture::new(&probe, reply.generation, reply.applied_at_tick), &stop)
        };
        let removed = guard.remove();
        drop(guard);
        match removed {
            Ok(g) => println!("probe off: generation {g}"),
            Err(e) => eprintln!("galfenol frf: {e:#}"),
        }
        match outcome {
            Ok(c) => break c,
            Err(e) => {
                let retry = e.downcast_ref::<CaptureError>().is_some_and(CaptureError::retry);
                if !retry {
                    return Err(e);
                }
                if attempt >= ATTEMPTS {
                    return Err(anyhow::anyhow!(
                        "{attempt} attempts were cut short (the last: {e}); the probe lasts {duration_s:.2} s after --settle-s {}: \
                         the runs must be longer than both",
                        args.settle_s
                    ));
                }
                println!("attempt {attempt} cut short ({e}): trying again");
            }
        }
    };
    let (run_id, first_tick) = capture.window().expect("a complete capture has a window");
    let record = capture.record();
    let frf = loop_frf(&probe, record).map_err(|e| anyhow::anyhow!("the estimate failed: {e}"))?;
    let model = live_model(&args).and_then(|m| model_plant(&m, &probe, &record.command_v));
    write_csv(&out_dir.join("frf.csv"), &frf, model.as_ref())?;
    write_record(&out_dir.join("frf-record.csv"), record, first_tick)?;
    summary(&frf, model.as_ref(), run_id, first_tick, capture.stale_ticks());
    // The numbers are in the CSV files whatever happens to the figure.
    let figures = match figure(&out_dir.join("frf"), &frf, model.as_ref()) {
        Ok(f) => f,
        Err(e) => {
            eprintln!("galfenol frf: no figure: {e:#}");
            Vec::new()
        }
    };
    let names: Vec<String> = figures.iter().filter_map(|p| p.file_name().map(|n| n.to_string_lossy().into_owned())).collect();
    println!("wrote in {}: frf.csv, frf-record.csv{}", out_dir.display(), names.iter().map(|n| format!(", {n}")).collect::<String>());
    Ok(())
}

fn write_csv(path: &Path, frf: &LoopFrf, model: Option<&Frf>) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_path(path).map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))?;
    w.write_record(["response", "frequency_hz", "re", "im", "std", "model_re", "model_im"])?;
    let mut rows: Vec<(&str, &Frf, Option<&Frf>)> = vec![("plant_u_to_y_m_per_v", &frf.plant, model)];
    if let Some(c) = &frf.current {
        rows.push(("plant_u_to_i_a_per_v", c, None));
    }
    rows.push(("input_sensitivity_r_to_u", &frf.input_sensitivity, None));
    rows.push(("process_sensitivity_r_to_y_m_per_v", &frf.process_sensitivity, None));
    for (name, f, m) in rows {
        for (i, l) in f.lines.iter().enumerate() {
            let (mr, mi) =
                m.map_or((String::new(), String::new()), |m| (m.lines[i].response.re.to_string(), m.lines[i].response.im.to_string()));
            w.write_record([
                name.to_owned(),
                l.frequency_hz.to_string(),
                l.response.re.to_string(),
                l.response.im.to_string(),
                l.std.to_string(),
                mr,
                mi,
            ])?;
        }
    }
    w.flush()?;
    Ok(())
}

fn write_record(path: &Path, r: &galfenol_ident::closed_loop::LoopRecord, first_tick: u64) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_path(path).map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))?;
    w.write_record(["k", "probe_v", "u_v", "y_meas_m", "i_meas_a", "clamped"])?;
    for i in 0..r.command_v.len() {
        w.write_record([
            first_tick.wrapping_add(i as u64).to_string(),
            r.probe_v[i].to_string(),
            r.command_v[i].to_string(),
            r.displacement_m[i].to_string(),
            r.current_a.as_ref().map_or(String::new(), |c| c[i].to_string()),
            (r.clamped[i] as u8).to_string(),
        ])?;
    }
    w.flush()?;
    Ok(())
}

fn figure(stem: &Path, frf: &LoopFrf, model: Option<&Frf>) -> anyhow::Result<Vec<PathBuf>> {
    let panel = |title: &str, unit: &str, scale: f64, f: &Frf, model: Option<&Frf>| BodePanel {
        title: title.to_owned(),
        unit: unit.to_owned(),
        measured: f.lines.iter().map(|l| (l.frequency_hz, l.response * scale, l.std * scale)).collect(),
        models: model
            .map(|m| vec![("controller's model".to_owned(), m.lines.iter().map(|l| (l.frequency_hz, l.response * scale)).collect())])
            .unwrap_or_default(),
    };
    let panels = vec![
        panel("plant u → y", "µm/V", 1e6, &frf.plant, model),
        panel("input sensitivity r → u", "V/V", 1.0, &frf.input_sensitivity, None),
        panel("process sensitivity r → y", "µm/V", 1e6, &frf.process_sensitivity, None),
    ];
    plots::ensure_font()?;
    plots::bode(stem, &panels)
}

fn summary(frf: &LoopFrf, model: Option<&Frf>, run_id: u32, first_tick: u64, stale: usize) {
    let n = frf.plant.lines.len();
    println!(
        "live FRF: run {run_id}, ticks {first_tick}.., {} measured periods of {} samples, {n} lines {:.1}–{:.1} Hz",
        frf.plant.periods,
        frf.period_samples,
        frf.plant.lines[0].frequency_hz,
        frf.plant.lines[n - 1].frequency_hz
    );
    let mut table = comfy_table::Table::new();
    table.load_preset(comfy_table::presets::UTF8_HORIZONTAL_ONLY);
    let mut header = vec!["f [Hz]", "|u→y| [µm/V]", "± [%]", "phase [°]"];
    if model.is_some() {
        header.push("model |u→y|");
    }
    header.extend(["|r→u|", "|r→y| [µm/V]"]);
    table.set_header(header);
    // About ten lines, spread evenly on a log scale.
    let picks: Vec<usize> = {
        let mut v: Vec<usize> = (0..10).map(|i| ((n - 1) as f64 * (i as f64 / 9.0)).round() as usize).collect();
        v.dedup();
        v
    };
    for i in picks {
        let p = frf.plant.lines[i];
        let mut row = vec![
            format!("{:.1}", p.frequency_hz),
            format!("{:.4}", p.response.norm() * 1e6),
            format!("{:.2}", 100.0 * p.std / p.response.norm()),
            format!("{:.1}", p.response.arg().to_degrees()),
        ];
        if let Some(m) = model {
            row.push(format!("{:.4}", m.lines[i].response.norm() * 1e6));
        }
        row.push(format!("{:.3}", frf.input_sensitivity.lines[i].response.norm()));
        row.push(format!("{:.4}", frf.process_sensitivity.lines[i].response.norm() * 1e6));
        table.add_row(row);
    }
    println!("{table}");
    let not_finite = frf.plant.lines.iter().filter(|l| !l.response.is_finite()).count();
    if not_finite > 0 {
        let (u_min, u_max) = frf.u_range_v;
        println!(
            "warning: {not_finite} of {n} plant lines are not finite: u's spectrum vanished there (u in the window spans {u_min} to {u_max} V, {} ticks had no fresh sample)",
            stale
        );
    }
    let d = frf.plant.distortion();
    let above = |level: f64| level > d.noise_db + 6.0;
    let verdict = match (above(d.odd_db), above(d.even_db)) {
        (true, true) => "odd and even lines above the noise: odd- and even-order distortion (or the reference's own harmonics)",
        (true, false) => "odd lines above the noise: odd-order distortion (hysteresis)",
        (false, true) => "even lines above the noise: even-order distortion (or the reference's own harmonics)",
        (false, false) => "no distortion above the noise",
    };
    println!(
        "quiet lines of y, re the excited ones: odd {:.1} dB, even {:.1} dB, noise {:.1} dB: {verdict}",
        d.odd_db, d.even_db, d.noise_db
    );
    let noisy = frf.plant.lines.iter().filter(|l| l.std > 0.3 * l.response.norm()).count();
    if noisy > 0 {
        println!(
            "note: {noisy} of {n} lines are uncertain by more than 30 %: a larger --amplitude-v, more --periods or a narrower --band \
             (more power per line), or a quieter reference (its own motion is not periodic in the probe's period: it counts as noise)"
        );
    }
    if frf.clamped_ticks > 0 {
        println!("warning: {} ticks of the measured periods were clamped: the loop was not linear there", frf.clamped_ticks);
    }
    if stale > 0 {
        println!("note: {stale} ticks of the window had no fresh sample (the last one was held)");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quiet_ticks_never_underflow_on_hostile_tick_numbers() {
        let mut q = Quiet::default();
        assert_eq!(q.ticks(), 0);
        q.see_tick(1, 10, 0);
        q.see_tick(1, 110, 0);
        assert_eq!(q.ticks(), 100);
        q.see_tick(1, 0, 0); // backwards: counted again from here, not 2^64 − 110 ticks
        assert_eq!(q.ticks(), 0);
        q.see_tick(1, u64::MAX, 0);
        assert_eq!(q.ticks(), u64::MAX);
        q.see_tick(1, 5, 0);
        assert_eq!(q.ticks(), 0);
        q.see_tick(1, 9, TraceFlags::FAULT);
        q.see_tick(1, 12, 0);
        assert_eq!(q.ticks(), 3);
        q.see_tick(2, 1, 0); // a new run
        assert_eq!(q.ticks(), 0);
    }
}
