//! Live tuning through the real processes (issue 13, DESIGN §11): while the daemon runs in real
//! time, `galfenol set`, `switch` and `apply` take effect at a tick boundary and say the
//! generation and the tick; a refused set (a key that is not live, an unknown key, a bad value,
//! three keys with the last one bad) changes nothing and exits 2 with the key and the reason;
//! `params` shows the history. The verdict counts generations and replies, not time.

use galfenol_tests::{Proc, bin, csv_rows, repo_file, start_plant_sim, unique_instance};
use std::process::{Command, Output};
use std::time::Duration;

fn galfenol(instance: &str, args: &[&str]) -> Output {
    Command::new(bin("galfenol")).args(args).args(["--instance", instance]).output().unwrap()
}

fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// The lab daemon running 1hz again and again on `instance` (trace into `trace_dir`, if given).
fn forever(config: &std::path::Path, instance: &str, trace_dir: Option<&std::path::Path>) -> Proc {
    let mut args = vec!["--scenario", "1hz", "--forever"];
    if let Some(dir) = trace_dir {
        args.extend(["--trace-dir", dir.to_str().unwrap()]);
    }
    galfenol_tests::start_daemon(config, instance, &args)
}

/// `galfenol params` once the daemon's tuning service is up (a watchdog of 10 s).
fn params_when_up(instance: &str) -> Output {
    let mut o = galfenol(instance, &["params"]);
    for _ in 0..200 {
        if o.status.success() {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
        o = galfenol(instance, &["params"]);
    }
    assert!(o.status.success(), "the daemon's tuning service did not come up: {}", text(&o));
    o
}

/// The lab configuration with `daemon.parameter_file = "params.toml"`, written into `dir`.
fn with_parameter_file(dir: &std::path::Path) -> std::path::PathBuf {
    let config = dir.join("galfenol.toml");
    let variant =
        galfenol_tests::config_variant_text("config/default.toml", &[("[daemon]\n", "[daemon]\nparameter_file = \"params.toml\"\n")]);
    std::fs::write(&config, variant).unwrap();
    config
}

/// The generation a successful reply names ("applied: generation N at tick T" or "accepted as
/// generation N, for the next runs").
fn generation_of(o: &Output) -> u64 {
    let t = text(o);
    assert!(o.status.success(), "{t}");
    let after = t.split("generation ").nth(1).unwrap_or_else(|| panic!("no generation in: {t}"));
    after.split(|c: char| !c.is_ascii_digit()).next().unwrap().parse().unwrap()
}

#[test]
fn set_switch_apply_and_refusals_on_a_running_daemon() {
    let _serial = galfenol_tests::realtime_lock();
    let config = repo_file("config/default.toml");
    let instance = unique_instance("tune");
    let dir = tempfile::tempdir().unwrap();
    let sim = start_plant_sim(&config, &instance, &[]);
    let daemon = forever(&config, &instance, Some(dir.path()));
    let shown = params_when_up(&instance);
    assert!(text(&shown).contains("# parameter generation 0") && text(&shown).contains("bandwidth_hz = 600.0"), "{}", text(&shown));

    // Each accepted set's reply says whether the loop took it mid-run ("applied: generation N at
    // tick T") or it landed between runs (the next run's law is built with it): runs.csv counts
    // the former.
    let mut took_effect = 0u64;
    let mut accepted = |o: Output| {
        took_effect += u64::from(text(&o).contains("applied: generation "));
        generation_of(&o)
    };
    assert_eq!(accepted(galfenol(&instance, &["set", "controller.dob.bandwidth_hz=450"])), 1);
    assert_eq!(accepted(galfenol(&instance, &["switch", "hob", "--fade-ms", "10"])), 2);

    // The trace says which set each tick ran with (the recorder's `generation` column).
    let rec = dir.path().join("rec");
    // 2 s of a 10 kHz run: thousands of ticks; the check is on every row recorded, not on how many.
    let o = galfenol(&instance, &["record", "--duration-s", "2", "--out", rec.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    let rows = csv_rows(&rec.with_extension("csv"));
    assert!(!rows.is_empty() && rows.iter().all(|r| r["generation"] == "2"), "{:?}", rows.first());

    // Refusals: exit 2, the key and the reason, nothing changes.
    for (args, says) in [
        (vec!["set", "daemon.priority=90"], "daemon.priority: not live: restart needed"),
        (vec!["set", "controller.sample_rate_hz=5000"], "controller.sample_rate_hz: not live: restart needed"),
        (vec!["set", "controller.dob.bandwidht_hz=450"], "unknown field `bandwidht_hz`"),
        (vec!["set", "controller.kind=hob", "controller.dob.bandwidth_hz=300", "controller.dob.damping=-1"], "controller.dob.damping"),
        (vec!["switch", "fast"], "unknown controller \"fast\""),
    ] {
        let o = galfenol(&instance, &args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", text(&o));
        assert!(text(&o).contains(says), "{args:?}: {}", text(&o));
    }
    let shown = text(&galfenol(&instance, &["params"]));
    assert!(shown.contains("# parameter generation 2"), "refusals changed nothing: {shown}");
    assert!(
        shown.contains("controller.dob.bandwidth_hz: 600.0 → 450") && shown.contains("controller.kind: \"hobdob\" → \"hob\""),
        "{shown}"
    );

    // A saved set applies back (the live set returns to hob after a switch to hobdob).
    let saved = dir.path().join("saved.toml");
    assert!(galfenol(&instance, &["params", "--save", saved.to_str().unwrap()]).status.success());
    assert_eq!(accepted(galfenol(&instance, &["switch", "hobdob"])), 3);
    let diff = text(&galfenol(&instance, &["params", "--diff", saved.to_str().unwrap()]));
    assert!(diff.contains("controller.kind: \"hobdob\" → \"hob\""), "{diff}");
    assert_eq!(accepted(galfenol(&instance, &["apply", saved.to_str().unwrap()])), 4);
    // Applied back: the live set is the saved one again.
    let diff = text(&galfenol(&instance, &["params", "--diff", saved.to_str().unwrap()]));
    assert!(diff.contains("holds the live parameter set (generation 4)"), "{diff}");

    daemon.signal(libc::SIGINT);
    assert!(daemon.wait(Duration::from_secs(30)).success());
    sim.signal(libc::SIGTERM);
    assert!(sim.wait(Duration::from_secs(10)).success());
    // runs.csv: the runs saw the generations (the last run ends at generation 4).
    let runs = csv_rows(&dir.path().join("runs.csv"));
    let last = runs.last().unwrap();
    assert_eq!(last["parameter_generation"], "4", "{last:?}");
    let changes: u64 = runs.iter().map(|r| r["parameter_changes"].parse::<u64>().unwrap()).sum();
    assert_eq!(changes, took_effect, "one switch per set the loop took mid-run");
}

#[test]
fn no_daemon_is_bad_input() {
    let o = galfenol(&unique_instance("tune-none"), &["params"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("no daemon is running"), "{}", text(&o));
}

#[test]
fn a_tuned_set_survives_a_restart_through_the_parameter_file() {
    let _serial = galfenol_tests::realtime_lock();
    let dir = tempfile::tempdir().unwrap();
    let config = with_parameter_file(dir.path());
    let instance = unique_instance("tune-file");
    let sim = start_plant_sim(&config, &instance, &[]);
    let start = || forever(&config, &instance, None);
    let params = || text(&params_when_up(&instance));
    let daemon = start();
    assert!(params().contains("# parameter generation 0"));
    assert_eq!(generation_of(&galfenol(&instance, &["set", "controller.dob.bandwidth_hz=450", "controller.kind=hob"])), 1);
    daemon.signal(libc::SIGTERM);
    assert!(daemon.wait(Duration::from_secs(30)).success());
    let saved = std::fs::read_to_string(dir.path().join("params.toml")).unwrap();
    assert!(saved.starts_with("# galfenol parameter set, written by galfenold; generation 1"), "{saved}");
    // The restarted daemon loads it on top of the configuration.
    let daemon = start();
    let shown = params();
    assert!(
        shown.contains("# parameter generation 1") && shown.contains("bandwidth_hz = 450") && shown.contains("kind = \"hob\""),
        "{shown}"
    );
    daemon.signal(libc::SIGTERM);
    assert!(daemon.wait(Duration::from_secs(30)).success());
    sim.signal(libc::SIGTERM);
    assert!(sim.wait(Duration::from_secs(10)).success());
}

/// One client sending `values` one after the other: (status, generation, value) of each.
fn raw_set(instance: &str, client: u64, values: Vec<f64>) -> Vec<(u32, u64, f64)> {
    let mut tune = galfenol_tests::TuneClient::attach(instance, client);
    values.into_iter().map(|v| (tune.set(&format!("controller.dob.bandwidth_hz={v}")), v)).map(|((s, g, _, _), v)| (s, g, v)).collect()
}

#[test]
fn racing_sets_from_two_clients_get_consecutive_generations() {
    use galfenol_bus::params::ParamStatus;
    let _serial = galfenol_tests::realtime_lock();
    let config = repo_file("config/default.toml");
    let instance = unique_instance("tune-race");
    let sim = start_plant_sim(&config, &instance, &[]);
    let daemon = forever(&config, &instance, None);
    params_when_up(&instance);
    let clients: Vec<_> = (0..2)
        .map(|c| {
            let instance = instance.clone();
            std::thread::spawn(move || raw_set(&instance, c, (0..500).map(|i| 300.0 + (2 * i + c) as f64 * 0.5).collect()))
        })
        .collect();
    let replies: Vec<(u32, u64, f64)> = clients.into_iter().flat_map(|c| c.join().unwrap()).collect();
    assert_eq!(replies.len(), 1000);
    let mut accepted: Vec<(u64, f64)> =
        replies.iter().filter(|r| r.0 == ParamStatus::APPLIED || r.0 == ParamStatus::FOR_NEXT_RUN).map(|r| (r.1, r.2)).collect();
    assert!(replies.iter().all(|r| r.0 <= ParamStatus::FOR_NEXT_RUN), "every reply says applied or refused");
    accepted.sort_by_key(|a| a.0);
    let generations: Vec<u64> = accepted.iter().map(|a| a.0).collect();
    assert_eq!(generations, (1..=accepted.len() as u64).collect::<Vec<_>>(), "consecutive generations, none twice");
    assert!(!accepted.is_empty());
    let (last_generation, last_value) = *accepted.last().unwrap();
    // The race may have used up this second's requests (the rate limit): ask again until answered.
    let shown = text(&params_when_up(&instance));
    assert!(shown.contains(&format!("# parameter generation {last_generation}\n")), "{shown}");
    assert!(shown.contains(&format!("bandwidth_hz = {last_value}")), "the final set is the last applied one ({last_value}): {shown}");
    eprintln!("{} of 1000 racing sets applied, {} refused (busy or rate-limited)", accepted.len(), 1000 - accepted.len());
    daemon.signal(libc::SIGTERM);
    assert!(daemon.wait(Duration::from_secs(30)).success());
    sim.signal(libc::SIGTERM);
    assert!(sim.wait(Duration::from_secs(10)).success());
}

#[test]
fn a_daemon_killed_while_tuning_leaves_the_previous_set_or_the_new_one() {
    let _serial = galfenol_tests::realtime_lock();
    let dir = tempfile::tempdir().unwrap();
    let config = with_parameter_file(dir.path());
    let instance = unique_instance("tune-kill");
    let sim = start_plant_sim(&config, &instance, &[]);
    let start = || forever(&config, &instance, None);
    let wait_up = || {
        params_when_up(&instance);
    };
    let daemon = start();
    wait_up();
    // Sets one after the other; the daemon is killed (SIGKILL) after the 40th reply, while the
    // 41st may be being written.
    let mut client = galfenol_tests::TuneClient::attach(&instance, 7);
    let mut last = 0;
    for k in 0..40u64 {
        let (status, generation, _, _) = client.set(&format!("controller.dob.bandwidth_hz={}", 400 + k));
        assert!(status != galfenol_bus::params::ParamStatus::REFUSED, "set {k} refused");
        last = generation;
    }
    // The racer attaches first (a port takes milliseconds), then sends; the kill lands a few
    // milliseconds after the send, while the daemon validates, builds or writes the 41st set.
    let (attached_tx, attached) = std::sync::mpsc::channel();
    let racer = {
        let instance = instance.clone();
        std::thread::spawn(move || {
            let mut c = galfenol_tests::TuneClient::attach(&instance, 8);
            attached_tx.send(()).unwrap();
            let _ = c.try_set("controller.dob.bandwidth_hz=777", Duration::from_secs(2));
        })
    };
    attached.recv_timeout(Duration::from_secs(30)).expect("the racer attached");
    std::thread::sleep(Duration::from_millis(3));
    daemon.signal(libc::SIGKILL);
    drop(daemon);
    let _ = racer.join();
    let file = std::fs::read_to_string(dir.path().join("params.toml")).unwrap();
    let generation: u64 = file.lines().next().unwrap().rsplit(' ').next().unwrap().parse().unwrap();
    assert!(generation == last || generation == last + 1, "generation {generation} after {last} applied");
    let expected = if generation == last { format!("bandwidth_hz = {}", 400 + last - 1) } else { "bandwidth_hz = 777".to_owned() };
    assert!(file.contains(&expected), "the file holds one whole set (generation {generation}): {file}");
    // It loads: the restarted daemon starts from it.
    let daemon = start();
    wait_up();
    let shown = text(&galfenol(&instance, &["params"]));
    assert!(shown.contains(&format!("# parameter generation {generation}\n")) && shown.contains(&expected), "{shown}");
    daemon.signal(libc::SIGTERM);
    assert!(daemon.wait(Duration::from_secs(30)).success());
    sim.signal(libc::SIGTERM);
    assert!(sim.wait(Duration::from_secs(10)).success());
}

#[test]
fn a_lockstep_switch_through_the_processes_equals_the_in_process_one() {
    let _serial = galfenol_tests::realtime_lock();
    let dir = tempfile::tempdir().unwrap();
    let config_path = dir.path().join("galfenol.toml");
    // The daemon waits for the stopped simulator's first sample (the ARM answer) for up to 60 s.
    let config_text =
        galfenol_tests::config_variant_text("config/default.toml", &[("sample_timeout_ms = 2000", "sample_timeout_ms = 60000")]);
    std::fs::write(&config_path, &config_text).unwrap();
    let instance = unique_instance("tune-lockstep");
    let sim = start_plant_sim(&config_path, &instance, &["--seed", "7"]);
    // Stopped: the daemon's run starts (ARM sent) and waits, so the set is in the slot before tick 0.
    sim.signal(libc::SIGSTOP);
    let trace_dir = dir.path().join("trace");
    let daemon = galfenol_tests::start_daemon(
        &config_path,
        &instance,
        &["--mode", "lockstep", "--scenario", "100hz", "--trace-dir", trace_dir.to_str().unwrap()],
    );
    // The run is in progress once the status says RUNNING.
    let mut running = false;
    for _ in 0..200 {
        let o = galfenol(&instance, &["monitor", "--plain", "--lines", "1"]);
        if text(&o).contains("RUNNING") {
            running = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(running, "the daemon's run never showed RUNNING");
    let set = {
        let instance = instance.clone();
        std::thread::spawn(move || galfenol(&instance, &["set", "--at-tick", "1250", "--wait-s", "60", "controller.dob.bandwidth_hz=450"]))
    };
    // Accepted and offered to the loop (not in effect before the loop takes it) once `params`
    // shows generation 1 pending.
    let mut accepted = false;
    for _ in 0..200 {
        if text(&galfenol(&instance, &["params"])).contains("# generation 1 pending: offered to the loop, not in effect yet (at tick 1250)")
        {
            accepted = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(accepted, "the set was not accepted");
    sim.signal(libc::SIGCONT);
    assert!(daemon.wait(Duration::from_secs(120)).success());
    let reply = set.join().unwrap();
    assert!(text(&reply).contains("applied: generation 1 at tick 1250"), "{}", text(&reply));
    sim.signal(libc::SIGTERM);
    assert!(sim.wait(Duration::from_secs(10)).success());

    // In-process: the same scenario, seed and switch, through the same `switch_from`.
    let config = galfenol_settings::parse(&config_path, &config_text).unwrap();
    let live = galfenol_settings::live::LiveConfig::new(config_text.clone(), config.clone());
    let to = live.set(&["controller.dob.bandwidth_hz=450".into()]).unwrap().config.controller;
    let scenario = config.scenario("100hz").unwrap();
    let mut twin = scenario.twin.clone();
    twin.seed = 7;
    let switch = galfenol_experiment::Switch { tick: 1250, law: to, fade_ticks: 200 };
    let rows = galfenol_experiment::run_lockstep_switching(config.controller, &[switch], scenario, twin, |_| {}).unwrap();
    let expected = dir.path().join("in-process.csv");
    galfenol_trace::write_trace(&expected, &rows).unwrap();
    let daemon_trace = trace_dir.join("lab-100hz-hobdob.csv");
    assert!(
        std::fs::read(&daemon_trace).unwrap() == std::fs::read(&expected).unwrap(),
        "the daemon's trace of the switched run differs from the in-process one"
    );
}
