//! Issue 6 item 5: a table of bad configurations, each with the key it must name and words the
//! reason must contain. Every case must fail with a located message, never a panic.

use galfenol_settings::parse;
use std::path::Path;

fn lab() -> String {
    std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/default.toml")).unwrap()
}

/// (what the case is, replace `from` by `to`, the key the error must name, a phrase it must contain)
const CASES: &[(&str, &str, &str, &str, &str)] = &[
    ("unknown key", "hob_substeps = 2", "hob_substeps = 2\nhob_substepz = 2", "controller.hob_substepz", "unknown field"),
    ("unknown table", "[bus]", "[buss]\n[bus]", "buss", "unknown field"),
    ("wrong type: string for number", "bandwidth_hz = 600.0", "bandwidth_hz = \"600\"", "controller.dob.bandwidth_hz", "invalid type"),
    ("wrong type: number for string", "kind = \"hobdob\"", "kind = 3", "controller.kind", "invalid type"),
    ("wrong type: bool", "observer_anti_windup = true", "observer_anti_windup = 1", "controller.observer_anti_windup", "invalid type"),
    ("unknown controller", "kind = \"hobdob\"", "kind = \"lqr\"", "controller.kind", "unknown controller"),
    ("unknown Q filter", "q_filter = \"fourth_order\"", "q_filter = \"sixth_order\"", "controller.dob.q_filter", "unknown Q filter"),
    ("f_s <= 2 f_b", "sample_rate_hz = 10000.0", "sample_rate_hz = 1000.0", "controller.dob.bandwidth_hz", "half the sample rate"),
    ("negative sample rate", "sample_rate_hz = 10000.0", "sample_rate_hz = -1.0", "controller.sample_rate_hz", "> 0"),
    ("zero command limit", "command_limit_v = 10.0", "command_limit_v = 0.0", "controller.command_limit_v", "> 0"),
    ("zero damping", "damping = 0.8", "damping = 0.0", "controller.dob.damping", "> 0"),
    ("too many substeps", "hob_substeps = 2", "hob_substeps = 100", "controller.hob_substeps", "between 1 and 64"),
    ("slope floor > 1", "slope_floor_fraction = 0.05", "slope_floor_fraction = 2.0", "controller.slope_floor_fraction", "(0, 1]"),
    (
        "derivative cutoff with 4th order",
        "back_calculation = false",
        "back_calculation = false\nderivative_cutoff_hz = 2000.0",
        "controller.dob.derivative_cutoff_hz",
        "only applies",
    ),
    ("PID roll-off above Nyquist", "rolloff_hz = 1000.0", "rolloff_hz = 6000.0", "controller.pid.rolloff_hz", "half the sample rate"),
    ("non-positive tau", "time_constant_s = 1.5e-3", "time_constant_s = 0.0", "model.amplifier.time_constant_s", "> 0"),
    ("non-positive n", "n = 1.12", "n = 0.0", "model.hysteresis.n", "> 0"),
    ("unbounded Bouc-Wen loop", "beta = 0.31", "beta = -0.2", "model.hysteresis.beta", "unbounded"),
    ("negative mechanics", "a0 = 9.57e4", "a0 = -9.57e4", "model.mechanics.a0", "> 0"),
    (
        "delay beyond the period",
        "transport_delay_s = 20e-6",
        "transport_delay_s = 2e-4",
        "twin.stage.transport_delay_s",
        "shorter than the sample period",
    ),
    ("substep beyond the period", "max_substep_s = 25e-6", "max_substep_s = 1e-3", "twin.stage.max_substep_s", "must not exceed"),
    ("negative noise", "sensor_noise_rms_m = 2e-9", "sensor_noise_rms_m = -2e-9", "twin.stage.sensor_noise_rms_m", ">= 0"),
    (
        "window outside the duration",
        "error_window_s = [1.0, 3.0]",
        "error_window_s = [1.0, 4.0]",
        "scenario[0].error_window_s",
        "<= duration_s",
    ),
    ("window reversed", "error_window_s = [1.0, 3.0]", "error_window_s = [2.0, 1.0]", "scenario[0].error_window_s", "start < end"),
    ("fade-in longer than the run", "fade_in_s = 0.5", "fade_in_s = 5.0", "scenario[0].fade_in_s", "longer than the scenario"),
    ("duplicate scenario names", "name = \"100hz\"", "name = \"1hz\"", "scenario[1].name", "duplicate scenario name"),
    ("scenario name with a slash", "name = \"100hz\"", "name = \"100/hz\"", "scenario[1].name", "may only use"),
    ("unknown twin", "twin = \"stage\"", "twin = \"stg\"", "scenario[0].twin", "no [twin.stg]"),
    (
        "unknown disturbance",
        "disturbance = \"function_generator\"",
        "disturbance = \"fgen\"",
        "scenario[3].disturbance",
        "no [disturbance.fgen]",
    ),
    (
        "reference above Nyquist",
        "{ amplitude_um = 0.2, frequency_hz = 100.0, phase_rad = 0.0 }",
        "{ amplitude_um = 0.2, frequency_hz = 6000.0, phase_rad = 0.0 }",
        "scenario[1].sine[0].frequency_hz",
        "half the sample rate",
    ),
    (
        "empty reference",
        "sine = [\n    { amplitude_um = 1.5, frequency_hz = 1.0, phase_rad = 0.0 },\n]",
        "sine = []",
        "scenario[0].sine",
        "at least one",
    ),
    ("priority out of range", "priority = 80", "priority = 0", "daemon.priority", "1 to 99"),
    ("simulator priority above the daemon's on its CPU", "priority = 70", "priority = 90", "plant_sim.priority", "below the daemon's"),
    ("unknown timing mode", "mode = \"realtime\"", "mode = \"fast\"", "daemon.mode", "unknown mode"),
    ("unknown overrun policy", "overrun_policy = \"skip\"", "overrun_policy = \"drop\"", "daemon.overrun_policy", "unknown policy"),
    ("CPU beyond the supported", "helper_cpus = [0]", "helper_cpus = [5000]", "daemon.helper_cpus[0]", "beyond"),
    ("no helper CPU", "helper_cpus = [0]", "helper_cpus = []", "daemon.helper_cpus", "at least one"),
    ("bad instance name", "instance = \"galfenol\"", "instance = \"lab 1\"", "bus.instance", "letters, digits"),
    (
        "FIFO spinner on the daemon's CPU",
        "wait = \"event\"\nspin_budget_us",
        "wait = \"spin\"\nspin_budget_us",
        "plant_sim.wait",
        "livelocks",
    ),
    ("zero misses ceiling", "max_consecutive_misses = 20", "max_consecutive_misses = 0", "daemon.max_consecutive_misses", "at least 1"),
    (
        "zero bad-sample ceiling",
        "max_consecutive_bad_samples = 10",
        "max_consecutive_bad_samples = 0",
        "daemon.max_consecutive_bad_samples",
        "at least 1",
    ),
    (
        "negative displacement range",
        "max_abs_displacement_um = 100.0",
        "max_abs_displacement_um = -5.0",
        "daemon.max_abs_displacement_um",
        "positive",
    ),
    ("unknown recovery policy", "on_recovery = \"resume\"", "on_recovery = \"retry\"", "daemon.on_recovery", "unknown policy"),
    ("zero recovery ticks", "recovery_ticks = 100", "recovery_ticks = 0", "daemon.recovery_ticks", "at least 1"),
    ("ramp too long", "resume_ramp_ms = 50.0", "resume_ramp_ms = 1e9", "daemon.resume_ramp_ms", "0 to 60000"),
];

#[test]
fn every_bad_configuration_names_its_key_and_reason() {
    assert!(CASES.len() >= 30);
    let text = lab();
    for &(what, from, to, key, reason) in CASES {
        assert!(text.contains(from), "test bug ({what}): `{from}` is not in default.toml");
        let broken = text.replacen(from, to, 1);
        let result = std::panic::catch_unwind(|| parse(Path::new("config/broken.toml"), &broken));
        let err =
            result.unwrap_or_else(|_| panic!("{what}: parsing panicked")).err().unwrap_or_else(|| panic!("{what}: accepted")).to_string();
        assert!(err.starts_with("config/broken.toml:"), "{what}: no file/line: {err}");
        assert!(err.contains(&format!("key `{key}`")), "{what}: does not name `{key}`: {err}");
        assert!(err.contains(reason), "{what}: reason lacks \"{reason}\": {err}");
        let line = err.split(':').nth(1).and_then(|l| l.parse::<usize>().ok());
        assert!(line.is_some_and(|l| l >= 1), "{what}: no line number: {err}");
    }
}

#[test]
fn empty_and_garbage_files_fail_cleanly() {
    for (what, text) in
        [("empty", ""), ("binary", "\u{0}\u{1}\u{2}"), ("not toml", "this is = = not toml"), ("only a family", "family = \"x\"")]
    {
        let err = parse(Path::new("x.toml"), text).err().unwrap_or_else(|| panic!("{what}: accepted"));
        assert!(err.to_string().starts_with("x.toml"), "{what}: {err}");
    }
}
