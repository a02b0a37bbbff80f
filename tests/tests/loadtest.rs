//! `galfenol loadtest` from end to end, short: every profile runs, the table has a galfenold row
//! with the look-ahead on and one with it off and a cyclictest row per profile, loadtest.csv has
//! both errors and the I/O side's held and predicted ticks of each, the .hlog files and the PNG
//! exist, and no load process survives.

use galfenol_tests::{bin, csv_rows, repo_root};
use std::process::Command;

#[test]
fn loadtest_runs_every_profile_both_ways_and_cleans_up() {
    let _serial = galfenol_tests::realtime_lock();
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(bin("galfenol"))
        .current_dir(repo_root())
        .args(["loadtest", "--duration-s", "1", "--out", dir.path().to_str().unwrap()])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}\n{}", String::from_utf8_lossy(&out.stderr));
    let cells =
        |l: &str| -> Vec<String> { l.split('┆').map(|c| c.trim_matches(|c: char| c.is_whitespace() || c == '│').to_owned()).collect() };
    let summary = csv_rows(&dir.path().join("loadtest.csv"));
    for profile in ["idle", "cpu", "memio", "sched"] {
        for (who, look) in [("galfenold", "on"), ("galfenold", "off"), ("cyclictest", "—")] {
            assert!(
                text.lines().any(|l| { cells(l).get(..3) == Some(&[profile.to_owned(), who.to_owned(), look.to_owned()][..]) }),
                "no {profile}/{who}/{look} row: {text}"
            );
        }
        for name in ["galfenold-lookahead-on", "galfenold-lookahead-off", "cyclictest"] {
            let hlog = dir.path().join(format!("{profile}-{name}.hlog"));
            assert!(std::fs::metadata(&hlog).map(|m| m.len() > 100).unwrap_or(false), "{} missing", hlog.display());
        }
        // Both runs' true error, and the ticks the I/O side played a prediction or held over
        // (how many depends on the host's stalls: counts, whatever they are).
        for look in ["on", "off"] {
            let row = summary
                .iter()
                .find(|r| r["profile"] == profile && r["tool"] == "galfenold" && r["lookahead"] == look)
                .unwrap_or_else(|| panic!("no {profile} look-ahead {look} row in loadtest.csv: {summary:?}"));
            assert!(row["max_error_true_um"].parse::<f64>().is_ok_and(|v| v.is_finite() && v > 0.0), "{row:?}");
            let (predicted, held) = (row["io_predicted_ticks"].parse::<u64>(), row["io_held_ticks"].parse::<u64>());
            assert!(predicted.is_ok() && held.is_ok(), "{row:?}");
            if look == "off" {
                assert_eq!(predicted, Ok(0), "without the look-ahead nothing is predicted: {row:?}");
            }
        }
        // The pair side by side: the on and off errors of the rows above.
        let pair = text
            .lines()
            .map(cells)
            .find(|c| c.len() == 5 && c[0] == profile)
            .unwrap_or_else(|| panic!("no {profile} row in the look-ahead table: {text}"));
        for (i, look) in [(1, "on"), (2, "off")] {
            let row = summary.iter().find(|r| r["profile"] == profile && r["lookahead"] == look).unwrap();
            let csv_um: f64 = row["max_error_true_um"].parse().unwrap();
            assert_eq!(pair[i], format!("{csv_um:.4}"), "{profile} look-ahead {look}: {text}");
        }
    }
    assert!(std::fs::metadata(dir.path().join("loadtest.png")).map(|m| m.len() > 10_000).unwrap_or(false));
    // Killed load workers may linger as zombies until PID 1 reaps them; only live ones count.
    let live = || {
        let ps = Command::new("ps").args(["-eo", "stat=,comm="]).output().unwrap();
        String::from_utf8_lossy(&ps.stdout)
            .lines()
            .filter(|l| !l.trim_start().starts_with('Z') && (l.contains("hackbench") || l.contains("stress-ng")))
            .count()
    };
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(5);
    while live() > 0 && std::time::Instant::now() < deadline {
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    assert_eq!(live(), 0, "load processes left running");
}
