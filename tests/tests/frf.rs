//! `galfenol frf` on a running daemon (issue 14, item 5): the probe is set live, captured from
//! the trace, and removed again; the plant estimated in closed loop in real time agrees with the
//! same probe's estimate in-process on the same twin; bad probes are refused before anything
//! changes. The verdict counts lines, rows and generations, never time.

use galfenol_control::program::{MultisineSegment, Program};
use galfenol_control::{ControlLawParams, Reference};
use galfenol_ident::closed_loop::{loop_frf, probe_on_twin};
use galfenol_tests::{Proc, bin, csv_rows, start_plant_sim, unique_instance};
use std::process::{Command, Output};
use std::time::Duration;

fn galfenol(instance: &str, args: &[&str]) -> Output {
    Command::new(bin("galfenol")).args(args).args(["--instance", instance]).output().unwrap()
}

fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// The lab configuration with its 1hz scenario turned into a near-setpoint (0.01 µm) of 6 s: the
/// probe then dominates the loop's motion, and a run holds the settling second and the probe.
fn setpoint_config(dir: &std::path::Path) -> std::path::PathBuf {
    let path = dir.join("setpoint.toml");
    let text = galfenol_tests::config_variant_text(
        "config/default.toml",
        &[
            (
                "{ amplitude_um = 1.5, frequency_hz = 1.0, phase_rad = 0.0 },",
                "{ amplitude_um = 0.01, frequency_hz = 1.0, phase_rad = 0.0 },",
            ),
            ("duration_s = 3.0\n", "duration_s = 6.0\n"),
        ],
    );
    std::fs::write(&path, text).unwrap();
    path
}

fn generation_shown(instance: &str) -> String {
    let o = galfenol(instance, &["params"]);
    assert!(o.status.success(), "{}", text(&o));
    text(&o).lines().next().unwrap_or_default().to_owned()
}

#[test]
fn a_live_frf_on_the_running_loop_matches_the_in_process_estimate_and_leaves_no_probe() {
    let _serial = galfenol_tests::realtime_lock();
    let dir = tempfile::tempdir().unwrap();
    let config_path = setpoint_config(dir.path());
    let instance = unique_instance("frf");
    let sim: Proc = start_plant_sim(&config_path, &instance, &[]);
    let daemon: Proc = galfenol_tests::start_daemon(&config_path, &instance, &["--scenario", "1hz", "--forever"]);
    // The tuning service is up once `params` answers (a watchdog of 10 s).
    for _ in 0..200 {
        if galfenol(&instance, &["params"]).status.success() {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!(generation_shown(&instance), "# parameter generation 0");

    // Refused before anything changes: by the daemon (its command limit) or before asking it.
    let out = dir.path().join("frf");
    let out_s = out.to_str().unwrap();
    for (args, says) in [
        (
            vec!["frf", "--amplitude-v", "12", "--out", out_s],
            "controller.probe.amplitude_v: multisine: peak 12 V exceeds the DAC range ±10 V",
        ),
        (vec!["frf", "--amplitude-v", "1", "--band", "5..6000", "--out", out_s], "reaches Nyquist"),
        (vec!["frf", "--amplitude-v", "1", "--periods", "2", "--out", out_s], "no noise estimate"),
        (vec!["frf", "--amplitude-v", "-1", "--out", out_s], "--amplitude-v: must be a positive peak"),
    ] {
        let o = galfenol(&instance, &args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", text(&o));
        assert!(text(&o).contains(says), "{args:?}: {}", text(&o));
    }
    assert_eq!(generation_shown(&instance), "# parameter generation 0", "refusals changed nothing");
    assert!(!out.exists(), "a refused probe leaves no output directory");

    let o = galfenol(&instance, &["frf", "--amplitude-v", "2", "--out", out_s]);
    assert!(o.status.success(), "{}", text(&o));
    // The probe is gone: every attempt set it and took it back (the last set is amplitude 0).
    let shown = text(&galfenol(&instance, &["params"]));
    let generation: u64 = shown.lines().next().unwrap().trim_start_matches("# parameter generation ").parse().unwrap();
    assert!(generation >= 2 && generation.is_multiple_of(2), "{shown}");
    assert!(
        shown
            .lines()
            .any(|l| l.starts_with(&format!("# generation {generation} ")) && l.contains("controller.probe.amplitude_v: 2.0 → 0.0")),
        "{shown}"
    );

    // Taken back whatever ends the capture early. A timeout shorter than the probe (1 s): the
    // probe goes on and comes off again, and the command fails saying why.
    let before: u64 = generation_shown(&instance).trim_start_matches("# parameter generation ").parse().unwrap();
    let timed_out_dir = dir.path().join("frf-timeout");
    let t = galfenol(
        &instance,
        &["frf", "--amplitude-v", "1", "--settle-s", "0", "--timeout-s", "0.3", "--out", timed_out_dir.to_str().unwrap()],
    );
    assert!(!t.status.success() && text(&t).contains("not captured within --timeout-s 0.3"), "{}", text(&t));
    let after_timeout = assert_probe_off(&instance, before + 2, "1.0");
    // Ctrl-C once the probe is on.
    let (frf, _) = frf_while_probe_on(&instance, "1.5", &dir.path().join("frf-interrupted"), |frf| {
        unsafe { libc::kill(frf.id() as i32, libc::SIGINT) };
    });
    let interrupted = frf.wait_with_output().unwrap();
    let said = String::from_utf8_lossy(&interrupted.stderr);
    assert!(!interrupted.status.success() && said.contains("interrupted"), "{said}");
    let after_interrupt = assert_probe_off(&instance, after_timeout + 2, "1.5");
    // A lost reply: the probe's set is answered after the command stopped waiting (`--wait-s`
    // of 1 µs, shorter than the tuning thread's 1 ms poll); the daemon applied it all the same,
    // and the command takes it back (waiting out the busy slot) and fails saying why.
    let lost_dir = dir.path().join("frf-lost-reply");
    let lost = galfenol(
        &instance,
        &["frf", "--amplitude-v", "1.25", "--settle-s", "0", "--wait-s", "0.000001", "--out", lost_dir.to_str().unwrap()],
    );
    let said = text(&lost);
    assert!(!lost.status.success() && said.contains("no reply from the daemon") && said.contains("probe removed"), "{said}");
    let after_lost = assert_probe_off(&instance, after_interrupt + 2, "1.25");
    // A failed capture: somebody else sets a parameter during the probe; the capture cannot be
    // used (not retried), and the probe comes off.
    let (frf, failed_stdout) = frf_while_probe_on(&instance, "1.75", &dir.path().join("frf-failed"), |_| {
        let other = galfenol(&instance, &["set", "controller.dob.bandwidth_hz=590"]);
        assert!(other.status.success(), "{}", text(&other));
    });
    let failed = frf.wait_with_output().unwrap();
    let said = format!("{failed_stdout}\n{}", String::from_utf8_lossy(&failed.stderr));
    assert!(!failed.status.success() && said.contains("the parameters changed during the probe") && said.contains("probe off"), "{said}");
    assert_probe_off(&instance, after_lost + 3, "1.75");

    daemon.signal(libc::SIGINT);
    assert!(daemon.wait(Duration::from_secs(30)).success());
    sim.signal(libc::SIGTERM);
    assert!(sim.wait(Duration::from_secs(10)).success());
    let said = text(&o);
    assert!(said.contains("probe on: generation ") && said.contains("probe off: generation "), "{said}");
    for f in ["frf.csv", "frf-record.csv", "frf.png", "frf.svg"] {
        assert!(out.join(f).is_file(), "{f} missing: {said}");
    }

    // The record: the whole probe (1 fading-in + 8 measured + 1 fading-out period of 0.1 s),
    // tick after tick, with the probe the daemon played.
    let config = galfenol_settings::load(&config_path).unwrap();
    let t = config.controller.sample_period_s;
    let segment = MultisineSegment {
        period_samples: 1000,
        band_hz: [5.0, 500.0],
        spectrum: galfenol_control::excitation::Spectrum::Flat,
        peak_v: 2.0,
        transient_periods: 1,
        measured_periods: 8,
        seed: 1,
    };
    let probe = Program::probe(&segment, t, config.controller.command_limit_v).unwrap();
    let rows = csv_rows(&out.join("frf-record.csv"));
    assert_eq!(rows.len(), probe.command_v.len());
    let k0: u64 = rows[0]["k"].parse().unwrap();
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r["k"].parse::<u64>().unwrap(), k0 + i as u64);
        assert_eq!(r["probe_v"].parse::<f64>().unwrap(), probe.command_v[i], "row {i}");
    }

    // The plant u → y, estimated live in closed loop, against the same probe on the same twin
    // in-process (no reference): consistent within their uncertainty plus 5 % (the lost and late
    // ticks of a real-time run, and the 0.01 µm reference, are not in the in-process run).
    let law = ControlLawParams { probe: Some(segment), ..config.controller };
    let local = loop_frf(&probe, &probe_on_twin(law, Reference::zero(), config.twins["stage"].clone()).unwrap()).unwrap();
    let live: Vec<_> = csv_rows(&out.join("frf.csv")).into_iter().filter(|r| r["response"] == "plant_u_to_y_m_per_v").collect();
    assert_eq!(live.len(), local.plant.lines.len());
    let mut consistent = 0;
    let mut checked = 0;
    let mut model_close = 0;
    for (row, l) in live.iter().zip(&local.plant.lines) {
        let f: f64 = row["frequency_hz"].parse().unwrap();
        assert_eq!(f, l.frequency_hz);
        if !(50.0..=400.0).contains(&f) {
            continue;
        }
        let (re, im, std): (f64, f64, f64) = (row["re"].parse().unwrap(), row["im"].parse().unwrap(), row["std"].parse().unwrap());
        let distance = ((re - l.response.re).powi(2) + (im - l.response.im).powi(2)).sqrt();
        checked += 1;
        consistent += (distance <= 4.0 * (std * std + l.std * l.std).sqrt() + 0.05 * l.response.norm()) as usize;
        // The model column is the controller's model under the same command.
        let (model_re, model_im): (f64, f64) = (row["model_re"].parse().unwrap(), row["model_im"].parse().unwrap());
        // The model's response is estimated from the recorded command, so a line the live run
        // made noisy (a host stall) is noisy in it too: most lines, not every one.
        let model_off = (model_re - l.response.re).hypot(model_im - l.response.im) / l.response.norm();
        assert!(model_off.is_finite(), "the model at {f} Hz: {row:?}");
        model_close += (model_off < 0.25) as usize;
    }
    assert!(checked >= 8 && consistent * 10 >= checked * 8, "{consistent} of {checked} lines consistent:\n{said}");
    assert!(model_close * 10 >= checked * 8, "the model is within 25 % of the twin's response at {model_close} of {checked} lines");
}

/// `galfenol frf` with a probe of `amplitude_v` V, `meanwhile` done once it printed "probe on";
/// returns the process (stdout taken) and what it printed.
fn frf_while_probe_on(
    instance: &str,
    amplitude_v: &str,
    out: &std::path::Path,
    meanwhile: impl FnOnce(&std::process::Child),
) -> (std::process::Child, String) {
    use std::io::BufRead;
    let mut frf = Command::new(bin("galfenol"))
        .args(["frf", "--amplitude-v", amplitude_v, "--settle-s", "0", "--out", out.to_str().unwrap(), "--instance", instance])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = std::io::BufReader::new(frf.stdout.take().unwrap()).lines();
    let mut seen = Vec::new();
    for l in lines.by_ref().map_while(Result::ok) {
        seen.push(l);
        if seen.last().is_some_and(|l| l.starts_with("probe on: generation ")) {
            break;
        }
    }
    assert!(seen.last().is_some_and(|l| l.starts_with("probe on: generation ")), "the probe went on: {seen:?}");
    meanwhile(&frf);
    seen.extend(lines.map_while(Result::ok));
    (frf, seen.join("\n"))
}

/// The live set is at `at_least` or later (a run that ended under the probe makes the command
/// set it again: two generations more), by an even number of changes, and its last change took
/// the probe of `amplitude_v` V off.
fn assert_probe_off(instance: &str, at_least: u64, amplitude_v: &str) -> u64 {
    let shown = text(&galfenol(instance, &["params"]));
    let generation: u64 = shown.lines().next().unwrap().trim_start_matches("# parameter generation ").parse().unwrap();
    assert!(generation >= at_least && (generation - at_least).is_multiple_of(2), "{shown}");
    assert!(
        shown.lines().any(|l| l.starts_with(&format!("# generation {generation} "))
            && l.contains(&format!("controller.probe.amplitude_v: {amplitude_v} → 0.0"))),
        "{shown}"
    );
    generation
}

#[test]
fn frf_without_a_daemon_says_so() {
    let o = galfenol(&unique_instance("nofrf"), &["frf", "--amplitude-v", "1", "--out", "/tmp/never-written"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("no daemon is running on instance"), "{}", text(&o));
    assert!(!std::path::Path::new("/tmp/never-written").exists());
}
