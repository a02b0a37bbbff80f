//! The excitation program (built in `galfenol_control::program`, re-exported here) and a user's
//! own command read from a CSV file: every value checked, an error naming the file and the line.

pub use galfenol_control::program::*;
use std::path::Path;

/// Read a user's command: a CSV file with a header, a `command_v` column (V, one row per sample)
/// and optionally `t_s`, which must then advance by the sample period. Every value is checked;
/// an error names the file, the line and what is wrong.
pub fn read_command_csv(path: &Path, sample_period_s: f64) -> Result<UserCommand, ProgramError> {
    let bad = |reason: String| ProgramError::Csv { path: path.to_path_buf(), reason };
    let mut reader = csv::ReaderBuilder::new().trim(csv::Trim::All).from_path(path).map_err(|e| bad(format!("cannot read: {e}")))?;
    let headers = reader.headers().map_err(|e| bad(format!("cannot read the header: {e}")))?.clone();
    let column = |name: &str| headers.iter().position(|h| h == name);
    let command = column("command_v").ok_or_else(|| {
        bad(format!(
            "no `command_v` column (the header is \"{}\"; expected command_v and optionally t_s)",
            headers.iter().collect::<Vec<_>>().join(",")
        ))
    })?;
    if let Some(other) = headers.iter().find(|h| *h != "command_v" && *h != "t_s") {
        return Err(bad(format!("unknown column `{other}` (expected command_v and optionally t_s)")));
    }
    let time = column("t_s");
    let mut command_v = Vec::new();
    for (i, row) in reader.records().enumerate() {
        let line = i as u64 + 2;
        let at = |reason: String| ProgramError::CsvLine { path: path.to_path_buf(), line, reason };
        let row = row.map_err(|e| at(format!("{e}")))?;
        let number = |index: usize, name: &str| -> Result<f64, ProgramError> {
            let text = row.get(index).unwrap_or("");
            let v: f64 = text.parse().map_err(|_| at(format!("{name} = \"{text}\" is not a number")))?;
            if v.is_finite() { Ok(v) } else { Err(at(format!("{name} = {text} is not finite"))) }
        };
        command_v.push(number(command, "command_v")?);
        if let Some(ti) = time {
            let t_s = number(ti, "t_s")?;
            let expected = i as f64 * sample_period_s;
            if (t_s - expected).abs() > 0.01 * sample_period_s + 1e-12 * expected.abs() {
                return Err(at(format!(
                    "t_s = {t_s} but sample {i} is at {expected} s (one row per sample period of {sample_period_s} s)"
                )));
            }
        }
    }
    if command_v.is_empty() {
        return Err(bad("holds no samples".into()));
    }
    Ok(UserCommand { source: path.to_path_buf(), command_v })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_command_csv_is_read_and_checked_line_by_line() {
        let dir = std::env::temp_dir().join(format!("galfenol-ident-csv-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let write = |name: &str, text: &str| {
            let p = dir.join(name);
            std::fs::write(&p, text).unwrap();
            p
        };
        let good = read_command_csv(&write("good.csv", "t_s,command_v\n0,0.5\n0.0001,-1\n0.0002,2\n"), 1e-4).unwrap();
        assert_eq!(good.command_v, [0.5, -1.0, 2.0]);
        let only = read_command_csv(&write("only.csv", "command_v\n1\n2\n"), 1e-4).unwrap();
        assert_eq!(only.command_v, [1.0, 2.0]);
        let err = |name: &str, text: &str| read_command_csv(&write(name, text), 1e-4).unwrap_err().to_string();
        assert!(
            err("nan.csv", "command_v\n1\nNaN\n").ends_with("nan.csv, line 3: command_v = NaN is not finite"),
            "{}",
            err("nan.csv", "command_v\n1\nNaN\n")
        );
        assert!(err("col.csv", "voltage\n1\n").contains("no `command_v` column"));
        assert!(err("extra.csv", "command_v,current_a\n1,2\n").contains("unknown column `current_a`"));
        assert!(err("word.csv", "command_v\n1\nabc\n").contains("line 3: command_v = \"abc\" is not a number"));
        assert!(err("time.csv", "t_s,command_v\n0,1\n0.5,1\n").contains("line 3: t_s = 0.5"));
        assert!(err("empty.csv", "command_v\n").contains("holds no samples"));
        std::fs::remove_dir_all(&dir).ok();
    }
}
