//! `model.toml`: an identified model in the configuration's own `[model]` tables, with a comment
//! header saying how and when it was identified, so that a user can paste it into a configuration,
//! pass it to `galfenol experiment --model`, or apply it live (`galfenol apply`). Text only.
//! Provenance comes from the user (the command line, paths): each line is escaped
//! ([`galfenol_trace::durable::one_line`]), so that no newline or control character in it can
//! end the comment and inject TOML.

use crate::identify::Identification;
use crate::stage::PARAMETER_NAMES;
use std::fmt::Write;

/// A residual above this many times the noise gets a warning.
pub const RESIDUAL_WARNING_FACTOR: f64 = 3.0;

/// The file's text; `provenance` lines (the command, the date, the data) go into the header.
pub fn model_toml(id: &Identification, provenance: &[String]) -> String {
    let m = &id.model;
    let mut s = String::new();
    let _ = writeln!(s, "# Identified by `galfenol identify` (DESIGN §10).");
    for line in provenance {
        let _ = writeln!(s, "# {}", galfenol_trace::durable::one_line(line));
    }
    let _ = writeln!(s, "# b0 and alpha are held at the configured values (the chain's two free scales); the rest was fitted.");
    let a = &id.amplifier;
    let _ = writeln!(
        s,
        "# Amplifier from u -> I: K1 = {} ± {} A/V, tau = {} ± {} s, delay {:.1} µs (95 %).",
        a.gain_a_per_v.value,
        a.gain_a_per_v.half_width_95,
        a.time_constant_s.value,
        a.time_constant_s.half_width_95,
        a.delay_s.value * 1e6
    );
    let _ = writeln!(s, "# Output-error fit, 95 % intervals:");
    for (name, e) in PARAMETER_NAMES.iter().zip(&id.stage.estimates) {
        let _ = writeln!(s, "#   {name:12} = {:<24} ± {:.3e}", e.value, e.half_width_95);
    }
    let _ = writeln!(
        s,
        "# Residual rms: {:.3} nm fitted ({:.3} nm with the start model){}.",
        id.stage.residual_rms_m * 1e9,
        id.start_residual_rms_m * 1e9,
        id.validation_rms_m.map_or(String::new(), |(a, b)| format!(
            "; held-out {:.3} nm ({:.3} nm with the start model)",
            b * 1e9,
            a * 1e9
        ))
    );
    if let Some(noise) = id.noise_rms_m {
        let _ = writeln!(s, "# Measurement noise from the repeated periods: {:.3} nm rms.", noise * 1e9);
        if id.residual_at_noise(RESIDUAL_WARNING_FACTOR) == Some(false) {
            let _ = writeln!(
                s,
                "# WARNING: the fitted residual is {:.0}x the noise: the fit did not reach this stage (start closer) or the stage has structure the model lacks.",
                id.stage.residual_rms_m / noise
            );
        }
    }
    let _ = writeln!(s);
    let _ = writeln!(s, "[model.amplifier]");
    let _ = writeln!(s, "gain_a_per_v = {:?}", m.amplifier.gain_a_per_v);
    let _ = writeln!(s, "time_constant_s = {:?}", m.amplifier.time_constant_s);
    let _ = writeln!(s);
    let _ = writeln!(s, "[model.hysteresis]");
    let h = &m.hysteresis;
    for (k, v) in [
        ("k_l_n_per_a", h.k_l_n_per_a),
        ("k_h_n_per_a", h.k_h_n_per_a),
        ("alpha", h.alpha),
        ("beta", h.beta),
        ("gamma", h.gamma),
        ("n", h.n),
    ] {
        let _ = writeln!(s, "{k} = {v:?}");
    }
    let _ = writeln!(s);
    let _ = writeln!(s, "[model.mechanics]");
    let _ = writeln!(s, "b0 = {:?}", m.mechanics.b0);
    let _ = writeln!(s, "a1 = {:?}", m.mechanics.a1);
    let _ = writeln!(s, "a0 = {:?}", m.mechanics.a0);
    s
}
