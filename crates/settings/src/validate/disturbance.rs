//! `[disturbance.NAME]`: voltage sines added after the DAC, by name, for the scenarios that name
//! one.
//!
//! Checks each sine and builds the signal; whether a scenario names a disturbance that exists is
//! the scenario's check.

use super::checker::Checker;
use crate::location::KeyPath;
use crate::raw::RawDisturbance;
use galfenol_control::reference::MAX_SINES;
use galfenol_control::{Sine, Sines};
use std::collections::BTreeMap;

/// Every disturbance of the file by name (each one present, a broken one as zero).
pub(super) fn check(c: &mut Checker, key: &KeyPath, raw: &BTreeMap<String, RawDisturbance>) -> BTreeMap<String, Sines> {
    raw.iter().map(|(name, d)| (name.clone(), disturbance(c, &key.key(name), d))).collect()
}

/// At most `MAX_SINES` sines, each with a finite amplitude (V) and phase and a frequency >= 0.
fn disturbance(c: &mut Checker, key: &KeyPath, d: &RawDisturbance) -> Sines {
    if d.sine.len() > MAX_SINES {
        c.fail(key.key("sine"), format!("{} sines given, at most {MAX_SINES} are supported", d.sine.len()));
    }
    let mut sines = Vec::new();
    for (i, s) in d.sine.iter().enumerate().take(MAX_SINES) {
        let sk = key.key("sine").index(i);
        c.finite(sk.key("amplitude_v"), s.amplitude_v);
        c.non_negative(sk.key("frequency_hz"), s.frequency_hz);
        c.finite(sk.key("phase_rad"), s.phase_rad);
        sines.push(Sine { amplitude: s.amplitude_v, frequency_hz: s.frequency_hz, phase_rad: s.phase_rad });
    }
    Sines::new(&sines).unwrap_or_default()
}
