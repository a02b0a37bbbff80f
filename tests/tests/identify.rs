//! `galfenol identify` through the real processes (issue 14): in lockstep the record and the
//! model are byte-identical to the in-process run on the same twin and seed; in real time the
//! model lands within the tolerances of the twin's truth, lost ticks skipped.

use galfenol_tests::{bin, csv_rows, files};
use std::path::Path;
use std::process::Command;

fn identify(out: &Path, extra: &[&str]) {
    let o = Command::new(bin("galfenol"))
        .current_dir(galfenol_tests::repo_root())
        .args(["identify", "--config", "config/default.toml", "--seed", "5", "--threads", "2", "--out", out.to_str().unwrap()])
        .args(extra)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// The `[model]` values of a model.toml (its comment header names the path and the date).
fn model_values(dir: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(dir.join("model.toml")).unwrap();
    text.lines().filter(|l| !l.starts_with('#')).map(str::to_owned).collect()
}

#[test]
fn identify_in_lockstep_through_the_processes_gives_the_in_process_model_byte_for_byte() {
    // Lockstep without real-time set-up: the verdict does not depend on the machine's timing.
    // It still takes the real-time lock: its two busy processes would otherwise share the CPUs
    // with the real-time run beside it and make that one lose ticks.
    let _serial = galfenol_tests::realtime_lock();
    let dir = tempfile::tempdir().unwrap();
    let (ipc, local) = (dir.path().join("ipc"), dir.path().join("local"));
    identify(&ipc, &["--ipc", "--no-rt"]);
    identify(&local, &[]);
    assert_eq!(model_values(&ipc), model_values(&local));
    let (a, b) = (files(&ipc), files(&local));
    let names_of = |files: &[(String, Vec<u8>)]| files.iter().map(|(n, _)| n.clone()).collect::<Vec<_>>();
    assert_eq!(names_of(&a[..]), names_of(&b[..]), "the same files from both runs");
    for ((na, ba), (_, bb)) in a.iter().zip(&b) {
        if na.ends_with(".csv") {
            assert!(ba == bb, "{na} differs between --ipc and in-process");
        }
    }
}

#[test]
fn identify_in_real_time_lands_within_the_tolerances_of_the_truth() {
    // A real-time run on this VM can be hit by host stalls (seconds of steal time: late and lost
    // samples by the thousand). The daemon catches up rather than skip releases, so they cost
    // samples (skipped by the fit), not the record's time base: 8 334 bad ticks still gave every
    // parameter within 1.3 %. A stall that leaves too little to fit can still miss, so the fit is
    // judged on the first of up to three runs, and every attempt's misses are reported if none
    // lands.
    let _serial = galfenol_tests::realtime_lock();
    let dir = tempfile::tempdir().unwrap();
    // The program as played in-process: tick k plays sample k.
    let local = dir.path().join("local");
    identify(&local, &[]);
    let program: Vec<String> = csv_rows(&local.join("identify-record.csv")).into_iter().map(|r| r["command_v"].clone()).collect();
    let mut attempts = Vec::new();
    for attempt in 0..3 {
        let out = dir.path().join(format!("rt{attempt}"));
        identify(&out, &["--ipc", "--realtime"]);
        // What the fit relies on, in every attempt: the daemon caught up instead of skipping
        // releases, so each command it sent is the program's sample of that tick; a skipped
        // release would shift every later one.
        let sent = csv_rows(&out.join("identify-record.csv"));
        assert_eq!(sent.len(), program.len(), "attempt {attempt}: the record has the whole program");
        // (A tick in fault sends 0 V, and the resume ramp after it clamps toward 0 V: a command
        // of the program's sign and no larger is its sample, clamped.)
        let shifted = sent
            .iter()
            .zip(&program)
            .filter(|(r, p)| {
                let (u, want): (f64, f64) = (r["command_v"].parse().unwrap(), p.parse().unwrap());
                !(u == want || u == 0.0 || (u.signum() == want.signum() && u.abs() < want.abs()))
            })
            .count();
        assert_eq!(shifted, 0, "attempt {attempt}: {shifted} commands are not the program's sample of their tick");
        let misses = misses_against_truth(&out);
        if misses.is_empty() {
            return;
        }
        attempts.push(misses.join("; "));
    }
    panic!("no real-time identification landed within the tolerances:\n{}", attempts.join("\n"));
}

/// The parameters of `dir`'s model.toml outside the tolerances of the twin's truth.
fn misses_against_truth(dir: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(dir.join("model.toml")).unwrap();
    let model: toml::Table = toml::from_str(&text).unwrap();
    let get = |table: &str, key: &str| model["model"][table][key].as_float().unwrap();
    // config/default.toml's twin.stage mapped to the held b0 = 32.95 and α = −0.45 (DESIGN §10).
    let force = 33.609 / 32.95;
    let c: f64 = -0.45 / -0.4455;
    let shape = c.powf(1.0 - 1.13);
    let mut misses = Vec::new();
    for (table, key, truth, tol) in [
        ("amplifier", "gain_a_per_v", 0.198, 0.01),
        ("amplifier", "time_constant_s", 1.56e-3, 0.01),
        ("hysteresis", "k_l_n_per_a", 0.006969 * force, 0.03),
        ("hysteresis", "k_h_n_per_a", 0.008585 * force / c, 0.03),
        ("mechanics", "a1", 840.02, 0.03),
        ("mechanics", "a0", 94743.0, 0.03),
        ("hysteresis", "beta", 0.3193 * shape, 0.10),
        ("hysteresis", "gamma", -0.1067 * shape, 0.10),
        ("hysteresis", "n", 1.13, 0.10),
    ] {
        let got = get(table, key);
        if (got / truth - 1.0).abs() > tol {
            misses.push(format!("{table}.{key}: {got} vs truth {truth} (tolerance {tol})"));
        }
    }
    misses
}
