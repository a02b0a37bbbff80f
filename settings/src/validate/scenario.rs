//! `[[scenario]]`: the runs in file order (DESIGN §6), each a reference of position sines with a
//! fade-in, a duration, an error window, a twin and optionally a disturbance, both by name.
//!
//! Checks each scenario and builds it from the validated twins and disturbances; it never changes
//! a twin beyond giving it the scenario's disturbance.

use super::checker::Checker;
use super::config::Scenario;
use crate::location::KeyPath;
use crate::raw::RawScenario;
use galfenol_control::reference::MAX_SINES;
use galfenol_control::{Reference, Sine};
use galfenol_twin::TwinParams;
use std::collections::{BTreeMap, BTreeSet};

/// The scenarios at sample rate `fs_hz`, in file order, at least one. A scenario naming a twin
/// that does not exist is left out: that problem is recorded, its disturbance is not checked.
pub(super) fn check(
    c: &mut Checker,
    key: &KeyPath,
    raw: &[RawScenario],
    fs_hz: f64,
    twins: &BTreeMap<String, TwinParams>,
    disturbances: &BTreeMap<String, Reference>,
) -> Vec<Scenario> {
    if raw.is_empty() {
        c.fail(key.clone(), "the file defines no [[scenario]]; at least one is needed");
    }
    let mut names = BTreeSet::new();
    let mut scenarios = Vec::new();
    for (i, s) in raw.iter().enumerate() {
        let key = key.index(i);
        name(c, &key, &s.name, &mut names);
        timing(c, &key, s);
        let reference = reference(c, &key, s, fs_hz);
        if let Some(l) = &s.learning {
            if let Some(g) = l.gain
                && !(g.is_finite() && g > 0.0 && g <= 1.0)
            {
                c.fail(key.key("learning").key("gain"), format!("must be in (0, 1] (DESIGN §9 converges at 0.3), got {g}"));
            }
            if let Some(f) = l.cutoff_hz {
                c.positive(key.key("learning").key("cutoff_hz"), f);
                c.frequency_below_nyquist(key.key("learning").key("cutoff_hz"), f, fs_hz, "the learning filter's cut-off");
            }
        }
        let Some(mut twin) = named(c, &key.key("twin"), "twin", &s.twin, twins).cloned() else { continue };
        if let Some(dn) = &s.disturbance
            && let Some(d) = named(c, &key.key("disturbance"), "disturbance", dn, disturbances)
        {
            twin.disturbance_v = *d;
        }
        let ticks = (s.duration_s * fs_hz).round();
        scenarios.push(Scenario {
            name: s.name.clone(),
            twin_name: s.twin.clone(),
            disturbance_name: s.disturbance.clone(),
            reference,
            duration_s: s.duration_s,
            ticks: if ticks.is_finite() && ticks > 0.0 { ticks as u64 } else { 0 },
            error_window_s: s.error_window_s,
            twin,
            learning_gain: s.learning.and_then(|l| l.gain),
            learning_cutoff_hz: s.learning.and_then(|l| l.cutoff_hz),
        });
    }
    scenarios
}

/// Not empty, usable in a file name, not taken by an earlier scenario (`names`).
fn name(c: &mut Checker, key: &KeyPath, name: &str, names: &mut BTreeSet<String>) {
    if name.trim().is_empty() {
        c.fail(key.key("name"), "must not be empty");
    } else if !name.chars().all(|ch| ch.is_ascii_alphanumeric() || "-_+.".contains(ch)) {
        c.fail(key.key("name"), format!("\"{name}\" may only use letters, digits and - _ + . (it names output files)"));
    } else if !names.insert(name.to_owned()) {
        c.fail(key.key("name"), format!("duplicate scenario name \"{name}\""));
    }
}

/// Duration > 0, fade-in >= 0 and within it, error window within it.
fn timing(c: &mut Checker, key: &KeyPath, s: &RawScenario) {
    c.positive(key.key("duration_s"), s.duration_s);
    c.non_negative(key.key("fade_in_s"), s.fade_in_s);
    if s.fade_in_s.is_finite() && s.duration_s.is_finite() && s.fade_in_s > s.duration_s {
        c.fail(key.key("fade_in_s"), format!("fade-in {} s is longer than the scenario ({} s)", s.fade_in_s, s.duration_s));
    }
    let [w0, w1] = s.error_window_s;
    if !(w0.is_finite() && w1.is_finite() && 0.0 <= w0 && w0 < w1 && w1 <= s.duration_s) {
        c.fail(
            key.key("error_window_s"),
            format!("window [{w0}, {w1}] s must satisfy 0 <= start < end <= duration_s ({} s)", s.duration_s),
        );
    }
}

/// x_d(t) in m: 1 to `MAX_SINES` sines (amplitudes in µm), each below Nyquist, with the fade-in.
fn reference(c: &mut Checker, key: &KeyPath, s: &RawScenario, fs_hz: f64) -> Reference {
    if s.sine.is_empty() {
        c.fail(key.key("sine"), "a reference needs at least one [[scenario.sine]]");
    }
    if s.sine.len() > MAX_SINES {
        c.fail(key.key("sine"), format!("{} sines given, at most {MAX_SINES} are supported", s.sine.len()));
    }
    let mut sines = Vec::new();
    for (j, sine) in s.sine.iter().enumerate().take(MAX_SINES) {
        let k = key.key("sine").index(j);
        c.finite(k.key("amplitude_um"), sine.amplitude_um);
        c.non_negative(k.key("frequency_hz"), sine.frequency_hz);
        c.frequency_below_nyquist(k.key("frequency_hz"), sine.frequency_hz, fs_hz, "a reference frequency");
        c.finite(k.key("phase_rad"), sine.phase_rad);
        sines.push(Sine { amplitude: sine.amplitude_um * 1e-6, frequency_hz: sine.frequency_hz, phase_rad: sine.phase_rad });
    }
    Reference::new(&sines, if s.fade_in_s.is_finite() { s.fade_in_s.max(0.0) } else { 0.0 }).unwrap_or_else(|_| Reference::zero())
}

/// The `[table.name]` of `defined` a scenario names at `key`, or None with the problem recorded
/// ("no [twin.x] in this file (defined: a, b)").
fn named<'a, T>(c: &mut Checker, key: &KeyPath, table: &str, name: &str, defined: &'a BTreeMap<String, T>) -> Option<&'a T> {
    let found = defined.get(name);
    if found.is_none() {
        let known: Vec<&str> = defined.keys().map(String::as_str).collect();
        c.fail(
            key.clone(),
            format!("no [{table}.{name}] in this file (defined: {})", if known.is_empty() { "none".into() } else { known.join(", ") }),
        );
    }
    found
}
