//! `[[scenario]]`: the runs in file order (DESIGN §6), each a reference (position sines, or a
//! `[scenario.reference]` of kind triangle, moves or file) with a fade-in, a duration, an error
//! window, a twin and optionally a disturbance, both by name.
//!
//! Checks each scenario and builds it from the validated twins and disturbances; it never changes
//! a twin beyond giving it the scenario's disturbance. A file reference's points come in already
//! read (see [`crate::reference_file`]); nothing here reads a file.

use super::checker::Checker;
use super::config::Scenario;
use crate::location::KeyPath;
use crate::raw::RawScenario;
use crate::raw::{RawPositionSine, RawReference};
use crate::reference_file::Points;
use galfenol_control::reference::{Envelope, MAX_SINES, Move, MoveLimits, Moves, Samples, Shape, Sines, Triangle};
use galfenol_control::{Reference, Sine};
use galfenol_twin::TwinParams;
use std::collections::{BTreeMap, BTreeSet};

/// The points of every `file` reference, by scenario index, as read (or why they could not be).
pub type ReferenceFiles = BTreeMap<usize, Result<Points, String>>;

/// The scenarios at sample rate `fs_hz`, in file order, at least one. A scenario naming a twin
/// that does not exist is left out: that problem is recorded, its disturbance is not checked.
pub(super) fn check(
    c: &mut Checker,
    key: &KeyPath,
    raw: &[RawScenario],
    fs_hz: f64,
    twins: &BTreeMap<String, TwinParams>,
    disturbances: &BTreeMap<String, Sines>,
    files: &ReferenceFiles,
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
        let reference = reference(c, &key, s, fs_hz, files.get(&i));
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
            allow_clamping: s.allow_clamping,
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

/// x_d(t) in m: the scenario's sines, or its `[scenario.reference]`, with the fade-in.
fn reference(c: &mut Checker, key: &KeyPath, s: &RawScenario, fs_hz: f64, file: Option<&Result<Points, String>>) -> Reference {
    let fade_in_s = if s.fade_in_s.is_finite() { s.fade_in_s.max(0.0) } else { 0.0 };
    let shape = match (&s.reference, s.sine.is_empty()) {
        (Some(_), false) => {
            c.fail(key.key("sine"), "give either `sine` (a sum of sines) or a [scenario.reference] of another kind, not both");
            None
        }
        (None, true) => {
            c.fail(
                key.key("sine"),
                "a reference needs at least one [[scenario.sine]] (or a [scenario.reference] of kind triangle, moves or file)",
            );
            None
        }
        (None, false) => sines(c, key, &s.sine, fs_hz).map(Shape::Sines),
        (Some(r), true) => other_kind(c, &key.key("reference"), r, s.duration_s, file),
    };
    shape.and_then(|shape| Reference::new(shape, fade_in_s).ok()).unwrap_or_else(Reference::zero)
}

/// 1 to `MAX_SINES` sines (amplitudes in µm), each below Nyquist, each with an optional envelope.
fn sines(c: &mut Checker, key: &KeyPath, raw: &[RawPositionSine], fs_hz: f64) -> Option<Sines> {
    if raw.len() > MAX_SINES {
        c.fail(key.key("sine"), format!("{} sines given, at most {MAX_SINES} are supported", raw.len()));
    }
    let mut components = Vec::new();
    for (j, sine) in raw.iter().enumerate().take(MAX_SINES) {
        let k = key.key("sine").index(j);
        c.finite(k.key("amplitude_um"), sine.amplitude_um);
        c.non_negative(k.key("frequency_hz"), sine.frequency_hz);
        c.frequency_below_nyquist(k.key("frequency_hz"), sine.frequency_hz, fs_hz, "a reference frequency");
        c.finite(k.key("phase_rad"), sine.phase_rad);
        let envelope = match (sine.start_s, sine.end_s, sine.ramp_s) {
            (None, None, None) => None,
            (_, _, None) => {
                c.fail(k.key("ramp_s"), "an envelope (start_s or end_s) needs ramp_s, the length of its smooth rise and fall in s");
                None
            }
            (start, end, Some(ramp_s)) => {
                let start_s = start.unwrap_or(0.0);
                let end_s = end.unwrap_or(f64::INFINITY);
                c.positive(k.key("ramp_s"), ramp_s);
                c.non_negative(k.key("start_s"), start_s);
                if end.is_some_and(|e| !e.is_finite()) {
                    c.fail(k.key("end_s"), format!("must be a finite number (leave it out for no end), got {end_s}"));
                }
                if ramp_s.is_finite() && start_s.is_finite() && end_s - start_s < 2.0 * ramp_s {
                    c.fail(
                        k.key("end_s"),
                        format!("the envelope from {start_s} s to {end_s} s is shorter than its two ramps (2 × {ramp_s} s)"),
                    );
                }
                Some(Envelope { start_s, end_s, ramp_s })
            }
        };
        components
            .push((Sine { amplitude: sine.amplitude_um * 1e-6, frequency_hz: sine.frequency_hz, phase_rad: sine.phase_rad }, envelope));
    }
    Sines::with_envelopes(&components).ok()
}

/// The keys each kind takes, for the refusal of a key that belongs to another.
const TRIANGLE_KEYS: &[&str] = &["amplitude_um", "frequency_hz", "offset_um", "turnaround_fraction"];
const MOVES_KEYS: &[&str] = &["start_s", "velocity_um_per_s", "acceleration_um_per_s2", "jerk_um_per_s3", "move"];
const FILE_KEYS: &[&str] = &["path", "time_column", "column", "position_unit", "max_gap_s"];

/// The keys of `r` that are set, by name.
fn given(r: &RawReference) -> Vec<&'static str> {
    let set = [
        ("amplitude_um", r.amplitude_um.is_some()),
        ("frequency_hz", r.frequency_hz.is_some()),
        ("offset_um", r.offset_um.is_some()),
        ("turnaround_fraction", r.turnaround_fraction.is_some()),
        ("start_s", r.start_s.is_some()),
        ("velocity_um_per_s", r.velocity_um_per_s.is_some()),
        ("acceleration_um_per_s2", r.acceleration_um_per_s2.is_some()),
        ("jerk_um_per_s3", r.jerk_um_per_s3.is_some()),
        ("move", !r.moves.is_empty()),
        ("path", r.path.is_some()),
        ("time_column", r.time_column.is_some()),
        ("column", r.column.is_some()),
        ("position_unit", r.position_unit.is_some()),
        ("max_gap_s", r.max_gap_s.is_some()),
    ];
    set.iter().filter(|(_, on)| *on).map(|(name, _)| *name).collect()
}

/// A value that `kind` requires, or the problem recorded.
fn required(c: &mut Checker, key: &KeyPath, kind: &str, name: &str, value: Option<f64>) -> f64 {
    value.unwrap_or_else(|| {
        c.fail(key.key(name), format!("a {kind} reference needs `{name}`"));
        f64::NAN
    })
}

/// The unit names of a file's position column, in m.
pub(crate) const POSITION_UNITS: &[(&str, f64)] = &[("m", 1.0), ("um", 1e-6), ("nm", 1e-9)];

/// Default largest gap between a file's rows, s.
pub(crate) const DEFAULT_MAX_GAP_S: f64 = 0.01;

/// `triangle`, `moves` or `file`.
fn other_kind(c: &mut Checker, key: &KeyPath, r: &RawReference, duration_s: f64, file: Option<&Result<Points, String>>) -> Option<Shape> {
    let own: &[&str] = match r.kind.as_str() {
        "triangle" => TRIANGLE_KEYS,
        "moves" => MOVES_KEYS,
        "file" => FILE_KEYS,
        "sines" => {
            c.fail(key.key("kind"), "a sum of sines is the scenario's own `sine` array ([[scenario.sine]]), not a [scenario.reference]");
            return None;
        }
        other => {
            c.fail(key.key("kind"), format!("unknown reference kind \"{other}\"; expected \"triangle\", \"moves\" or \"file\""));
            return None;
        }
    };
    for name in given(r) {
        if !own.contains(&name) {
            c.fail(key.key(name), format!("`{name}` does not apply to a {} reference (its keys: {})", r.kind, own.join(", ")));
        }
    }
    match r.kind.as_str() {
        "triangle" => {
            let amplitude_um = required(c, key, "triangle", "amplitude_um", r.amplitude_um);
            let frequency_hz = required(c, key, "triangle", "frequency_hz", r.frequency_hz);
            let rho = required(c, key, "triangle", "turnaround_fraction", r.turnaround_fraction);
            let offset_um = r.offset_um.unwrap_or(0.0);
            c.finite(key.key("amplitude_um"), amplitude_um);
            c.positive(key.key("frequency_hz"), frequency_hz);
            c.finite(key.key("offset_um"), offset_um);
            if r.turnaround_fraction.is_some() && !(rho > 0.0 && rho <= 1.0) {
                c.fail(
                    key.key("turnaround_fraction"),
                    format!("must be in (0, 1] (the fraction of each half-period spent turning), got {rho}"),
                );
            }
            Triangle::new(amplitude_um * 1e-6, frequency_hz, offset_um * 1e-6, rho).ok().map(Shape::Triangle)
        }
        "moves" => {
            let velocity = required(c, key, "moves", "velocity_um_per_s", r.velocity_um_per_s);
            let acceleration = required(c, key, "moves", "acceleration_um_per_s2", r.acceleration_um_per_s2);
            c.positive(key.key("velocity_um_per_s"), velocity);
            c.positive(key.key("acceleration_um_per_s2"), acceleration);
            if let Some(j) = r.jerk_um_per_s3 {
                c.positive(key.key("jerk_um_per_s3"), j);
            }
            let start_s = r.start_s.unwrap_or(0.0);
            c.non_negative(key.key("start_s"), start_s);
            if r.moves.is_empty() {
                c.fail(key.key("move"), "a moves reference needs at least one [[scenario.reference.move]] { target_um, dwell_s }");
            }
            let moves: Vec<Move> = r
                .moves
                .iter()
                .enumerate()
                .map(|(i, m)| {
                    c.finite(key.key("move").index(i).key("target_um"), m.target_um);
                    c.non_negative(key.key("move").index(i).key("dwell_s"), m.dwell_s);
                    Move { target_m: m.target_um * 1e-6, dwell_s: m.dwell_s }
                })
                .collect();
            let limits = MoveLimits {
                velocity_m_per_s: velocity * 1e-6,
                acceleration_m_per_s2: acceleration * 1e-6,
                jerk_m_per_s3: r.jerk_um_per_s3.map_or(f64::INFINITY, |j| j * 1e-6),
            };
            Moves::new(start_s, &moves, limits).ok().map(Shape::Moves)
        }
        _ => {
            if r.path.is_none() {
                c.fail(key.key("path"), "a file reference needs `path`, a CSV relative to this configuration file");
                return None;
            }
            if let Some(u) = &r.position_unit {
                c.choice(key.key("position_unit"), "position unit", u, POSITION_UNITS);
            }
            if let Some(g) = r.max_gap_s {
                c.positive(key.key("max_gap_s"), g);
            }
            let points = match file {
                Some(Ok(p)) => p,
                Some(Err(why)) => {
                    c.fail(key.key("path"), why.clone());
                    return None;
                }
                None => return None,
            };
            let span_s = points.times_s.last().copied().unwrap_or(0.0);
            if duration_s.is_finite() && duration_s > span_s {
                c.fail(
                    key.key("path"),
                    format!(
                        "the file covers {span_s} s but the scenario runs {duration_s} s (duration_s): extend the file or shorten the run"
                    ),
                );
            }
            match Samples::new(&points.times_s, &points.positions_m) {
                Ok(s) => Some(Shape::Samples(s)),
                Err(e) => {
                    c.fail(key.key("path"), e.to_string());
                    None
                }
            }
        }
    }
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
