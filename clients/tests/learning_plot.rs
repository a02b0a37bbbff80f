//! `galfenol plot` on an experiment that learned: `learning.csv` beside the traces gives a figure
//! of the error per period per family-scenario, and a broken `learning.csv` is bad input naming
//! the file and the line (exit 2), never a panic.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use galfenol_experiment::output::{LEARNING_HEADER, TRACE_HEADER};

fn galfenol(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_galfenol")).args(args).output().expect("run galfenol")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A 100 Hz run of 200 ticks at 10 kHz, 1 µm amplitude, tracked with a 2 % lag.
fn write_trace(path: &Path) {
    let mut text = TRACE_HEADER.join(",") + "\n";
    for k in 0..200 {
        let t_s = k as f64 * 1e-4;
        let x_d_m = 1e-6 * (2.0 * std::f64::consts::PI * 100.0 * t_s).sin();
        let y_m = 0.98 * x_d_m;
        text += &format!("{t_s},{x_d_m},{y_m},{y_m},{},0,0,{},NaN\n", x_d_m * 1e5, x_d_m * 1e4);
    }
    std::fs::write(path, text).unwrap();
}

/// `learning.csv` rows for `controller` on lab/100hz: `n` periods of falling error, µm.
fn learning_rows(controller: &str, n: usize, true_max_um: impl Fn(usize) -> String) -> String {
    (0..n)
        .map(|k| {
            let measured = 0.02 * 0.9f64.powi(k as i32);
            format!("lab,100hz,{controller},{k},{},{measured},{},{},0,100\n", k as f64 * 0.01, measured / 2.5, true_max_um(k))
        })
        .collect()
}

/// `rows` with field `field` (0-based, in `LEARNING_HEADER`'s order) of the rows `which` picks
/// (0-based row index) set to `value`.
fn with_field(rows: &str, which: impl Fn(usize) -> bool, field: usize, value: &str) -> String {
    rows.lines()
        .enumerate()
        .map(|(i, l)| {
            let mut f: Vec<&str> = l.split(',').collect();
            if which(i) {
                f[field] = value;
            }
            f.join(",") + "\n"
        })
        .collect()
}

/// An experiment directory with one trace and `learning.csv` holding `learning` after its header.
fn experiment(dir: &Path, learning: &str) -> PathBuf {
    let exp = dir.join("exp");
    std::fs::create_dir_all(&exp).unwrap();
    write_trace(&exp.join("lab-100hz-hobdob.csv"));
    std::fs::write(exp.join("learning.csv"), LEARNING_HEADER.join(",") + "\n" + learning).unwrap();
    exp
}

fn plot(exp: &Path, out: &Path) -> Output {
    galfenol(&["plot", "--input", exp.to_str().unwrap(), "--out", out.to_str().unwrap()])
}

#[test]
fn learning_csv_gives_a_figure_of_the_error_per_period() {
    let dir = tempfile::tempdir().unwrap();
    // The last period of hobdob has no true position (NaN): skipped, not a failure.
    let rows = learning_rows("hobdob", 20, |k| if k == 19 { "NaN".into() } else { (0.017 * 0.85f64.powi(k as i32)).to_string() })
        + &learning_rows("hob", 20, |k| (0.03 * 0.95f64.powi(k as i32)).to_string());
    let exp = experiment(dir.path(), &rows);
    let figs = dir.path().join("figs");
    let o = plot(&exp, &figs);
    assert!(o.status.success(), "{}", stderr(&o));
    let listed = stdout(&o);
    for f in ["learning-lab-100hz.png", "learning-lab-100hz.svg"] {
        let path = figs.join(f);
        let len = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
        assert!(len > 10_000, "{f}: {len} bytes");
        assert!(listed.contains(&format!("wrote {}", path.display())), "{f} not listed: {listed}");
    }
    let svg = std::fs::read_to_string(figs.join("learning-lab-100hz.svg")).unwrap();
    for series in ["hobdob true", "hobdob measured", "hob true", "hob measured"] {
        assert!(svg.contains(series), "{series} missing from the legend");
    }
    // learning.csv is not a trace: no tracking figure of it.
    assert!(!figs.join("learning.png").exists() && !listed.contains("learning.png"), "{listed}");
    assert!(figs.join("lab-100hz-hobdob.png").exists() && figs.join("hysteresis-lab-100hz.png").exists());
}

#[test]
fn a_corrupt_learning_csv_line_is_bad_input_naming_the_file_and_the_line() {
    let dir = tempfile::tempdir().unwrap();
    // Line 4 of the file (the header is line 1): a max error that is not a number.
    let rows = with_field(&learning_rows("hobdob", 5, |_| "0.01".into()), |i| i == 2, 5, "0.0162x");
    let exp = experiment(dir.path(), &rows);
    let figs = dir.path().join("figs");
    let o = plot(&exp, &figs);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains(&format!("{}:4:", exp.join("learning.csv").display())), "{err}");
    assert!(err.contains("max_error_um") && err.contains("0.0162x"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(std::fs::read_dir(&figs).unwrap().count(), 0, "nothing drawn from a directory with bad input");
}

#[test]
fn a_learning_csv_with_another_header_or_a_short_row_is_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let exp = experiment(dir.path(), &learning_rows("hobdob", 3, |_| "0.01".into()));
    let path = exp.join("learning.csv");
    let text = std::fs::read_to_string(&path).unwrap();
    std::fs::write(&path, text.replacen("max_error_true_um", "max_true_um", 1)).unwrap();
    let o = plot(&exp, &dir.path().join("figs"));
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains(&format!("{}:1:", path.display())) && err.contains("max_true_um"), "{err}");

    std::fs::write(&path, text + "lab,100hz,hobdob,3,0.03\n").unwrap();
    let o = plot(&exp, &dir.path().join("figs"));
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains(&format!("{}:5:", path.display())), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn a_learning_csv_without_a_finite_error_warns_and_draws_the_rest() {
    let dir = tempfile::tempdir().unwrap();
    // No true position, and the measured max error NaN as well: no point at all.
    let rows = with_field(&learning_rows("hobdob", 4, |_| "NaN".into()), |_| true, 5, "NaN");
    let exp = experiment(dir.path(), &rows);
    let figs = dir.path().join("figs");
    let o = plot(&exp, &figs);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("warning:") && stderr(&o).contains("lab-100hz") && stderr(&o).contains("no learning figure"),
        "{}",
        stderr(&o)
    );
    assert!(!figs.join("learning-lab-100hz.png").exists());
    assert!(figs.join("lab-100hz-hobdob.png").exists(), "the traces are still drawn");
}
