//! The shipped configuration files load, and bad files fail with file, line, key and reason.

use galfenol_settings::{ConfigError, load, parse};
use std::path::{Path, PathBuf};

fn shipped(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config").join(name)
}

fn text(name: &str) -> String {
    std::fs::read_to_string(shipped(name)).unwrap()
}

#[test]
fn shipped_lab_config_is_the_lab_family() {
    let c = load(&shipped("default.toml")).unwrap();
    assert_eq!(c.family, "lab");
    assert_eq!(c.controller.command_limit_v, 10.0);
    assert_eq!(c.plant_sim.command_ceiling_v, 10.0);
    assert_eq!(c.controller.dob.q, galfenol_control::QFilterKind::FourthOrder { bandwidth_hz: 600.0, damping: 0.8 });
    let names: Vec<_> = c.scenarios.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(names, ["1hz", "100hz", "nonperiodic", "nonperiodic+disturbance"]);
    assert_eq!(c.scenarios[1].ticks, 2500);
    assert_eq!(c.scenarios[0].twin.dac_limit_v, 10.0);
    assert!(c.scenarios[3].twin.disturbance_v.sines().len() == 1);
    assert!(c.scenarios[2].twin.disturbance_v.sines().is_empty());
}

#[test]
fn shipped_paper_config_is_the_paper_family() {
    let c = load(&shipped("paper.toml")).unwrap();
    assert_eq!(c.family, "paper");
    assert_eq!(c.controller.command_limit_v, 100.0);
    assert_eq!(c.plant_sim.command_ceiling_v, 100.0);
    assert_eq!(c.controller.dob.q, galfenol_control::QFilterKind::FourthOrder { bandwidth_hz: 800.0, damping: 0.8 });
    let s = c.scenario("100hz").unwrap();
    assert!((s.reference.as_sines().unwrap().sines()[0].amplitude - 2e-6).abs() < 1e-18);
    assert_eq!(s.twin.transport_delay_s, 20e-6);
    assert_eq!(s.twin.amplifier.gain_a_per_v, 0.198);
}

#[test]
fn nominal_twin_is_one_word_away() {
    let t = text("paper.toml").replace("twin = \"stage\"", "twin = \"nominal\"");
    let c = parse(Path::new("nominal.toml"), &t).unwrap();
    let twin = &c.scenarios[0].twin;
    assert_eq!(twin.amplifier, c.controller.model.amplifier);
    assert_eq!(twin.hysteresis, c.controller.model.hysteresis);
    assert_eq!(twin.mechanics, c.controller.model.mechanics);
    assert_eq!(twin.structural_mode, None);
    assert_eq!(twin.transport_delay_s, 0.0);
    assert_eq!(twin.sensor_noise_rms_m, 0.0);
}

/// Replace `from` by `to` in the lab config, parse it and return the error text.
fn broken(from: &str, to: &str) -> (ConfigError, String) {
    let original = text("default.toml");
    assert!(original.contains(from), "test bug: `{from}` is not in default.toml");
    let t = original.replacen(from, to, 1);
    let err = parse(Path::new("config/broken.toml"), &t).unwrap_err();
    let msg = err.to_string();
    (err, msg)
}

fn line_of(needle: &str) -> usize {
    text("default.toml").lines().position(|l| l.contains(needle)).unwrap() + 1
}

#[test]
fn unknown_key_names_file_line_and_key() {
    let (_, msg) = broken("hob_substeps = 2", "hob_substeps = 2\nhob_subteps = 3");
    let line = line_of("hob_substeps = 2") + 1;
    assert!(msg.starts_with(&format!("config/broken.toml:{line}:")), "{msg}");
    assert!(msg.contains("hob_subteps"), "{msg}");
    assert!(msg.contains("unknown field"), "{msg}");
}

#[test]
fn wrong_type_names_the_key() {
    let (_, msg) = broken("bandwidth_hz = 600.0", "bandwidth_hz = \"fast\"");
    assert!(msg.contains(&format!(":{}:", line_of("bandwidth_hz = 600.0"))), "{msg}");
    assert!(msg.contains("controller.dob.bandwidth_hz"), "{msg}");
    assert!(msg.contains("invalid type"), "{msg}");
}

#[test]
fn sample_rate_must_exceed_twice_the_q_bandwidth() {
    let (_, msg) = broken("sample_rate_hz = 10000.0", "sample_rate_hz = 1000.0");
    assert!(msg.contains("key `controller.dob.bandwidth_hz`"), "{msg}");
    assert!(msg.contains("half the sample rate"), "{msg}");
}

#[test]
fn non_positive_time_constant_and_exponent() {
    let (err, msg) = broken("time_constant_s = 1.5e-3", "time_constant_s = 0.0");
    assert!(msg.contains("key `model.amplifier.time_constant_s`: must be a finite number > 0, got 0"), "{msg}");
    assert_eq!(err.problems()[0].line, Some(line_of("time_constant_s = 1.5e-3")));
    let (_, msg) = broken("n = 1.12", "n = -1.0");
    assert!(msg.contains("key `model.hysteresis.n`"), "{msg}");
}

#[test]
fn window_outside_duration() {
    let (_, msg) = broken("error_window_s = [1.0, 3.0]", "error_window_s = [1.0, 4.0]");
    assert!(msg.contains("key `scenario[0].error_window_s`"), "{msg}");
    assert!(msg.contains(&format!(":{}:", line_of("error_window_s = [1.0, 3.0]"))), "{msg}");
}

#[test]
fn duplicate_scenario_names() {
    let (_, msg) = broken("name = \"100hz\"", "name = \"1hz\"");
    assert!(msg.contains("key `scenario[1].name`: duplicate scenario name \"1hz\""), "{msg}");
}

#[test]
fn empty_scenario_list() {
    let t = text("default.toml");
    let cut = t.find("[[scenario]]").unwrap();
    let err = parse(Path::new("x.toml"), &t[..cut]).unwrap_err().to_string();
    assert!(err.contains("key `scenario`: the file defines no [[scenario]]"), "{err}");
}

#[test]
fn unknown_twin_and_disturbance() {
    let (_, msg) = broken("twin = \"stage\"", "twin = \"stag\"");
    assert!(msg.contains("no [twin.stag] in this file (defined: nominal, stage, stage_b)"), "{msg}");
    let (_, msg) = broken("disturbance = \"function_generator\"", "disturbance = \"fg\"");
    assert!(msg.contains("no [disturbance.fg]"), "{msg}");
}

#[test]
fn all_problems_are_reported_at_once() {
    let t =
        text("default.toml").replacen("command_limit_v = 10.0", "command_limit_v = -1.0", 1).replacen("damping = 0.8", "damping = 0.0", 1);
    let err = parse(Path::new("x.toml"), &t).unwrap_err();
    assert_eq!(err.problems().len(), 2, "{err}");
}

#[test]
fn missing_file_is_a_read_error() {
    let err = load(Path::new("/nonexistent/galfenol.toml")).unwrap_err();
    assert!(matches!(err, ConfigError::Read { .. }));
    assert!(err.to_string().contains("/nonexistent/galfenol.toml"), "{err}");
}

#[test]
fn a_file_that_is_not_utf8_names_the_line_and_column_of_the_first_bad_byte() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("latin1.toml");
    let mut text = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/default.toml")).unwrap();
    // A Latin-1 "µ" (0xB5) in a comment on line 3, after "# x ".
    let line3 = text.iter().enumerate().filter(|(_, b)| **b == b'\n').nth(1).map(|(i, _)| i + 1).unwrap();
    text.splice(line3..line3, b"# x \xb5s\n".iter().copied());
    std::fs::write(&path, &text).unwrap();
    let err = load(&path).unwrap_err();
    assert!(matches!(err, ConfigError::NotUtf8 { line: 3, column: 5, byte: 0xb5, .. }), "{err:?}");
    let msg = err.to_string();
    assert!(msg.starts_with(&format!("{}:3:5: ", path.display())) && msg.contains("not valid UTF-8"), "{msg}");
}

#[test]
fn syntax_error_has_a_line() {
    let (_, msg) = broken("family = \"lab\"", "family = \"lab");
    assert!(msg.starts_with("config/broken.toml:2:"), "{msg}");
}

#[test]
fn every_shipped_config_has_a_command_ceiling_at_least_its_controllers_limit() {
    for name in ["default.toml", "learning.toml", "references.toml", "paper.toml", "paper-learning.toml"] {
        let c = load(&shipped(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        let want = if name.starts_with("paper") { 100.0 } else { 10.0 };
        assert_eq!(c.plant_sim.command_ceiling_v, want, "{name}");
        assert!(c.plant_sim.command_ceiling_v >= c.controller.command_limit_v, "{name}");
    }
}

#[test]
fn the_command_ceiling_is_required_positive_and_never_below_the_controllers_limit() {
    let line_of = |needle: &str| text("default.toml").lines().position(|l| l.starts_with(needle)).unwrap() + 1;
    // Missing: the message points at the [plant_sim] table that lacks it.
    let (err, msg) = broken("command_ceiling_v = 10.0\n", "");
    assert!(msg.starts_with(&format!("config/broken.toml:{}:", line_of("[plant_sim]"))), "{msg}");
    assert!(msg.contains("key `plant_sim.command_ceiling_v`: missing") && msg.contains("no default"), "{msg}");
    assert_eq!(err.problems().len(), 1, "{msg}");
    // Zero, negative, not finite: at its own line.
    for bad in ["0.0", "-1.0", "nan", "-inf"] {
        let (_, msg) = broken("command_ceiling_v = 10.0", &format!("command_ceiling_v = {bad}"));
        assert!(msg.starts_with(&format!("config/broken.toml:{}:", line_of("command_ceiling_v"))), "{bad}: {msg}");
        assert!(msg.contains("key `plant_sim.command_ceiling_v`: must be a finite number of volts > 0"), "{bad}: {msg}");
    }
    // Below the controller's limit: both keys named, at the ceiling's line.
    let (_, msg) = broken("command_limit_v = 10.0", "command_limit_v = 80.0");
    assert!(msg.starts_with(&format!("config/broken.toml:{}:", line_of("command_ceiling_v"))), "{msg}");
    assert!(msg.contains("key `plant_sim.command_ceiling_v`: 10 V is below controller.command_limit_v = 80 V"), "{msg}");
    // Equal is fine (the lab's ±10 V), and so is a ceiling above the controller's limit.
    let t = text("default.toml").replacen("command_ceiling_v = 10.0", "command_ceiling_v = 12.5", 1);
    assert_eq!(parse(Path::new("x.toml"), &t).unwrap().plant_sim.command_ceiling_v, 12.5);
}

#[test]
fn missing_required_key_is_named() {
    let (_, msg) = broken("command_limit_v = 10.0\n", "");
    assert!(msg.contains("command_limit_v"), "{msg}");
    assert!(msg.contains("missing field"), "{msg}");
}

#[test]
fn readme_example_scenario_parses() {
    let readme = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/README.md")).unwrap();
    let start = readme.find("```toml\n[[scenario]]").expect("example in config/README.md") + "```toml\n".len();
    let end = start + readme[start..].find("```").unwrap();
    let t = format!("{}\n{}", text("default.toml"), &readme[start..end]);
    let c = parse(Path::new("readme.toml"), &t).unwrap();
    let s = c.scenario("20hz-odd-harmonics").unwrap();
    assert_eq!(s.reference.as_sines().unwrap().sines().len(), 3);
    assert_eq!(s.ticks, 10_000);
}

#[test]
fn missing_table_is_named_at_the_right_level() {
    let err =
        parse(Path::new("x.toml"), "family = \"lab\"\n[controller]\ncommand_limit_v = 10.0\n[controller.dob]\nbandwidth_hz = 600.0\n")
            .unwrap_err()
            .to_string();
    assert!(err.contains("key `(top level)`: missing field `model`"), "{err}");
}

#[test]
fn problems_are_listed_table_by_table_in_a_fixed_order() {
    // One problem (or a few) in each top-level table. Validation runs table by table in one
    // order (not the file's): family, controller, model, disturbance, twin, scenario, bus,
    // daemon, plant_sim; within a table, key by key. Splitting `validate` must not change it.
    let mut t = text("default.toml");
    for (from, to) in [
        ("family = \"lab\"", "family = \"\""),
        ("kind = \"hobdob\"", "kind = \"lqr\""),
        ("gain_a_per_v = 0.2\n", "gain_a_per_v = -0.2\n"),
        ("amplitude_v = 0.4", "amplitude_v = inf"),
        ("transport_delay_s = 20e-6", "transport_delay_s = -1.0"),
        ("duration_s = 3.0", "duration_s = -3.0"),
        ("instance = \"galfenol\"", "instance = \"a/b\""),
        ("mode = \"realtime\"", "mode = \"fast\""),
        ("wait = \"clock\"", "wait = \"sleep\""),
    ] {
        assert!(t.contains(from), "test bug: `{from}` is not in default.toml");
        t = t.replacen(from, to, 1);
    }
    let err = parse(Path::new("x.toml"), &t).unwrap_err();
    let got: Vec<(String, String)> = err.problems().iter().map(|p| (p.key.clone().unwrap_or_default(), p.message.clone())).collect();
    let want = [
        ("family", "must not be empty"),
        ("controller.kind", "unknown controller \"lqr\"; expected one of nocomp, pid, hob, hobdob, excite"),
        ("model.amplifier.gain_a_per_v", "must be a finite number > 0, got -0.2"),
        ("disturbance.function_generator.sine[0].amplitude_v", "must be a finite number, got inf"),
        ("twin.stage.transport_delay_s", "must be a finite number >= 0, got -1"),
        ("scenario[0].duration_s", "must be a finite number > 0, got -3"),
        ("scenario[0].fade_in_s", "fade-in 0.5 s is longer than the scenario (-3 s)"),
        ("scenario[0].error_window_s", "window [1, 3] s must satisfy 0 <= start < end <= duration_s (-3 s)"),
        ("bus.instance", "\"a/b\" must be 1 to 64 characters of letters, digits, '-', '_' or '.'"),
        ("daemon.mode", "unknown mode \"fast\"; expected \"realtime\" or \"lockstep\""),
        ("plant_sim.wait", "unknown wait mode \"sleep\"; expected \"event\", \"spin\" or \"clock\""),
    ];
    let want: Vec<(String, String)> = want.iter().map(|(k, m)| (k.to_string(), m.to_string())).collect();
    assert_eq!(got, want, "{err}");
}

#[test]
fn an_excitation_beyond_the_limit_or_above_nyquist_is_refused_at_its_key() {
    let t = text("default.toml").replacen("[controller.dob]", "[controller.excitation]\npeak_v = 12.0\n\n[controller.dob]", 1);
    let err = parse(Path::new("x.toml"), &t).unwrap_err().to_string();
    assert!(err.contains("key `controller.excitation.peak_v`: multisine: peak 12 V exceeds the DAC range ±10 V"), "{err}");
    let t = text("default.toml").replacen("[controller.dob]", "[controller.excitation]\nband_hz = [5.0, 6000.0]\n\n[controller.dob]", 1);
    let err = parse(Path::new("x.toml"), &t).unwrap_err().to_string();
    assert!(err.contains("key `controller.excitation.band_hz`") && err.contains("Nyquist"), "{err}");
    let t = text("default.toml").replacen("[controller.dob]", "[controller.excitation]\nmeasured_periods = 2\n\n[controller.dob]", 1);
    let err = parse(Path::new("x.toml"), &t).unwrap_err().to_string();
    assert!(err.contains("key `controller.excitation.measured_periods`") && err.contains("no noise estimate"), "{err}");
    let t = text("default.toml").replacen("kind = \"hobdob\"", "kind = \"excite\"", 1);
    let c = parse(Path::new("x.toml"), &t).unwrap();
    assert_eq!(c.controller.kind, galfenol_control::ControllerKind::Excite);
}

#[test]
fn a_probe_is_built_when_loud_and_refused_at_its_key() {
    let probe =
        |body: &str| text("default.toml").replacen("[controller.dob]", &format!("[controller.probe]\n{body}\n\n[controller.dob]"), 1);
    // Absent or silent: no probe.
    assert_eq!(parse(Path::new("x.toml"), &text("default.toml")).unwrap().controller.probe, None);
    assert_eq!(parse(Path::new("x.toml"), &probe("band_hz = [10.0, 400.0]")).unwrap().controller.probe, None);
    let c = parse(Path::new("x.toml"), &probe("amplitude_v = 0.5\nperiod_s = 0.1\nperiods = 6\nseed = 4")).unwrap();
    let p = c.controller.probe.expect("a probe");
    assert_eq!(
        (p.peak_v, p.period_samples, p.measured_periods, p.transient_periods, p.seed, p.band_hz),
        (0.5, 1000, 6, 1, 4, [5.0, 500.0])
    );
    for (body, key, says) in [
        ("amplitude_v = 12.0", "amplitude_v", "exceeds the DAC range ±10 V"),
        ("amplitude_v = -1.0", "amplitude_v", "must be a peak in V >= 0"),
        ("amplitude_v = 0.5\nband_hz = [5.0, 6000.0]", "band_hz", "Nyquist"),
        ("amplitude_v = 0.5\nband_hz = [600.0, 601.0]", "band_hz", "holds no harmonic"),
        ("amplitude_v = 0.5\nperiods = 2", "periods", "no noise estimate"),
        ("amplitude_v = 0.5\nperiod_s = 0.0", "period_s", "must be a positive number of seconds"),
        ("amplitude_v = 0.5\namplitde_v = 1.0", "amplitde_v", "unknown field"),
    ] {
        let err = parse(Path::new("x.toml"), &probe(body)).unwrap_err().to_string();
        assert!(err.contains(&format!("controller.probe.{key}")) && err.contains(says), "{body}: {err}");
    }
    let t = probe("amplitude_v = 0.5").replacen("kind = \"hobdob\"", "kind = \"excite\"", 1);
    let err = parse(Path::new("x.toml"), &t).unwrap_err().to_string();
    assert!(err.contains("controller.probe.amplitude_v") && err.contains("excite kind plays its own program"), "{err}");
}

#[test]
fn shipped_learning_configs_learn_with_the_dob_at_200_hz() {
    use galfenol_control::learning::LearningParams;
    for (file, family, limit_m, dob_hz) in
        [("learning.toml", "lab-learning", 0.2e-6, 200.0), ("paper-learning.toml", "paper-learning", 1e-6, 200.0)]
    {
        let c = load(&shipped(file)).unwrap();
        assert_eq!(c.family, family);
        assert_eq!(c.controller.learning, Some(LearningParams { limit_m, ..LearningParams::new(0.3, 350.0) }), "{file}");
        assert_eq!(c.controller.dob.q, galfenol_control::QFilterKind::FourthOrder { bandwidth_hz: dob_hz, damping: 0.8 }, "{file}");
        // The 1 Hz scenario learns with its own cut-off; 30 and 200 periods after the fade-in.
        let one = c.scenario("1hz").unwrap();
        assert_eq!(one.law_params(c.controller).learning.map(|l| l.cutoff_hz), Some(60.0));
        assert_eq!(one.ticks, 310_000);
        let hundred = c.scenario("100hz").unwrap();
        assert_eq!(hundred.law_params(c.controller).learning.map(|l| l.cutoff_hz), Some(300.0));
        assert_eq!(hundred.ticks, 20_200);
    }
    // Learning off: the DOB keeps its own bandwidth, and no scenario override matters.
    let off = parse(Path::new("x.toml"), &text("learning.toml").replace("enabled = true", "enabled = false")).unwrap();
    assert_eq!(off.controller.learning, None);
    assert_eq!(off.controller.dob.q, galfenol_control::QFilterKind::FourthOrder { bandwidth_hz: 600.0, damping: 0.8 });
    assert_eq!(off.scenario("1hz").unwrap().law_params(off.controller).learning, None);
}

#[test]
fn learning_is_refused_at_its_key_and_a_reference_that_does_not_repeat_at_its_scenario_line() {
    let learning = |body: &str| {
        text("default.toml").replacen("[controller.pid]", &format!("[controller.learning]\nenabled = true\n{body}\n\n[controller.pid]"), 1)
    };
    // The lab scenarios all repeat in whole samples (1 s at most): learning is accepted.
    let c = parse(Path::new("x.toml"), &learning("")).unwrap();
    assert!(c.controller.learning.is_some());
    for (body, key, says) in [
        ("gain = 0.0", "gain", "must be in (0, 1]"),
        ("gain = 1.5", "gain", "must be in (0, 1]"),
        ("cutoff_hz = 6000.0", "cutoff_hz", "below half the sample rate"),
        ("cutoff_hz = -1.0", "cutoff_hz", "must be a finite number > 0"),
        ("dob_bandwidth_hz = 0.0", "dob_bandwidth_hz", "must be a finite number > 0"),
        ("start_s = -1.0", "start_s", "must be a time >= 0 s"),
        ("limit_um = 0.0", "limit_um", "must be a finite number > 0"),
        ("divergence_periods = 1", "divergence_periods", "at least 2 periods"),
        ("gian = 0.3", "gian", "unknown field"),
    ] {
        let err = parse(Path::new("x.toml"), &learning(body)).unwrap_err().to_string();
        assert!(err.contains(&format!("controller.learning.{key}")) && err.contains(says), "{body}: {err}");
    }
    // A kind without the feedforward.
    let t = learning("").replacen("kind = \"hobdob\"", "kind = \"pid\"", 1);
    let err = parse(Path::new("x.toml"), &t).unwrap_err().to_string();
    assert!(err.contains("controller.learning.enabled") && err.contains("works with hob and hobdob"), "{err}");
    // π Hz never repeats in whole samples: refused at that scenario's `sine`, with its line.
    let t = learning("").replacen("amplitude_um = 0.2, frequency_hz = 100.0", "amplitude_um = 0.2, frequency_hz = 3.14159", 1);
    let err = parse(Path::new("x.toml"), &t).unwrap_err().to_string();
    let line = t.lines().position(|l| l.contains("name = \"100hz\"")).unwrap() + 1;
    assert!(
        err.contains("scenario[1].sine") && err.contains("\"100hz\" cannot be learned") && err.contains("not periodic in samples"),
        "{err}"
    );
    assert!((line..line + 8).any(|l| err.contains(&format!(":{l}"))), "the scenario's line ({line}…): {err}");
    // A scenario's own gain and cut-off are checked whether or not learning is on.
    let t = text("default.toml").replacen("fade_in_s = 0.02", "fade_in_s = 0.02\nlearning = { gain = 2.0 }", 1);
    let err = parse(Path::new("x.toml"), &t).unwrap_err().to_string();
    assert!(err.contains("scenario[1].learning.gain") && err.contains("must be in (0, 1]"), "{err}");
}
