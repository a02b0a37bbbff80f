//! Issue 17: every reference kind from `config/references.toml`, and every refusal of a wrong one
//! naming its key (and, for a file, the file's line).

use galfenol_control::reference::Shape;
use galfenol_settings::parse;
use std::path::{Path, PathBuf};

fn config_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config")
}

fn text() -> String {
    std::fs::read_to_string(config_dir().join("references.toml")).unwrap()
}

#[test]
fn the_example_file_builds_every_kind() {
    let c = parse(&config_dir().join("references.toml"), &text()).unwrap();
    let kinds: Vec<&str> = c.scenarios.iter().map(|s| s.reference.shape().kind()).collect();
    assert_eq!(kinds, ["triangle", "moves", "file", "sines"]);
    // The triangle peaks at ±1 µm a quarter-period after t = 0 (past the fade-in).
    let tri = &c.scenarios[0].reference;
    assert!((tri.value(0.525) - 1e-6).abs() < 1e-15 && (tri.value(0.575) + 1e-6).abs() < 1e-15);
    // The moves end back on 0.5 µm.
    assert!((c.scenarios[1].reference.value(0.59) - 0.5e-6).abs() < 1e-18);
    // The file replays the lab nonperiodic scenario's reference (sampled at 1 kHz).
    let lab = galfenol_settings::load(&config_dir().join("default.toml")).unwrap();
    let analytic = &lab.scenario("nonperiodic").unwrap().reference;
    let file = &c.scenarios[2].reference;
    assert!(matches!(file.shape(), Shape::Samples(s) if s.len() == 1601));
    let worst = (0..15_000).map(|k| (file.value(k as f64 * 1e-4) - analytic.value(k as f64 * 1e-4)).abs()).fold(0.0, f64::max);
    assert!(worst < 1e-10, "file vs analytic: {worst} m");
    // The burst: its 60 Hz component only between 0.5 and 1.0 s.
    let burst = &c.scenarios[3].reference;
    let two_hz = |t: f64| 0.5e-6 * (2.0 * std::f64::consts::PI * 2.0 * t).sin();
    assert!((burst.value(0.4) - two_hz(0.4)).abs() < 1e-18 && (burst.value(1.2) - two_hz(1.2)).abs() < 1e-18);
    assert!((burst.value(0.76) - two_hz(0.76)).abs() > 1e-8);
}

/// (what, replace `from` by `to` in references.toml, the key the error names, a phrase it contains)
const CASES: &[(&str, &str, &str, &str, &str)] = &[
    ("unknown kind", "kind = \"triangle\"", "kind = \"sawtooth\"", "scenario[0].reference.kind", "unknown reference kind \"sawtooth\""),
    ("sines as a kind", "kind = \"triangle\"", "kind = \"sines\"", "scenario[0].reference.kind", "the scenario's own `sine` array"),
    ("turnaround above 1", "turnaround_fraction = 0.1", "turnaround_fraction = 1.5", "scenario[0].reference.turnaround_fraction", "(0, 1]"),
    (
        "triangle without frequency",
        "frequency_hz = 10.0\noffset_um",
        "offset_um",
        "scenario[0].reference.frequency_hz",
        "needs `frequency_hz`",
    ),
    (
        "a file key on a triangle",
        "offset_um = 0.0",
        "offset_um = 0.0\npath = \"x.csv\"",
        "scenario[0].reference.path",
        "does not apply to a triangle",
    ),
    ("negative speed", "velocity_um_per_s = 50.0", "velocity_um_per_s = -1.0", "scenario[1].reference.velocity_um_per_s", "> 0"),
    (
        "negative dwell",
        "target_um = 0.5\ndwell_s = 0.1",
        "target_um = 0.5\ndwell_s = -0.1",
        "scenario[1].reference.move[0].dwell_s",
        ">= 0",
    ),
    (
        "moves without acceleration",
        "acceleration_um_per_s2 = 2.0e4\n",
        "",
        "scenario[1].reference.acceleration_um_per_s2",
        "needs `acceleration_um_per_s2`",
    ),
    ("missing file", "references/lab-nonperiodic-1khz.csv", "references/none.csv", "scenario[2].reference.path", "cannot read"),
    (
        "unknown unit",
        "column = \"x_m\"",
        "column = \"x_m\"\nposition_unit = \"furlong\"",
        "scenario[2].reference.position_unit",
        "unknown position unit",
    ),
    ("unknown column", "column = \"x_m\"", "column = \"x_d_m\"", "scenario[2].reference.path", "no column \"x_d_m\""),
    (
        "run longer than the file",
        "duration_s = 1.5\nerror_window_s = [0.4, 1.5]\n\n[scenario.reference]\nkind = \"file\"",
        "duration_s = 2.0\nerror_window_s = [0.4, 1.5]\n\n[scenario.reference]\nkind = \"file\"",
        "scenario[2].reference.path",
        "the file covers 1.6 s",
    ),
    ("gap above the limit", "max_gap_s = 0.002", "max_gap_s = 0.0005", "scenario[2].reference.path", "is larger than max_gap_s = 0.0005 s"),
    (
        "sines and a reference",
        "turnaround_fraction = 0.1",
        "turnaround_fraction = 0.1\n[[scenario.sine]]\namplitude_um = 1.0\nfrequency_hz = 1.0",
        "scenario[0].sine",
        "not both",
    ),
    ("envelope without ramp", ", ramp_s = 0.05 }", " }", "scenario[3].sine[1].ramp_s", "needs ramp_s"),
    (
        "envelope too short",
        "end_s = 1.0, ramp_s = 0.05",
        "end_s = 0.55, ramp_s = 0.05",
        "scenario[3].sine[1].end_s",
        "shorter than its two ramps",
    ),
];

#[test]
fn every_wrong_reference_names_its_key_and_reason() {
    let text = text();
    for &(what, from, to, key, reason) in CASES {
        assert!(text.contains(from), "test bug ({what}): `{from}` is not in references.toml");
        let broken = text.replacen(from, to, 1);
        let err = parse(&config_dir().join("references.toml"), &broken).err().unwrap_or_else(|| panic!("{what}: accepted")).to_string();
        assert!(err.contains(&format!("key `{key}`")), "{what}: does not name `{key}`: {err}");
        assert!(err.contains(reason), "{what}: reason lacks \"{reason}\": {err}");
        assert!(err.split(':').nth(1).and_then(|l| l.parse::<usize>().ok()).is_some(), "{what}: no line number: {err}");
    }
}

#[test]
fn a_bad_csv_row_is_named_by_its_line_through_the_configuration() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("references")).unwrap();
    let csv = std::fs::read_to_string(config_dir().join("references/lab-nonperiodic-1khz.csv")).unwrap();
    // Line 1 is a comment, line 2 the header: the 5th data row is line 7.
    for (what, row, phrase) in [
        ("NaN position", "0.004,NaN", "line 7: x_m is NaN"),
        ("time going back", "0.002,0", "line 7: time 0.002 s is not after line 6's 0.003 s"),
        ("not a number", "0.004,x", "line 7: x_m \"x\" is not a number"),
    ] {
        let mut lines: Vec<&str> = csv.lines().collect();
        lines[6] = row;
        std::fs::write(dir.path().join("references/lab-nonperiodic-1khz.csv"), lines.join("\n")).unwrap();
        let err = parse(&dir.path().join("references.toml"), &text()).err().unwrap_or_else(|| panic!("{what}: accepted")).to_string();
        assert!(err.contains("key `scenario[2].reference.path`") && err.contains(phrase), "{what}: {err}");
        assert!(err.contains("lab-nonperiodic-1khz.csv"), "{what}: does not name the file: {err}");
    }
}
