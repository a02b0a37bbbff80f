//! Every output on a full disk and in a read-only directory (issue 27): the recorder (CSV, .hlog,
//! MCAP), `runs.csv`, the parameter file, the experiment's and `identify`'s files. Each failure
//! names the file that was not written and the OS error, and what is left parses whole: every row,
//! line or record of it. The disks are real: a 256 KiB tmpfs filled up, and a read-only tmpfs (as
//! root, a `chmod 0555` directory is still writable). Processes where the behaviour is a
//! process's (recorder, daemon, `galfenol set`, `identify`), in-process for the libraries.
//! Lockstep runs without real-time set-up: the verdicts count rows, never time.

use galfenol_tests::disk::ScratchMount;
use galfenol_tests::{Proc, bin, config_variant_text, repo_file, start_daemon, start_plant_sim, unique_instance};
use galfenol_trace::durable::{AppendFile, write_atomically};
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::Duration;

const SMALL_DISK_BYTES: u64 = 256 * 1024;

fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// Every row of a CSV file, each with as many fields as the header; the file ends on a newline.
fn whole_csv_rows(path: &Path) -> Vec<csv::StringRecord> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(bytes.is_empty() || bytes.ends_with(b"\n"), "{} ends in part of a row", path.display());
    let mut r = csv::Reader::from_reader(bytes.as_slice());
    let width = r.headers().unwrap_or_else(|e| panic!("{}: header: {e}", path.display())).len();
    let rows: Vec<csv::StringRecord> =
        r.records().map(|rec| rec.unwrap_or_else(|e| panic!("{}: a row is not whole: {e}", path.display()))).collect();
    assert!(rows.iter().all(|row| row.len() == width));
    rows
}

/// Every line of a .hlog parses (comments, start and base times, intervals); returns the intervals.
fn whole_hlog_intervals(path: &Path) -> usize {
    use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};
    let bytes = std::fs::read(path).unwrap();
    assert!(bytes.ends_with(b"\n"), "{} ends in part of a line", path.display());
    IntervalLogIterator::new(&bytes)
        .map(|e| e.unwrap_or_else(|e| panic!("{}: a line does not parse: {e:?}", path.display())))
        .filter(|e| matches!(e, LogEntry::Interval(_)))
        .count()
}

/// Walk an MCAP file record by record (every one whole, the last ending at the file's end) and
/// count the messages inside its (uncompressed) chunks. Returns (messages, whether it is finished).
fn whole_mcap_records(path: &Path) -> (u64, bool) {
    const MAGIC: &[u8] = b"\x89MCAP0\r\n";
    let b = std::fs::read(path).unwrap();
    assert!(b.starts_with(MAGIC), "{}: no MCAP magic", path.display());
    let u64_at = |b: &[u8], i: usize| u64::from_le_bytes(b[i..i + 8].try_into().unwrap());
    type Each<'a> = Box<dyn FnMut(u8, &[u8]) + 'a>;
    let records = |b: &[u8], mut i: usize, end: usize, mut each: Each<'_>| {
        while i < end {
            assert!(i + 9 <= end, "{}: a record header is torn at {i}", path.display());
            let (op, len) = (b[i], u64_at(b, i + 1) as usize);
            assert!(i + 9 + len <= end, "{}: record 0x{op:02x} at {i} is torn ({len} bytes, {} left)", path.display(), end - i - 9);
            each(op, &b[i + 9..i + 9 + len]);
            i += 9 + len;
        }
    };
    let finished = b.len() >= 2 * MAGIC.len() && b.ends_with(MAGIC);
    let end = if finished { b.len() - MAGIC.len() } else { b.len() };
    let mut messages = 0u64;
    records(
        &b,
        MAGIC.len(),
        end,
        Box::new(|op, body| {
            if op == 0x06 {
                // Chunk: times (16), uncompressed size (8), crc (4), compression (4 + n), records (8 + n).
                let clen = u32::from_le_bytes(body[28..32].try_into().unwrap()) as usize;
                assert_eq!(clen, 0, "uncompressed chunks");
                let start = 32 + clen + 8;
                let inner = u64_at(body, 32 + clen) as usize;
                assert_eq!(start + inner, body.len(), "a chunk's records fill it");
                let mut inner_messages = 0;
                records(body, start, body.len(), Box::new(|op, _| inner_messages += u64::from(op == 0x05)));
                messages += inner_messages;
            }
        }),
    );
    (messages, finished)
}

/// No temporary file of an atomic write is left in `dir`.
fn assert_no_temporary(dir: &Path) {
    let left: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp-"))
        .collect();
    assert!(left.is_empty(), "temporary files left in {}: {left:?}", dir.display());
}

// --- the library: whole rows, atomic files ---------------------------------------------------

#[test]
fn an_append_file_on_a_full_disk_keeps_whole_rows_and_writes_none_twice_when_space_returns() {
    let disk = ScratchMount::tmpfs(SMALL_DISK_BYTES);
    let path = disk.path().join("rows.csv");
    let mut f = AppendFile::create(&path, "row").unwrap();
    f.stage_row(["n", "value", "label"]);
    let mut next = 0u64;
    let error = loop {
        for _ in 0..50 {
            f.stage_row([next.to_string(), "0.000123456789".into(), "x".repeat(40)]);
            next += 1;
        }
        if let Err(e) = f.commit() {
            break e.to_string();
        }
    };
    assert!(error.contains(&path.display().to_string()) && error.contains("No space left on device"), "{error}");
    assert!(error.contains("cut back to its last whole row"), "{error}");
    let kept = whole_csv_rows(&path).len();
    assert!(kept > 100);
    assert_eq!(std::fs::metadata(&path).unwrap().len(), f.committed_bytes());
    // Space comes back: the next row follows the last whole one; nothing is written twice.
    disk.resize(1 << 20);
    f.stage_row(["next", "1", "2"]);
    f.commit().unwrap();
    let rows = whole_csv_rows(&path);
    assert_eq!(rows.len(), kept + 1);
    let numbers: Vec<u64> = rows[..kept].iter().map(|r| r[0].parse().unwrap()).collect();
    assert_eq!(numbers, (0..kept as u64).collect::<Vec<_>>(), "consecutive rows, none twice");
    assert_eq!(&rows[kept][0], "next");
}

#[test]
fn an_atomic_write_on_a_full_disk_or_a_read_only_directory_leaves_the_old_file() {
    let disk = ScratchMount::tmpfs(SMALL_DISK_BYTES);
    let path = disk.path().join("summary.csv");
    write_atomically(&path, b"a,b\n1,2\n").unwrap();
    disk.fill_leaving(0);
    let e = write_atomically(&path, &vec![b'x'; 64 * 1024]).unwrap_err().to_string();
    assert!(e.contains("summary.csv") && e.contains("No space left on device") && e.contains("left as it was"), "{e}");
    assert_eq!(std::fs::read_to_string(&path).unwrap(), "a,b\n1,2\n");
    assert_no_temporary(disk.path());

    let ro = ScratchMount::read_only(|d| std::fs::write(d.join("model.toml"), "old = 1\n").unwrap());
    let path = ro.path().join("model.toml");
    let e = write_atomically(&path, b"new = 2\n").unwrap_err().to_string();
    assert!(e.contains("model.toml") && e.contains("Read-only file system"), "{e}");
    assert_eq!(std::fs::read_to_string(&path).unwrap(), "old = 1\n");
}

fn result(scenario: &str, ticks: usize) -> galfenol_experiment::RunResult {
    let trace = (0..ticks)
        .map(|k| galfenol_trace::TraceRow {
            t_s: k as f64 * 1e-4,
            signals: galfenol_trace::TickSignals {
                reference_m: (k as f64 * 1e-3).sin() * 1e-6,
                measured_m: 1.0 / 3.0 * 1e-6,
                command_v: 0.123456789,
                ..Default::default()
            },
            clamped: false,
        })
        .collect::<Vec<_>>();
    galfenol_experiment::RunResult {
        family: "lab".into(),
        scenario: scenario.into(),
        controller: galfenol_control::ControllerKind::HobDob,
        metrics: galfenol_trace::metrics(&trace, None, [0.0, 1.0]),
        trace,
        learning: None,
        stall: None,
    }
}

#[test]
fn experiment_outputs_on_a_full_disk_name_the_file_and_leave_only_whole_files() {
    use galfenol_experiment::output::{read_trace, write_all};
    let disk = ScratchMount::tmpfs(SMALL_DISK_BYTES);
    let dir = disk.path();
    // A first experiment fits: its summary is the old file a later failure must leave alone.
    write_all(dir, &[result("small", 100)]).unwrap();
    let old_summary = std::fs::read(dir.join("summary.csv")).unwrap();
    // The second's first trace fits, its second (about 1 MB) does not.
    let e = write_all(dir, &[result("1hz", 200), result("3hz", 10_000)]).unwrap_err().to_string();
    assert!(e.contains("lab-3hz-hobdob.csv") && e.contains("No space left on device"), "{e}");
    assert_no_temporary(dir);
    assert!(!dir.join("lab-3hz-hobdob.csv").exists(), "no part of the trace that failed");
    assert_eq!(read_trace(&dir.join("lab-1hz-hobdob.csv")).unwrap().len(), 200, "the trace that fitted is whole");
    assert_eq!(std::fs::read(dir.join("summary.csv")).unwrap(), old_summary, "the old summary is left as it was");
    whole_csv_rows(&dir.join("summary.csv"));

    let ro = ScratchMount::read_only(|_| {});
    let e = write_all(ro.path(), &[result("1hz", 10)]).unwrap_err().to_string();
    assert!(e.contains("lab-1hz-hobdob.csv") && e.contains("Read-only file system"), "{e}");
}

// --- the recorder ------------------------------------------------------------------------------

/// The lab daemon and simulator running 1hz once in lockstep on a fresh instance, with a recorder
/// writing `out` in `format`; returns the recorder's output once it exits.
fn record_a_run(out: &Path, format: &str) -> Output {
    let _serial = galfenol_tests::realtime_lock();
    let instance = unique_instance("durable-rec");
    let config = repo_file("config/default.toml");
    let recorder = Proc::spawn(
        "galfenol record",
        Command::new(bin("galfenol"))
            .args(["record", "--instance", &instance, "--out", out.to_str().unwrap(), "--wait-s", "20", "--format", format])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    );
    let sim = start_plant_sim(&config, &instance, &["--no-rt"]);
    let daemon = start_daemon(&config, &instance, &["--scenario", "1hz", "--mode", "lockstep", "--no-rt"]);
    let out = recorder.wait_with_output(Duration::from_secs(120));
    daemon.signal(libc::SIGTERM);
    daemon.wait(Duration::from_secs(60));
    sim.signal(libc::SIGTERM);
    sim.wait(Duration::from_secs(10));
    out
}

#[test]
fn the_recorder_on_a_full_disk_names_the_file_exits_1_and_leaves_whole_csv_rows_and_hlog_lines() {
    let disk = ScratchMount::tmpfs(SMALL_DISK_BYTES);
    let prefix = disk.path().join("rec");
    let out = record_a_run(&prefix, "csv");
    let t = text(&out);
    assert_eq!(out.status.code(), Some(1), "{t}");
    assert!(t.contains("No space left on device"), "{t}");
    assert!(
        t.contains(&prefix.with_extension("csv").display().to_string()) || t.contains(&prefix.with_extension("hlog").display().to_string()),
        "{t}"
    );
    assert!(t.contains("cut back to its last whole"), "{t}");
    let rows = whole_csv_rows(&prefix.with_extension("csv"));
    assert!(!rows.is_empty(), "some rows fitted");
    let ks: Vec<u64> = rows.iter().map(|r| r[1].parse().unwrap()).collect();
    assert!(ks.windows(2).all(|w| w[1] > w[0]), "no row twice");
    whole_hlog_intervals(&prefix.with_extension("hlog"));
    eprintln!("{} whole rows kept; the recorder said: {}", rows.len(), t.trim());
}

#[test]
fn the_recorder_on_a_full_disk_leaves_an_mcap_file_that_ends_on_a_whole_chunk() {
    // Room for one of the recorder's 1 MiB chunks, not two (a run writes about 3 MB).
    let disk = ScratchMount::tmpfs(1536 * 1024);
    let prefix = disk.path().join("rec");
    let out = record_a_run(&prefix, "mcap");
    let t = text(&out);
    let path = prefix.with_extension("mcap");
    assert_eq!(out.status.code(), Some(1), "{t}");
    assert!(t.contains(&path.display().to_string()) && t.contains("No space left on device"), "{t}");
    assert!(t.contains("ends on its last whole chunk"), "{t}");
    let (messages, finished) = whole_mcap_records(&path);
    assert!(!finished, "no summary after a lost chunk");
    assert!(messages > 0, "the chunks that fitted are there");
    eprintln!("{messages} messages in whole chunks; the recorder said: {}", t.trim());
}

#[test]
fn the_recorder_in_a_read_only_directory_names_the_file_and_exits_1() {
    let ro = ScratchMount::read_only(|_| {});
    for (format, ext) in [("csv", "csv"), ("mcap", "mcap")] {
        let prefix = ro.path().join("rec");
        let out = record_a_run(&prefix, format);
        let t = text(&out);
        assert_eq!(out.status.code(), Some(1), "{t}");
        assert!(t.contains(&prefix.with_extension(ext).display().to_string()) && t.contains("Read-only file system"), "{t}");
    }
    assert!(ro.files().is_empty());
}

// --- the daemon: runs.csv and the parameter file -------------------------------------------------

/// `galfenold` running 1hz once in lockstep with `--trace-dir dir`; its stdout and stderr.
fn daemon_run(config: &Path, instance: &str, dir: &Path) -> Output {
    let p = Proc::spawn(
        "galfenold",
        Command::new(bin("galfenold"))
            .args(["--config", config.to_str().unwrap(), "--instance", instance])
            .args(["--scenario", "1hz", "--mode", "lockstep", "--no-rt", "--trace-dir", dir.to_str().unwrap()])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    );
    p.wait_with_output(Duration::from_secs(120))
}

/// A family name that is user text of every kind CSV must quote (a comma, quotes, a newline) and
/// longer than a page, so that every row of `runs.csv` needs a new page of the disk (a full
/// tmpfs still takes a short row into the last page of the file). Its trace files' names are too
/// long: the daemon logs that and runs without them.
fn long_family() -> String {
    format!("lab, \"quoted\"\n{}", "x".repeat(4200))
}

#[test]
fn runs_csv_is_appended_across_restarts_and_a_full_disk_loses_one_row_never_a_part() {
    let _serial = galfenol_tests::realtime_lock();
    let disk = ScratchMount::tmpfs(1 << 20);
    let scratch = tempfile::tempdir().unwrap();
    let config = scratch.path().join("galfenol.toml");
    let family = long_family();
    let toml_family = family.replace('"', "\\\"").replace('\n', "\\n");
    std::fs::write(&config, config_variant_text("config/default.toml", &[("family = \"lab\"", &format!("family = \"{toml_family}\""))]))
        .unwrap();
    let instance = unique_instance("durable-runs");
    let sim = start_plant_sim(&config, &instance, &["--no-rt"]);
    let runs = disk.path().join("runs.csv");
    for n in 1..=2 {
        let o = daemon_run(&config, &instance, disk.path());
        assert!(o.status.success(), "{}", text(&o));
        assert_eq!(whole_csv_rows(&runs).len(), n, "a restart appends");
    }
    // The disk fills: the run's row is not written, and the daemon says so in the run report.
    disk.fill_leaving(0);
    let o = daemon_run(&config, &instance, disk.path());
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(t.contains("RUNS.CSV ROW NOT WRITTEN") && t.contains(&runs.display().to_string()), "{t}");
    assert!(t.contains("No space left on device") && t.contains("cut back to its last whole row"), "{t}");
    assert_eq!(whole_csv_rows(&runs).len(), 2, "the file ends on its last whole row");
    // Space comes back: the next row follows, nothing of the lost one.
    disk.unfill();
    let o = daemon_run(&config, &instance, disk.path());
    assert!(o.status.success(), "{}", text(&o));
    let rows = whole_csv_rows(&runs);
    assert_eq!(rows.len(), 3);
    assert!(rows.iter().all(|r| r[0] == *family && &r[1] == "1hz"), "the family is one field of each row");
    sim.signal(libc::SIGTERM);
    assert!(sim.wait(Duration::from_secs(10)).success());
}

#[test]
fn runs_csv_with_other_columns_is_moved_aside_not_mixed() {
    let _serial = galfenol_tests::realtime_lock();
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("runs.csv"), "family,scenario\nlab,1hz\n").unwrap();
    let config = repo_file("config/default.toml");
    let instance = unique_instance("durable-rotate");
    let sim = start_plant_sim(&config, &instance, &["--no-rt"]);
    let o = daemon_run(&config, &instance, dir.path());
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(t.contains("runs.csv had other columns") && t.contains("moved to"), "{t}");
    let moved: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("runs.") && n != "runs.csv")
        .collect();
    assert_eq!(moved.len(), 1, "{moved:?}");
    assert_eq!(std::fs::read_to_string(dir.path().join(&moved[0])).unwrap(), "family,scenario\nlab,1hz\n");
    assert_eq!(whole_csv_rows(&dir.path().join("runs.csv")).len(), 1);
    sim.signal(libc::SIGTERM);
    assert!(sim.wait(Duration::from_secs(10)).success());
}

#[test]
fn the_daemon_refuses_a_read_only_trace_directory_or_parameter_file_directory_at_start() {
    let config_text = config_variant_text("config/default.toml", &[("[daemon]\n", "[daemon]\nparameter_file = \"params.toml\"\n")]);
    let ro = ScratchMount::read_only(|d| std::fs::write(d.join("galfenol.toml"), &config_text).unwrap());
    let instance = unique_instance("durable-ro");
    // The parameter file's directory.
    let o = Command::new(bin("galfenold"))
        .args(["--config", ro.path().join("galfenol.toml").to_str().unwrap(), "--instance", &instance, "--mode", "lockstep", "--no-rt"])
        .output()
        .unwrap();
    let t = text(&o);
    assert_eq!(o.status.code(), Some(2), "{t}");
    assert!(t.contains("daemon.parameter_file") && t.contains("params.toml") && t.contains("Read-only file system"), "{t}");
    // The trace directory (runs.csv).
    let o = Command::new(bin("galfenold"))
        .args(["--config", repo_file("config/default.toml").to_str().unwrap(), "--instance", &instance])
        .args(["--mode", "lockstep", "--no-rt", "--trace-dir", ro.path().to_str().unwrap()])
        .output()
        .unwrap();
    let t = text(&o);
    assert_eq!(o.status.code(), Some(2), "{t}");
    assert!(t.contains("--trace-dir") && t.contains("runs.csv") && t.contains("Read-only file system"), "{t}");
    assert_eq!(ro.files(), ["galfenol.toml"]);
}

fn galfenol(instance: &str, args: &[&str]) -> Output {
    Command::new(bin("galfenol")).args(args).args(["--instance", instance]).output().unwrap()
}

#[test]
fn a_set_the_daemon_cannot_save_says_applied_not_persisted_exits_3_and_keeps_the_old_file() {
    let _serial = galfenol_tests::realtime_lock();
    let disk = ScratchMount::tmpfs(SMALL_DISK_BYTES);
    let config = disk.path().join("galfenol.toml");
    std::fs::write(&config, config_variant_text("config/default.toml", &[("[daemon]\n", "[daemon]\nparameter_file = \"params.toml\"\n")]))
        .unwrap();
    let params = disk.path().join("params.toml");
    let instance = unique_instance("durable-params");
    let sim = start_plant_sim(&config, &instance, &["--no-rt"]);
    let daemon = start_daemon(&config, &instance, &["--scenario", "1hz", "--mode", "lockstep", "--no-rt", "--forever"]);
    let mut o = galfenol(&instance, &["params"]);
    for _ in 0..200 {
        if o.status.success() {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
        o = galfenol(&instance, &["params"]);
    }
    assert!(o.status.success(), "the tuning service did not come up: {}", text(&o));
    let o = galfenol(&instance, &["set", "controller.dob.bandwidth_hz=450"]);
    assert!(o.status.success(), "{}", text(&o));
    let saved = std::fs::read_to_string(&params).unwrap();
    assert!(saved.starts_with("# galfenol parameter set, written by galfenold; generation 1"), "{saved}");
    // The disk fills: the next set is applied, not saved, and says so with its own exit status.
    disk.fill_leaving(0);
    let o = galfenol(&instance, &["set", "controller.dob.bandwidth_hz=500"]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(3), "{t}");
    assert!(t.contains("applied, not persisted:") && t.contains(&params.display().to_string()), "{t}");
    assert!(t.contains("No space left on device") && t.contains("will NOT survive a restart"), "{t}");
    let shown = text(&galfenol(&instance, &["params"]));
    assert!(shown.contains("bandwidth_hz = 500"), "the set is live: {shown}");
    // The file on disk is the previous set, whole, and loads.
    assert_eq!(std::fs::read_to_string(&params).unwrap(), saved);
    let base = std::fs::read_to_string(&config).unwrap();
    let live = galfenol_settings::live::LiveConfig::new(base.clone(), galfenol_settings::parse(&config, &base).unwrap());
    assert!(live.apply(&params, &saved).is_ok(), "the kept file loads");
    assert_no_temporary(disk.path());
    daemon.signal(libc::SIGTERM);
    assert!(daemon.wait(Duration::from_secs(30)).success());
    sim.signal(libc::SIGTERM);
    assert!(sim.wait(Duration::from_secs(10)).success());
}

// --- identify ---------------------------------------------------------------------------------

fn identify(config: &Path, out: &Path) -> Output {
    let _serial = galfenol_tests::realtime_lock();
    Command::new(bin("galfenol"))
        .args(["identify", "--config", config.to_str().unwrap(), "--seed", "5", "--threads", "2", "--out", out.to_str().unwrap()])
        .output()
        .unwrap()
}

#[test]
fn identify_on_a_full_disk_keeps_a_whole_model_toml_and_escapes_the_command_line_in_it() {
    // The configuration sits in a directory whose name holds a newline and a TOML table: the
    // command line and the path go into model.toml's comments, where they must stay comments.
    let scratch = tempfile::tempdir().unwrap();
    let cfg_dir = scratch.path().join("cfg\n[model]\nx = 1");
    std::fs::create_dir(&cfg_dir).unwrap();
    let config = cfg_dir.join("default.toml");
    std::fs::copy(repo_file("config/default.toml"), &config).unwrap();
    let disk = ScratchMount::tmpfs(SMALL_DISK_BYTES);
    let o = identify(&config, disk.path());
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(t.contains("identify-record.csv") && t.contains("No space left on device"), "{t}");
    assert_no_temporary(disk.path());
    let model = std::fs::read_to_string(disk.path().join("model.toml")).unwrap();
    let parsed: toml::Table = model.parse().unwrap_or_else(|e| panic!("model.toml does not parse: {e}\n{model}"));
    let model_table = parsed["model"].as_table().unwrap();
    assert!(!model_table.contains_key("x"), "injected: {model}");
    assert!(model.contains("cfg\\n[model]\\nx = 1"), "the path is shown, escaped: {model}");
    assert!(!model.lines().any(|l| l.starts_with("x = ")), "{model}");
    assert!(!disk.path().join("identify-record.csv").exists(), "no part of the record");
}

#[test]
fn identify_in_a_read_only_directory_names_model_toml_and_exits_1() {
    let ro = ScratchMount::read_only(|_| {});
    let o = identify(&repo_file("config/default.toml"), ro.path());
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(t.contains("model.toml") && t.contains("Read-only file system"), "{t}");
    assert!(ro.files().is_empty());
}
