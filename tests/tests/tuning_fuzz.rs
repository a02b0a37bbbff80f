//! Property test of a running daemon's tuning service (issue 27, item 2): random requests through
//! the bus, as any process of the deployment could send them. Live keys with random values
//! (sizes up to 10^12 among them: `controller.probe.periods`, the excitation's periods, the
//! learning's), keys that are not live, unknown keys, garbage bytes, texts longer than the field,
//! lengths that lie, bad UTF-8, unknown operations and protocol versions.
//!
//! The daemon runs with 3 GiB of address space (`RLIMIT_AS`, as a systemd `MemoryMax` or a small
//! lab PC would give it), so that an unbounded allocation aborts it instead of swapping. It must
//! never exit, every request must get a reply, and its private memory (RssAnon) must stay within
//! the budget below. A request that kills it is named in the failure, byte for byte.
//!
//! Seeded (`GALFENOL_FUZZ_SEED`, default 27); `PROPTEST_CASES` requests (default 300). Requests
//! are sent one at a time, at most 40 a second: below the daemon's per-client budget (50 a
//! second), so that each reaches validation rather than the rate limit's refusal.

use galfenol_bus::params::{PARAM_TEXT_BYTES, ParamOp};
use galfenol_tests::{Proc, RawParamRequest, TuneClient, bin, proc_status_kib, repo_file, start_plant_sim, unique_instance};
use proptest::prelude::*;
use proptest::strategy::ValueTree;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use std::process::{Command, Stdio};
use std::time::Duration;

/// The daemon's address space: enough for its locked buffers and iceoryx2's mappings, far less
/// than an unbounded allocation asks for.
const ADDRESS_SPACE_BYTES: u64 = 3 << 30;

/// RssAnon may grow this much over the second pass of the same requests, KiB (the chaos soak's
/// budget).
const RSS_ANON_GROWTH_KIB: u64 = 1024;

/// And this much over the first pass, KiB: the allocator's high-water mark after validations that
/// build blocks of every size below the 128 KiB mmap threshold, and the history of the accepted
/// sets (measured +1.5 MiB after 300 requests of seed 27).
const FIRST_PASS_GROWTH_KIB: u64 = 4096;

/// Size-like keys (periods, program lengths) that are not in the shipped file.
const SIZE_KEYS: &[&str] = &[
    "controller.probe.periods",
    "controller.probe.period_s",
    "controller.excitation.measured_periods",
    "controller.excitation.transient_periods",
    "controller.excitation.period_s",
    "controller.excitation.loops_cycles",
    "controller.learning.divergence_periods",
];

/// Every key of a TOML table, dotted.
fn keys(prefix: &str, t: &toml::Table, out: &mut Vec<String>) {
    for (k, v) in t {
        let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
        match v {
            toml::Value::Table(inner) => keys(&key, inner, out),
            _ => out.push(key),
        }
    }
}

/// Values as a client would write them after `KEY=`, from harmless to absurd.
fn value() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<i64>().prop_map(|v| v.to_string()),
        (0u32..13).prop_map(|e| 10u64.pow(e).to_string()),
        Just(u64::MAX.to_string()),
        Just("18446744073709551616".to_owned()),
        any::<f64>().prop_map(|v| format!("{v:e}")),
        prop_oneof![Just("nan"), Just("inf"), Just("-inf"), Just("1e308"), Just("-0.0"), Just("5e-324")].prop_map(str::to_owned),
        prop_oneof![Just("true"), Just("\"hob\""), Just("\"pid\""), Just("\"excite\""), Just("[1, 2]"), Just("[1e9, 1e12]"), Just("{}")]
            .prop_map(str::to_owned),
        "[ -~]{0,40}",
    ]
}

/// One request.
fn request(live: Vec<String>, not_live: Vec<String>) -> impl Strategy<Value = RawParamRequest> {
    fn set(text: String) -> RawParamRequest {
        RawParamRequest {
            protocol_version: galfenol_bus::PROTOCOL_VERSION,
            op: ParamOp::SET,
            fade_ms: f64::NAN,
            at_tick: galfenol_bus::params::NO_TICK,
            len: text.len() as u32,
            text: text.into_bytes(),
        }
    }
    let live_keys: Vec<String> = live.into_iter().chain(SIZE_KEYS.iter().map(|k| (*k).to_owned())).collect();
    let size_keys: Vec<String> = SIZE_KEYS.iter().map(|k| (*k).to_owned()).collect();
    let text = prop_oneof![
        // Live keys with random values, one to three at once.
        prop::collection::vec((prop::sample::select(live_keys), value()).prop_map(|(k, v)| format!("{k}={v}")), 1..4)
            .prop_map(|lines| lines.join("\n")),
        // A probe that plays, with a size from sane to absurd.
        (prop::sample::select(size_keys), 0u32..13, 1u64..10)
            .prop_map(|(k, e, m)| format!("controller.probe.amplitude_v=0.5\n{k}={}", m * 10u64.pow(e))),
        prop::sample::select(not_live).prop_flat_map(|k| value().prop_map(move |v| format!("{k}={v}"))),
        ("[a-z_]{1,12}(\\.[a-z_]{1,12}){0,3}", value()).prop_map(|(k, v)| format!("{k}={v}")),
        "[ -~\n]{0,200}",
    ];
    prop_oneof![
        6 => text.clone().prop_map(set),
        // Garbage bytes, bad UTF-8 inside a valid set, a length that lies, a field filled up.
        1 => prop::collection::vec(any::<u8>(), 0..3000).prop_map(|b| RawParamRequest { len: b.len() as u32, text: b, ..set(String::new()) }),
        1 => (text.clone(), any::<u8>()).prop_map(|(t, b)| {
            let mut r = set(t);
            r.text.insert(r.text.len() / 2, 0x80 | (b & 0x3f));
            r.text.insert(0, 0xff);
            r.len = r.text.len() as u32;
            r
        }),
        1 => (text.clone(), any::<u32>()).prop_map(|(t, len)| RawParamRequest { len, ..set(t) }),
        1 => (1usize..8).prop_map(|n| {
            let line = "controller.dob.bandwidth_hz=450\n".repeat(PARAM_TEXT_BYTES * n / 32 + 1);
            let mut r = set(line);
            r.len = r.text.len().min(PARAM_TEXT_BYTES) as u32 + if n > 4 { 1 } else { 0 };
            r
        }),
        // Other operations (the file's text for APPLY), unknown ones, other protocol versions, odd fades.
        1 => (text.clone(), prop_oneof![Just(ParamOp::GET), Just(ParamOp::APPLY), Just(ParamOp::CLEAR_FAULT), any::<u32>()])
            .prop_map(|(t, op)| RawParamRequest { op, ..set(t) }),
        1 => (text.clone(), any::<u32>()).prop_map(|(t, v)| RawParamRequest { protocol_version: v, ..set(t) }),
        1 => (text, any::<f64>(), any::<u64>()).prop_map(|(t, fade_ms, at_tick)| RawParamRequest { fade_ms, at_tick, ..set(t) }),
    ]
}

/// The last lines of a file (the daemon's log).
fn tail(path: &std::path::Path, n: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

#[test]
fn random_requests_never_kill_the_daemon_and_each_gets_a_reply() {
    let _serial = galfenol_tests::realtime_lock();
    let env = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<u64>().ok());
    let seed = env("GALFENOL_FUZZ_SEED").unwrap_or(27);
    let cases = env("PROPTEST_CASES").unwrap_or(300) as usize;
    let config = repo_file("config/default.toml");
    let text = std::fs::read_to_string(&config).unwrap();
    let table: toml::Table = text.parse().unwrap();
    let mut all = Vec::new();
    keys("", &table, &mut all);
    let live: Vec<String> = galfenol_settings::live::flatten_live(&text).into_keys().collect();
    let not_live: Vec<String> = all.into_iter().filter(|k| galfenol_settings::live::not_live(k).is_some()).collect();
    assert!(live.len() > 10 && not_live.len() > 10, "live {live:?}, not live {not_live:?}");

    let instance = unique_instance("tune-fuzz");
    let dir = tempfile::tempdir().unwrap();
    let sim = start_plant_sim(&config, &instance, &[]);
    let log = dir.path().join("galfenold.log");
    let mut cmd = Command::new(bin("galfenold"));
    cmd.args(["--config", config.to_str().unwrap(), "--instance", &instance, "--scenario", "1hz", "--forever"])
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap());
    // SAFETY: setrlimit(2) in the child between fork and exec; async-signal-safe.
    unsafe {
        use std::os::unix::process::CommandExt;
        cmd.pre_exec(|| {
            let limit = libc::rlimit { rlim_cur: ADDRESS_SPACE_BYTES, rlim_max: ADDRESS_SPACE_BYTES };
            if libc::setrlimit(libc::RLIMIT_AS, &limit) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let daemon = Proc::spawn("galfenold (3 GiB of address space)", &mut cmd);
    // Its tuning service comes up with it (a watchdog of 20 s).
    let mut client = None;
    for _ in 0..400 {
        let names = galfenol_bus::ServiceNames::new(&instance).unwrap();
        let node = galfenol_bus::ports::node("tune-fuzz-probe").unwrap();
        if galfenol_bus::params::param_services_existing(&node, &names).unwrap().is_some() {
            client = Some(TuneClient::attach(&instance, 1));
            break;
        }
        assert!(daemon.is_running(), "the daemon exited at start:\n{}", tail(&log, 20));
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut client = client.expect("the daemon's tuning service did not come up");
    // A first reply: every buffer of the tuning thread is made.
    let get = RawParamRequest {
        protocol_version: galfenol_bus::PROTOCOL_VERSION,
        op: ParamOp::GET,
        fade_ms: f64::NAN,
        at_tick: galfenol_bus::params::NO_TICK,
        len: 0,
        text: vec![],
    };
    let start_text = client.try_raw(&get, Duration::from_secs(10)).map(|(_, text)| text);
    assert!(start_text.is_some(), "no reply to a GET");
    let rss_before = proc_status_kib(daemon.pid(), "RssAnon").unwrap();

    let strategy = request(live, not_live);
    let (mut no_reply, mut statuses) = (Vec::new(), std::collections::BTreeMap::<u32, u64>::new());
    let mut slowest = (Duration::ZERO, String::new());
    // The same requests twice (one seed): the first pass may raise the allocator's high-water
    // mark (validations build blocks of every size); the second, identical one must not add to it.
    // A leak grows in both.
    let mut rss_after_pass = [0u64; 2];
    let mut rss_live = 0;
    for rss_after_this_pass in &mut rss_after_pass {
        let mut seed_bytes = [0u8; 32];
        seed_bytes[..8].copy_from_slice(&seed.to_le_bytes());
        let mut runner = TestRunner::new_with_rng(
            Config { cases: cases as u32, ..Config::default() },
            TestRng::from_seed(RngAlgorithm::ChaCha, &seed_bytes),
        );
        for i in 0..cases {
            let r = strategy.new_tree(&mut runner).unwrap().current();
            let sent = std::time::Instant::now();
            let reply = client.try_raw(&r, Duration::from_secs(30));
            if sent.elapsed() > slowest.0 {
                slowest = (sent.elapsed(), String::from_utf8_lossy(&r.text[..r.text.len().min(200)]).into_owned());
            }
            if !daemon.is_running() {
                // Which request killed it, byte for byte, and how it died.
                let shown = String::from_utf8_lossy(&r.text[..r.text.len().min(400)]).into_owned();
                panic!(
                    "the daemon exited on request {} of {cases} (seed {seed}): op {} protocol {} len {} fade_ms {} at_tick {}, text {shown:?}\nits log's last lines:\n{}",
                    i + 1,
                    r.op,
                    r.protocol_version,
                    r.len,
                    r.fade_ms,
                    r.at_tick,
                    tail(&log, 6)
                );
            }
            match reply {
                Some((status, _)) => *statuses.entry(status).or_default() += 1,
                None => no_reply.push(format!("request {}: {:?}", i + 1, String::from_utf8_lossy(&r.text[..r.text.len().min(200)]))),
            }
            std::thread::sleep(Duration::from_millis(25));
        }
        rss_live = proc_status_kib(daemon.pid(), "RssAnon").unwrap();
        // The start's set again: an accepted set may legitimately hold a program of up to
        // MAX_PROGRAM_SAMPLES (16 MiB) while live; once it is not, the memory must be back.
        let start_text = start_text.clone().expect("the first GET's text");
        let restore = RawParamRequest { op: ParamOp::APPLY, len: start_text.len() as u32, text: start_text.into_bytes(), ..get.clone() };
        // The last accepted set may still be on its way into the loop ("busy"): ask again until taken.
        let mut restored = None;
        for _ in 0..100 {
            restored = client.try_raw(&restore, Duration::from_secs(30));
            if !restored.as_ref().is_some_and(|(_, text)| text.starts_with("busy")) {
                break;
            }
            // A random set may have made the loop diverge into a latched control fault, where the
            // last set waits for the clear: clear it (refusals are fine), then ask again.
            let clear = RawParamRequest { op: ParamOp::CLEAR_FAULT, ..get.clone() };
            let _ = client.try_raw(&clear, Duration::from_secs(30));
            std::thread::sleep(Duration::from_millis(100));
        }
        assert!(
            restored.as_ref().is_some_and(|(status, _)| *status != galfenol_bus::params::ParamStatus::REFUSED),
            "restoring the start's set: {restored:?}\nthe daemon's log's last lines:\n{}",
            tail(&log, 30)
        );
        std::thread::sleep(Duration::from_millis(500));
        *rss_after_this_pass = proc_status_kib(daemon.pid(), "RssAnon").unwrap();
    }
    let [rss_after, rss_again] = rss_after_pass;
    eprintln!(
        "{cases} requests (seed {seed}), twice: replies by status {statuses:?}; RssAnon {rss_before} → {rss_after} KiB after the first pass (the start's set again), {rss_again} KiB after the second ({rss_live} KiB with its last set live); slowest reply {:?} to {:?}",
        slowest.0, slowest.1
    );
    assert!(no_reply.is_empty(), "{} request(s) got no reply:\n{}", no_reply.len(), no_reply.join("\n"));
    assert!(
        rss_after <= rss_before + FIRST_PASS_GROWTH_KIB,
        "RssAnon grew {rss_before} → {rss_after} KiB over the first pass (budget +{FIRST_PASS_GROWTH_KIB} KiB)"
    );
    assert!(
        rss_again <= rss_after + RSS_ANON_GROWTH_KIB,
        "RssAnon grew {rss_after} → {rss_again} KiB over the second, identical pass (budget +{RSS_ANON_GROWTH_KIB} KiB): a leak"
    );
    daemon.signal(libc::SIGTERM);
    assert!(daemon.wait(Duration::from_secs(30)).success(), "{}", tail(&log, 10));
    sim.signal(libc::SIGTERM);
    assert!(sim.wait(Duration::from_secs(10)).success());
}
