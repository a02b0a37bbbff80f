//! The four noise-free golden traces of the reference simulation (tests/golden, from DESIGN §7),
//! sample by sample: y, u and ĥ must agree to 1e-6 of each signal's range at every tick, and the
//! max error in the window [0.05, 0.25] s must match the golden file's to 1e-6 relative. (They agree
//! to ~1e-14; the margin is for floating-point evaluation order only.)

use galfenol_control::ControllerKind;
use galfenol_experiment::{metrics, run_lockstep};
use galfenol_settings::parse;
use std::path::Path;

fn repo(path: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(path)
}

struct Golden {
    x_d: Vec<f64>,
    y: Vec<f64>,
    u: Vec<f64>,
    h: Vec<f64>,
}

fn golden(name: &str) -> Golden {
    let mut r = csv::Reader::from_path(repo("tests/golden").join(name)).unwrap();
    let mut g = Golden { x_d: vec![], y: vec![], u: vec![], h: vec![] };
    for rec in r.records() {
        let rec = rec.unwrap();
        let f = |i: usize| rec[i].parse::<f64>().unwrap();
        g.x_d.push(f(2));
        g.y.push(f(3));
        g.u.push(f(4));
        g.h.push(f(5));
    }
    g
}

fn check(config: &str, twin: &str, kind: ControllerKind, file: &str, expected_max_error_um: f64) {
    let text = std::fs::read_to_string(repo(config)).unwrap().replace("twin = \"stage\"", &format!("twin = \"{twin}\""));
    let cfg = parse(Path::new(config), &text).unwrap();
    let scenario = cfg.scenario("100hz").unwrap();
    let mut twin = scenario.twin.clone();
    twin.sensor_noise_rms_m = 0.0;
    let law = galfenol_control::ControlLawParams { kind, ..cfg.controller };
    let trace = run_lockstep(law, scenario, twin, |_| {}).unwrap();
    let g = golden(file);
    assert_eq!(trace.len(), g.y.len());
    let range = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let (ry, ru, rh) = (range(&g.y), range(&g.u), range(&g.h));
    let worst = trace.iter().enumerate().fold(0.0f64, |w, (k, row)| {
        w.max((row.signals.measured_m - g.y[k]).abs() / ry)
            .max((row.signals.command_v - g.u[k]).abs() / ru)
            .max((row.signals.hysteresis_state_a - g.h[k]).abs() / rh)
    });
    eprintln!("{file}: worst departure {worst:.1e} of each signal's range");
    for (k, row) in trace.iter().enumerate() {
        let ok = (row.signals.measured_m - g.y[k]).abs() <= 1e-6 * ry
            && (row.signals.command_v - g.u[k]).abs() <= 1e-6 * ru
            && (row.signals.hysteresis_state_a - g.h[k]).abs() <= 1e-6 * rh;
        assert!(
            ok,
            "{file}: first departure at k = {k}: y {} vs {}, u {} vs {}, h {} vs {}",
            row.signals.measured_m, g.y[k], row.signals.command_v, g.u[k], row.signals.hysteresis_state_a, g.h[k]
        );
    }
    let m = metrics(&trace, None, scenario.error_window_s);
    // The golden file's own max error over the window (the tables of docs/reproducing-the-paper.md round it).
    let golden_max_um = (500..g.y.len()).map(|k| (g.x_d[k] - g.y[k]).abs()).fold(0.0, f64::max) * 1e6;
    assert!(
        (golden_max_um / expected_max_error_um - 1.0).abs() < 5e-3,
        "test bug: table value {expected_max_error_um} vs file {golden_max_um}"
    );
    assert!((m.max_error_um / golden_max_um - 1.0).abs() < 1e-6, "{file}: max error {} µm vs golden {golden_max_um}", m.max_error_um);
}

#[test]
fn paper_100hz_hobdob_matches_golden() {
    check("config/paper.toml", "stage", ControllerKind::HobDob, "paper-100hz-hobdob.csv", 0.04750);
}

#[test]
fn paper_100hz_hob_matches_golden() {
    check("config/paper.toml", "stage", ControllerKind::Hob, "paper-100hz-hob.csv", 0.11743);
}

#[test]
fn lab_100hz_hobdob_matches_golden() {
    check("config/default.toml", "stage", ControllerKind::HobDob, "lab-100hz-hobdob.csv", 0.00616);
}

#[test]
fn nominal_paper_100hz_hob_matches_golden() {
    check("config/paper.toml", "nominal", ControllerKind::Hob, "nominal-paper-100hz-hob.csv", 0.00093);
}
