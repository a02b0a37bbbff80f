//! The chaos soak's results: one result per injected fault, the table per kind (injected,
//! survived, time to safe state p50/p99/max against its bound, data lost) and the files
//! `chaos.csv` (one row per fault) and `chaos-summary.csv` (one row).
//!
//! Pure apart from writing the two files; a row type has one list of (column, value) pairs.

use super::schedule::{Kind, SampleFault};
use anyhow::Context;
use comfy_table::{Table, presets::UTF8_FULL_CONDENSED};
use std::path::Path;

/// A fault of the daemon seen in a fault's window.
#[derive(Debug, Clone, PartialEq)]
pub struct DaemonFault {
    /// The tick it began on.
    pub begin: u64,
    pub cause: String,
    /// Release periods from the cause's first tick to the safe state (None: not seen).
    pub periods_to_safe: Option<u64>,
    /// The daemon log's explanation (`explained=…`), if it logged one.
    pub explained: Option<String>,
}

/// What one injected fault did.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultResult {
    pub index: usize,
    pub kind: Kind,
    pub detail: String,
    /// False when it could not be injected (the reason is in `notes`).
    pub injected: bool,
    /// Its window of ticks (release indices), inclusive.
    pub from: u64,
    pub to: u64,
    pub faults: Vec<DaemonFault>,
    /// Ticks of the window with no record anywhere (dropped by the daemon, or missing unannounced).
    pub data_lost_ticks: u64,
    /// Why it was not survived (empty: survived).
    pub failures: Vec<String>,
    pub notes: Vec<String>,
}

impl FaultResult {
    pub fn survived(&self) -> bool {
        self.injected && self.failures.is_empty()
    }

    fn fields(&self, period_s: f64) -> [(&'static str, String); 11] {
        let ttss = self.faults.iter().filter_map(|f| f.periods_to_safe).max();
        [
            ("index", self.index.to_string()),
            ("kind", self.kind.name()),
            ("detail", self.detail.clone()),
            ("injected", self.injected.to_string()),
            ("survived", self.survived().to_string()),
            ("first_tick", self.from.to_string()),
            ("last_tick", self.to.to_string()),
            ("daemon_faults", self.faults.len().to_string()),
            ("max_time_to_safe_state_ms", ttss.map_or(String::new(), |p| format!("{:.1}", p as f64 * period_s * 1e3))),
            ("data_lost_ticks", self.data_lost_ticks.to_string()),
            (
                "failures_and_notes",
                self.failures.iter().map(|f| format!("FAIL: {f}")).chain(self.notes.iter().cloned()).collect::<Vec<_>>().join("; "),
            ),
        ]
    }
}

/// Whole-run figures.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Summary {
    pub seed: u64,
    pub elapsed_s: f64,
    /// The daemon was alive after every fault and exited 0 when stopped.
    pub daemon_alive: bool,
    pub daemon_exit: String,
    pub rss_anon_start_kib: u64,
    pub rss_anon_end_kib: u64,
    pub rss_anon_peak_kib: u64,
    pub rss_anon_budget_kib: u64,
    /// Ticks the daemon ran, records this client saw, and the gaps by who announced them.
    pub ticks: u64,
    pub records_seen: u64,
    pub skipped_ticks: u64,
    pub dropped_ticks: u64,
    pub client_lost_ticks: u64,
    pub unannounced_ticks: u64,
    /// Faults outside every injected fault's window (host stalls), and how many the log left
    /// unexplained.
    pub host_stall_faults: u64,
    pub host_stall_unexplained: u64,
    /// Checks of the whole run that failed (counters against the trace, the log against the faults).
    pub failures: Vec<String>,
}

impl Summary {
    fn fields(&self, results: &[FaultResult]) -> [(&'static str, String); 18] {
        [
            ("seed", self.seed.to_string()),
            ("elapsed_s", format!("{:.1}", self.elapsed_s)),
            ("faults_injected", results.iter().filter(|r| r.injected).count().to_string()),
            ("faults_survived", results.iter().filter(|r| r.survived()).count().to_string()),
            ("daemon_alive", self.daemon_alive.to_string()),
            ("daemon_exit", self.daemon_exit.clone()),
            ("rss_anon_start_kib", self.rss_anon_start_kib.to_string()),
            ("rss_anon_end_kib", self.rss_anon_end_kib.to_string()),
            ("rss_anon_peak_kib", self.rss_anon_peak_kib.to_string()),
            ("rss_anon_budget_kib", self.rss_anon_budget_kib.to_string()),
            ("ticks", self.ticks.to_string()),
            ("records_seen", self.records_seen.to_string()),
            ("skipped_ticks", self.skipped_ticks.to_string()),
            ("dropped_ticks", self.dropped_ticks.to_string()),
            ("client_lost_ticks", self.client_lost_ticks.to_string()),
            ("unannounced_ticks", self.unannounced_ticks.to_string()),
            ("host_stall_faults", format!("{} ({} unexplained)", self.host_stall_faults, self.host_stall_unexplained)),
            ("failures", self.failures.join("; ")),
        ]
    }

    /// Everything held: every fault survived, the daemon alive, no unannounced gap, memory
    /// within its budget, the whole-run checks passed.
    pub fn passed(&self, results: &[FaultResult]) -> bool {
        self.daemon_alive
            && self.failures.is_empty()
            && self.unannounced_ticks == 0
            && self.host_stall_unexplained == 0
            && results.iter().all(|r| r.survived() || !r.injected && r.kind == Kind::FullDisk)
            && self.rss_anon_end_kib <= self.rss_anon_start_kib + self.rss_anon_budget_kib
    }
}

/// The value at quantile `q` of `sorted` (nearest rank).
fn quantile(sorted: &[u64], q: f64) -> Option<u64> {
    if sorted.is_empty() {
        return None;
    }
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    Some(sorted[rank - 1])
}

/// The configured bound of a kind, in release periods (None: it must not fault at all).
pub fn bound_periods(kind: Kind, max_misses: u32, max_bad: u32) -> Option<u32> {
    match kind {
        Kind::IoKill | Kind::IoStop | Kind::BadSamples(SampleFault::Drop) => Some(max_misses),
        Kind::BadSamples(s) if s.rejected() => Some(max_bad),
        _ => None,
    }
}

/// The table per kind, in [`Kind::all`]'s order.
pub fn table(results: &[FaultResult], period_s: f64, max_misses: u32, max_bad: u32) -> Table {
    let mut t = Table::new();
    t.load_preset(UTF8_FULL_CONDENSED);
    t.set_header([
        "fault",
        "injected",
        "survived",
        "daemon faults",
        "safe state p50 ms",
        "p99 ms",
        "max ms",
        "bound ms",
        "data lost (ticks)",
    ]);
    let ms = |p: Option<u64>| p.map_or("—".to_owned(), |p| format!("{:.1}", p as f64 * period_s * 1e3));
    for kind in Kind::all() {
        let of: Vec<&FaultResult> = results.iter().filter(|r| r.kind == kind).collect();
        if of.is_empty() {
            continue;
        }
        let mut periods: Vec<u64> = of.iter().flat_map(|r| r.faults.iter().filter_map(|f| f.periods_to_safe)).collect();
        periods.sort_unstable();
        t.add_row([
            kind.name(),
            of.iter().filter(|r| r.injected).count().to_string(),
            of.iter().filter(|r| r.survived()).count().to_string(),
            of.iter().map(|r| r.faults.len()).sum::<usize>().to_string(),
            ms(quantile(&periods, 0.5)),
            ms(quantile(&periods, 0.99)),
            ms(periods.last().copied()),
            bound_periods(kind, max_misses, max_bad).map_or("no fault".to_owned(), |b| ms(Some(u64::from(b)))),
            of.iter().map(|r| r.data_lost_ticks).sum::<u64>().to_string(),
        ]);
    }
    t
}

/// Write `chaos.csv` (one row per fault) and `chaos-summary.csv` into `dir`.
pub fn write_files(dir: &Path, results: &[FaultResult], summary: &Summary, period_s: f64) -> anyhow::Result<()> {
    let path = dir.join("chaos.csv");
    let mut w = csv::Writer::from_path(&path).with_context(|| format!("creating {}", path.display()))?;
    if let Some(first) = results.first() {
        w.write_record(first.fields(period_s).map(|(c, _)| c)).with_context(|| format!("writing {}", path.display()))?;
    }
    for r in results {
        w.write_record(r.fields(period_s).map(|(_, v)| v)).with_context(|| format!("writing {}", path.display()))?;
    }
    w.flush().with_context(|| format!("writing {}", path.display()))?;
    let path = dir.join("chaos-summary.csv");
    let mut w = csv::Writer::from_path(&path).with_context(|| format!("creating {}", path.display()))?;
    let fields = summary.fields(results);
    w.write_record(fields.iter().map(|(c, _)| *c)).with_context(|| format!("writing {}", path.display()))?;
    w.write_record(fields.iter().map(|(_, v)| v.as_str())).with_context(|| format!("writing {}", path.display()))?;
    w.flush().with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(kind: Kind, periods: &[u64], failures: &[&str]) -> FaultResult {
        FaultResult {
            index: 0,
            kind,
            detail: "d".into(),
            injected: true,
            from: 10,
            to: 20,
            faults: periods
                .iter()
                .map(|&p| DaemonFault { begin: 15, cause: "I/O process lost".into(), periods_to_safe: Some(p), explained: None })
                .collect(),
            data_lost_ticks: 2,
            failures: failures.iter().map(|s| s.to_string()).collect(),
            notes: vec![],
        }
    }

    #[test]
    fn quantiles_take_the_nearest_rank() {
        let v: Vec<u64> = (1..=100).collect();
        assert_eq!((quantile(&v, 0.5), quantile(&v, 0.99), quantile(&v, 1.0)), (Some(50), Some(99), Some(100)));
        assert_eq!(quantile(&[7], 0.99), Some(7));
        assert_eq!(quantile(&[], 0.5), None);
    }

    #[test]
    fn the_table_counts_per_kind_and_shows_times_in_ms_against_the_bound() {
        let results = [result(Kind::IoKill, &[12, 20], &[]), result(Kind::IoKill, &[3], &["no fault"]), result(Kind::CpuHog, &[], &[])];
        let text = table(&results, 1e-4, 20, 10).to_string();
        let line = text.lines().find(|l| l.contains("I/O process killed")).unwrap();
        let cells: Vec<&str> = line.split(['│', '┆']).map(str::trim).filter(|c| !c.is_empty()).collect();
        assert_eq!(cells, ["I/O process killed", "2", "1", "3", "1.2", "2.0", "2.0", "2.0", "4"], "{text}");
        let hog = text.lines().find(|l| l.contains("CPU hogs")).unwrap();
        assert!(hog.contains("no fault") && hog.contains('—'), "{hog}");
        assert!(!text.contains("tuning flood"), "kinds not in the results are left out");
    }

    #[test]
    fn the_files_have_one_row_per_fault_and_a_summary_that_says_what_failed() {
        let dir = tempfile::tempdir().unwrap();
        let results = [result(Kind::IoStop, &[20], &[]), result(Kind::ParamSets, &[], &["refused a valid set"])];
        let summary = Summary { seed: 3, daemon_alive: true, rss_anon_budget_kib: 1024, ..Summary::default() };
        write_files(dir.path(), &results, &summary, 1e-4).unwrap();
        let rows = csv::Reader::from_path(dir.path().join("chaos.csv")).unwrap().records().count();
        assert_eq!(rows, 2);
        let text = std::fs::read_to_string(dir.path().join("chaos.csv")).unwrap();
        assert!(text.contains("FAIL: refused a valid set") && text.contains(",2.0,"), "{text}");
        let s = std::fs::read_to_string(dir.path().join("chaos-summary.csv")).unwrap();
        assert!(s.starts_with("seed,elapsed_s,faults_injected,faults_survived,") && s.contains("\n3,0.0,2,1,true"), "{s}");
        assert!(!summary.passed(&results));
        assert!(summary.passed(&results[..1]));
        let grown = Summary { rss_anon_start_kib: 100, rss_anon_end_kib: 2000, ..summary };
        assert!(!grown.passed(&results[..1]), "memory beyond its budget fails");
    }
}
