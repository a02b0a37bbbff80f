//! The load test's report: one row per profile, tool and look-ahead (`loadtest.csv`, units in
//! every column name) and the `.hlog` files. Writes files only; measures nothing.

use anyhow::Context;
use hdrhistogram::Histogram;
use hdrhistogram::serialization::V2DeflateSerializer;
use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// One row of the table and of `loadtest.csv`.
pub(super) struct Row {
    pub(super) profile: String,
    pub(super) who: &'static str,
    /// The daemon's `[controller.lookahead] enabled` (None: not the daemon's row).
    pub(super) lookahead: Option<bool>,
    /// Wake lateness, ns.
    pub(super) lateness: Histogram<u64>,
    pub(super) overruns: Option<u64>,
    pub(super) late_samples: Option<u64>,
    /// max |x_d − y_meas| over the error window, µm.
    pub(super) max_error_um: Option<f64>,
    /// max |x_d − y_true| over the error window, µm (None: the trace has no true position).
    pub(super) max_error_true_um: Option<f64>,
    /// Ticks the I/O side played a predicted command / held the last one over, every run
    /// (the daemon's `runs.csv`).
    pub(super) io_predicted_ticks: Option<u64>,
    pub(super) io_held_ticks: Option<u64>,
    /// The daemon's trace the errors come from.
    pub(super) trace: Option<PathBuf>,
}

impl Row {
    /// The row of `loadtest.csv`: one list of (column, value) pairs, so header and values cannot
    /// drift apart.
    pub(super) fn summary_fields(&self) -> [(&'static str, String); 15] {
        let opt = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
        let count = |v: Option<u64>| v.map_or(String::new(), |v| v.to_string());
        let q = |p: f64| self.lateness.value_at_quantile(p).to_string();
        [
            ("profile", self.profile.clone()),
            ("tool", self.who.to_owned()),
            ("lookahead", self.lookahead.map_or(String::new(), |on| if on { "on" } else { "off" }.to_owned())),
            ("wake_lateness_p50_ns", q(0.5)),
            ("wake_lateness_p99_ns", q(0.99)),
            ("wake_lateness_p999_ns", q(0.999)),
            ("wake_lateness_p9999_ns", q(0.9999)),
            ("wake_lateness_max_ns", self.lateness.max().to_string()),
            ("overruns", count(self.overruns)),
            ("late_samples", count(self.late_samples)),
            ("io_predicted_ticks", count(self.io_predicted_ticks)),
            ("io_held_ticks", count(self.io_held_ticks)),
            ("max_error_um", opt(self.max_error_um)),
            ("max_error_true_um", opt(self.max_error_true_um)),
            ("trace_file", self.trace.as_ref().map_or(String::new(), |p| p.display().to_string())),
        ]
    }
}

/// Per profile that ran the daemon both ways: the true max error with the look-ahead on and off,
/// and the ticks the I/O side played a prediction / held the last command over (None: no profile
/// ran both).
pub(super) fn lookahead_table(rows: &[Row]) -> Option<comfy_table::Table> {
    use comfy_table::{Cell, CellAlignment, Table, presets::UTF8_FULL_CONDENSED};
    let daemon = |profile: &str, on: bool| rows.iter().find(|r| r.profile == profile && r.lookahead == Some(on));
    let mut t = Table::new();
    t.load_preset(UTF8_FULL_CONDENSED);
    t.set_header(["profile", "look-ahead on", "off", "on: predicted / held ticks", "off: held ticks"]);
    let mut profiles: Vec<&str> = Vec::new();
    for r in rows {
        if !profiles.contains(&r.profile.as_str()) {
            profiles.push(&r.profile);
        }
    }
    let um = |r: &Row| r.max_error_true_um.map_or("—".into(), |v| format!("{v:.4}"));
    let count = |v: Option<u64>| v.map_or("—".into(), |v| v.to_string());
    let mut any = false;
    for p in profiles {
        let (Some(on), Some(off)) = (daemon(p, true), daemon(p, false)) else { continue };
        any = true;
        t.add_row([
            Cell::new(p),
            Cell::new(um(on)).set_alignment(CellAlignment::Right),
            Cell::new(um(off)).set_alignment(CellAlignment::Right),
            Cell::new(format!("{} / {}", count(on.io_predicted_ticks), count(on.io_held_ticks))).set_alignment(CellAlignment::Right),
            Cell::new(count(off.io_held_ticks)).set_alignment(CellAlignment::Right),
        ]);
    }
    any.then_some(t)
}

/// Write `loadtest.csv`, one line per row of the table.
pub(super) fn write_summary(path: &Path, rows: &[Row]) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_path(path).with_context(|| format!("creating {}", path.display()))?;
    let Some(first) = rows.first() else { return Ok(()) };
    w.write_record(first.summary_fields().map(|(column, _)| column)).with_context(|| format!("writing {}", path.display()))?;
    for r in rows {
        w.write_record(r.summary_fields().map(|(_, value)| value)).with_context(|| format!("writing {}", path.display()))?;
    }
    w.flush().with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

pub(super) fn write_hlog(path: &Path, tag: &str, h: &Histogram<u64>, seconds: u64) -> anyhow::Result<()> {
    let mut file = std::io::BufWriter::new(std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?);
    let mut ser = V2DeflateSerializer::new();
    let mut log = IntervalLogWriterBuilder::new().with_start_time(std::time::SystemTime::now()).begin_log_with(&mut file, &mut ser)?;
    log.write_histogram(h, Duration::ZERO, Duration::from_secs(seconds), Tag::new(tag))
        .map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))?;
    drop(log);
    std::io::Write::flush(&mut file)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn daemon_row(profile: &str, lookahead: bool, true_um: f64, predicted: u64, held: u64) -> Row {
        Row {
            profile: profile.into(),
            who: "galfenold",
            lookahead: Some(lookahead),
            lateness: crate::telemetry::empty_histogram(),
            overruns: Some(0),
            late_samples: Some(0),
            io_predicted_ticks: Some(predicted),
            io_held_ticks: Some(held),
            max_error_um: Some(true_um + 0.001),
            max_error_true_um: Some(true_um),
            trace: None,
        }
    }

    #[test]
    fn the_lookahead_table_pairs_each_profiles_two_runs() {
        let cyclictest = |profile: &str| Row {
            who: "cyclictest",
            lookahead: None,
            io_predicted_ticks: None,
            io_held_ticks: None,
            ..daemon_row(profile, false, 0.0, 0, 0)
        };
        let rows = [
            daemon_row("cpu", true, 0.0031, 29, 1),
            daemon_row("cpu", false, 0.2781, 0, 30),
            cyclictest("cpu"),
            // One run only: no pair, no row.
            daemon_row("idle", true, 0.0026, 0, 0),
            cyclictest("idle"),
        ];
        let text = lookahead_table(&rows).unwrap().to_string();
        let lines: Vec<&str> = text.lines().filter(|l| l.contains("cpu") || l.contains("idle")).collect();
        assert_eq!(lines.len(), 1, "{text}");
        let cells: Vec<&str> = lines[0].split('┆').map(|c| c.trim_matches(|c: char| c.is_whitespace() || c == '│')).collect();
        assert_eq!(cells, ["cpu", "0.0031", "0.2781", "29 / 1", "30"], "{text}");
        assert!(lookahead_table(&rows[3..]).is_none(), "no profile ran both");
    }

    #[test]
    fn summary_columns_carry_units_and_match_the_values() {
        let mut h = crate::telemetry::empty_histogram();
        for v in [10_000u64, 20_000, 30_000] {
            h.record(v).unwrap();
        }
        let rows = [
            Row {
                profile: "cpu".into(),
                who: "galfenold",
                lookahead: Some(true),
                lateness: h.clone(),
                overruns: Some(3),
                late_samples: Some(1),
                io_predicted_ticks: Some(29),
                io_held_ticks: Some(1),
                max_error_um: Some(0.0086),
                max_error_true_um: Some(0.0031),
                trace: Some(PathBuf::from("out/cpu-trace/lab-1hz-hobdob.csv")),
            },
            Row {
                profile: "cpu".into(),
                who: "cyclictest",
                lookahead: None,
                lateness: h,
                overruns: None,
                late_samples: None,
                io_predicted_ticks: None,
                io_held_ticks: None,
                max_error_um: None,
                max_error_true_um: None,
                trace: None,
            },
        ];
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("loadtest.csv");
        write_summary(&path, &rows).unwrap();
        let mut r = csv::Reader::from_path(&path).unwrap();
        let header: Vec<String> = r.headers().unwrap().iter().map(str::to_owned).collect();
        let lines: Vec<csv::StringRecord> = r.records().map(Result::unwrap).collect();
        let get = |line: usize, name: &str| lines[line][header.iter().position(|h| h == name).unwrap()].to_owned();
        assert_eq!(lines.len(), 2);
        assert_eq!(get(0, "max_error_um"), "0.0086");
        assert_eq!(get(0, "max_error_true_um"), "0.0031");
        assert_eq!(get(0, "overruns"), "3");
        assert_eq!((get(0, "lookahead"), get(0, "io_predicted_ticks"), get(0, "io_held_ticks")), ("on".into(), "29".into(), "1".into()));
        assert_eq!((get(1, "lookahead"), get(1, "io_held_ticks")), (String::new(), String::new()));
        assert_eq!(get(0, "trace_file"), "out/cpu-trace/lab-1hz-hobdob.csv");
        assert_eq!(get(1, "max_error_um"), "");
        assert!(get(0, "wake_lateness_max_ns").parse::<u64>().unwrap().abs_diff(30_000) < 30, "{}", get(0, "wake_lateness_max_ns"));
        for name in &header[3..] {
            assert!(
                ["_ns", "_um", "_ticks", "overruns", "late_samples", "_file"].iter().any(|u| name.ends_with(u)),
                "{name} carries no unit"
            );
        }
    }
}
