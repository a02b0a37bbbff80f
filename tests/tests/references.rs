//! Issue 17 through the real binaries: every reference kind runs byte-identical over `--ipc`, the
//! check before anything moves refuses the paper's 2 µm / 100 Hz sine under ±10 V in
//! `check-reference`, `experiment`, `run` and the daemon (exit 2, naming ~44 V and the time), passes
//! every shipped scenario with a predicted peak within 5 % of what HOB commands on the scenario's
//! own twin (not the model the prediction steps: an independent plant, with its noise), and a file replaying the lab nonperiodic reference at 10 kHz tracks like the analytic one.

use galfenol_tests::{bin, csv_rows, files, repo_root};
use std::path::Path;
use std::process::Command;

fn galfenol(args: &[&str]) -> std::process::Output {
    Command::new(bin("galfenol")).current_dir(repo_root()).args(args).output().unwrap()
}

#[test]
fn every_reference_kind_is_byte_identical_over_ipc() {
    let _serial = galfenol_tests::realtime_lock();
    let dir = tempfile::tempdir().unwrap();
    let (ipc, local) = (dir.path().join("ipc"), dir.path().join("local"));
    for (out, extra) in [(&ipc, &["--ipc", "--no-rt"][..]), (&local, &[][..])] {
        let o = galfenol(
            &[
                &[
                    "experiment",
                    "--config",
                    "config/references.toml",
                    "--controller",
                    "hobdob",
                    "--seed",
                    "7",
                    "--out",
                    out.to_str().unwrap(),
                ][..],
                extra,
            ]
            .concat(),
        );
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let (a, b) = (files(&ipc), files(&local));
    let names: Vec<&str> = a.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        [
            "lab-burst-hobdob.csv",
            "lab-file-nonperiodic-hobdob.csv",
            "lab-steps-5x0.5um-hobdob.csv",
            "lab-triangle-10hz-hobdob.csv",
            "summary.csv"
        ]
    );
    let names_of = |files: &[(String, Vec<u8>)]| files.iter().map(|(n, _)| n.clone()).collect::<Vec<_>>();
    assert_eq!(names_of(&a[..]), names_of(&b[..]), "the same files from both runs");
    for ((na, ba), (_, bb)) in a.iter().zip(&b) {
        assert!(ba == bb, "{na} differs between --ipc and in-process");
    }
}

#[test]
fn the_papers_100_hz_sine_is_refused_under_10_volts_everywhere() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("too-much.toml");
    std::fs::write(
        &config,
        galfenol_tests::config_variant_text(
            "config/default.toml",
            &[(
                "{ amplitude_um = 0.2, frequency_hz = 100.0, phase_rad = 0.0 }",
                "{ amplitude_um = 2.0, frequency_hz = 100.0, phase_rad = 0.0 }",
            )],
        ),
    )
    .unwrap();
    let c = config.to_str().unwrap();
    let named = |text: &str, what: &str| {
        assert!(text.contains("scenario \"100hz\": the model predicts 4") && text.contains("V at t = 0.0"), "{what}: {text}");
        assert!(text.contains("beyond the command limit ±10 V"), "{what}: {text}");
        let volts: f64 = text.split("predicts ").nth(1).and_then(|r| r.split(' ').next()).and_then(|v| v.parse().ok()).unwrap();
        assert!((volts - 44.0).abs() < 3.0, "{what}: {volts} V");
    };
    let check = galfenol(&["check-reference", "--config", c]);
    assert_eq!(check.status.code(), Some(2));
    let stdout = String::from_utf8_lossy(&check.stdout);
    for name in ["1hz", "100hz", "nonperiodic", "nonperiodic+disturbance"] {
        assert!(stdout.contains(&format!("  {name}: predicted peak ")), "{stdout}");
    }
    assert!(stdout.contains("100hz: predicted peak") && stdout.contains("REFUSED"), "{stdout}");
    named(&String::from_utf8_lossy(&check.stderr), "check-reference");

    let out = dir.path().join("out");
    let experiment = galfenol(&["experiment", "--config", c, "--out", out.to_str().unwrap()]);
    assert_eq!(experiment.status.code(), Some(2));
    named(&String::from_utf8_lossy(&experiment.stderr), "experiment");
    assert!(!out.exists(), "experiment wrote output before refusing");
    // The other scenarios alone are fine.
    assert_eq!(galfenol(&["check-reference", "--config", c, "--scenario", "1hz", "nonperiodic"]).status.code(), Some(0));

    let run = galfenol(&["run", "--config", c, "--no-rt", "--instance", &galfenol_tests::unique_instance("refuse-run")]);
    assert_eq!(run.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&run.stderr);
    named(&stderr, "run");
    assert!(!stderr.contains("starting galfenol-plant-sim"), "run started processes: {stderr}");

    let daemon = Command::new(bin("galfenold"))
        .args(["--config", c, "--no-rt", "--instance", &galfenol_tests::unique_instance("refuse-d"), "--scenario", "100hz"])
        .output()
        .unwrap();
    assert_eq!(daemon.status.code(), Some(2));
    named(&String::from_utf8_lossy(&daemon.stderr), "galfenold");
}

#[test]
fn every_shipped_scenario_passes_and_its_predicted_peak_is_what_hob_commands_on_its_twin() {
    let dir = tempfile::tempdir().unwrap();
    for config in ["default", "paper", "learning", "paper-learning", "references"] {
        let path = format!("config/{config}.toml");
        let check = galfenol(&["check-reference", "--config", &path]);
        let stdout = String::from_utf8_lossy(&check.stdout).into_owned();
        assert_eq!(check.status.code(), Some(0), "{config}: {stdout}{}", String::from_utf8_lossy(&check.stderr));
        let out = dir.path().join(config);
        let o = galfenol(&["experiment", "--config", &path, "--controller", "hob", "--no-learning", "--out", out.to_str().unwrap()]);
        assert!(o.status.success(), "{config}: {}", String::from_utf8_lossy(&o.stderr));
        let rows = csv_rows(&out.join("summary.csv"));
        assert!(!rows.is_empty());
        for row in rows {
            let name = &row["scenario"];
            let line = stdout
                .lines()
                .find(|l| l.trim_start().starts_with(&format!("{name}: predicted peak ")))
                .unwrap_or_else(|| panic!("{config}: {name} not checked: {stdout}"));
            let predicted: f64 =
                line.split("predicted peak ").nth(1).and_then(|r| r.split(' ').next()).and_then(|v| v.parse().ok()).unwrap();
            let commanded: f64 = row["peak_command_v"].parse().unwrap();
            assert!(
                (predicted - commanded).abs() <= 0.05 * commanded,
                "{config} {name}: predicted {predicted} V, HOB commanded {commanded} V"
            );
        }
    }
}

/// The lab nonperiodic reference sampled at 10 kHz into `dir`/lab-nonperiodic-10khz.csv, and a
/// configuration whose nonperiodic scenario replays it.
fn replay_config(dir: &Path) -> std::path::PathBuf {
    let lab = galfenol_settings::load(&galfenol_tests::repo_file("config/default.toml")).unwrap();
    let analytic = &lab.scenario("nonperiodic").unwrap().reference;
    let mut csv = String::from("t_s,x_m\n");
    for k in 0..=15_010u64 {
        let t = k as f64 * 1e-4;
        csv.push_str(&format!("{t},{}\n", analytic.value(t)));
    }
    std::fs::write(dir.join("lab-nonperiodic-10khz.csv"), csv).unwrap();
    let text = galfenol_tests::config_variant_text(
        "config/default.toml",
        &[(
            "sine = [\n    { amplitude_um = 0.24, frequency_hz = 5.0, phase_rad = 0.0 },\n    { amplitude_um = 0.18, frequency_hz = 23.0, phase_rad = 0.7 },\n    { amplitude_um = 0.15, frequency_hz = 47.0, phase_rad = 1.9 },\n    { amplitude_um = 0.15, frequency_hz = 89.0, phase_rad = 2.6 },\n]",
            "[scenario.reference]\nkind = \"file\"\npath = \"lab-nonperiodic-10khz.csv\"",
        )],
    );
    let path = dir.join("replay.toml");
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn a_file_sampled_from_the_nonperiodic_reference_tracks_within_ten_percent_of_it() {
    let dir = tempfile::tempdir().unwrap();
    let replay = replay_config(dir.path());
    let mut errors = Vec::new();
    for (config, out) in [(galfenol_tests::repo_file("config/default.toml"), "analytic"), (replay, "file")] {
        let out = dir.path().join(out);
        let o = galfenol(&[
            "experiment",
            "--config",
            config.to_str().unwrap(),
            "--scenario",
            "nonperiodic",
            "--controller",
            "hob,hobdob",
            "--seed",
            "1",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        errors.push(csv_rows(&out.join("summary.csv")));
    }
    assert_eq!(errors[0].len(), errors[1].len(), "the same rows from both runs");
    for (a, f) in errors[0].iter().zip(&errors[1]) {
        assert_eq!(a["controller"], f["controller"]);
        for column in ["max_error_um", "max_error_true_um"] {
            let (analytic, file): (f64, f64) = (a[column].parse().unwrap(), f[column].parse().unwrap());
            eprintln!(
                "{} {column}: analytic {analytic:.5} µm, file {file:.5} µm ({:+.2} %)",
                a["controller"],
                100.0 * (file / analytic - 1.0)
            );
            assert!(file <= 1.10 * analytic, "{} {column}: file {file} µm vs analytic {analytic} µm", a["controller"]);
        }
    }
}
