//! `galfenol loadtest` from end to end, short: every profile runs, the table has a galfenold and a
//! cyclictest row per profile, the .hlog files and the PNG exist, and no load process survives.

use galfenol_tests::{bin, repo_root};
use std::process::Command;

#[test]
fn loadtest_runs_every_profile_and_cleans_up() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(bin("galfenol"))
        .current_dir(repo_root())
        .args(["loadtest", "--duration-s", "1", "--out", dir.path().to_str().unwrap()])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}\n{}", String::from_utf8_lossy(&out.stderr));
    for profile in ["idle", "cpu", "memio", "sched"] {
        for who in ["galfenold", "cyclictest"] {
            assert!(text.lines().any(|l| l.contains(profile) && l.contains(who)), "no {profile}/{who} row: {text}");
            let hlog = dir.path().join(format!("{profile}-{who}.hlog"));
            assert!(std::fs::metadata(&hlog).map(|m| m.len() > 100).unwrap_or(false), "{} missing", hlog.display());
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
