//! `[model]`: the controller's nominal model of the stage (DESIGN §3), and the checks of its three
//! parts (amplifier, Bouc-Wen hysteresis, mechanics) that a `[twin.*]` overriding a part shares.
//!
//! Checks and builds parameters only; whether the law built from them discretizes is the last
//! step of [`validate`](super::validate).

use super::checker::Checker;
use crate::location::KeyPath;
use crate::raw::{RawAmplifier, RawHysteresis, RawMechanics, RawModel};
use galfenol_control::{AmplifierParams, BoucWenParams, MechanicsParams, NominalModel};

pub(super) fn check(c: &mut Checker, key: &KeyPath, m: &RawModel) -> NominalModel {
    NominalModel {
        amplifier: amplifier(c, &key.key("amplifier"), &m.amplifier),
        hysteresis: hysteresis(c, &key.key("hysteresis"), &m.hysteresis),
        mechanics: mechanics(c, &key.key("mechanics"), &m.mechanics),
    }
}

/// Eq. (2): the amplifier K1/(1 + τ s), gain and time constant > 0.
pub(super) fn amplifier(c: &mut Checker, key: &KeyPath, a: &RawAmplifier) -> AmplifierParams {
    c.positive(key.key("gain_a_per_v"), a.gain_a_per_v);
    c.positive(key.key("time_constant_s"), a.time_constant_s);
    AmplifierParams { gain_a_per_v: a.gain_a_per_v, time_constant_s: a.time_constant_s }
}

/// Eq. (5): the Bouc-Wen parameters, finite, K_l and n > 0, with a bounded loop.
pub(super) fn hysteresis(c: &mut Checker, key: &KeyPath, h: &RawHysteresis) -> BoucWenParams {
    c.positive(key.key("k_l_n_per_a"), h.k_l_n_per_a);
    c.finite(key.key("k_h_n_per_a"), h.k_h_n_per_a);
    c.finite(key.key("alpha"), h.alpha);
    c.finite(key.key("beta"), h.beta);
    c.finite(key.key("gamma"), h.gamma);
    c.positive(key.key("n"), h.n);
    // A bounded loop needs β − γ > 0 for α < 0 (DESIGN §2), β + γ > 0 for α > 0 (the mirror).
    let margin = if h.alpha < 0.0 { h.beta - h.gamma } else { h.beta + h.gamma };
    if h.alpha != 0.0 && margin.is_finite() && margin <= 0.0 {
        c.fail(
            key.key("beta"),
            format!(
                "the Bouc-Wen loop is unbounded: with alpha = {} need beta {} gamma > 0, got {}",
                h.alpha,
                if h.alpha < 0.0 { "-" } else { "+" },
                margin
            ),
        );
    }
    BoucWenParams { k_l_n_per_a: h.k_l_n_per_a, k_h_n_per_a: h.k_h_n_per_a, alpha: h.alpha, beta: h.beta, gamma: h.gamma, n: h.n }
}

/// Eq. (13): the mechanics b0/(s² + a1 s + a0), every coefficient > 0.
pub(super) fn mechanics(c: &mut Checker, key: &KeyPath, m: &RawMechanics) -> MechanicsParams {
    c.positive(key.key("b0"), m.b0);
    c.positive(key.key("a1"), m.a1);
    c.positive(key.key("a0"), m.a0);
    MechanicsParams { b0: m.b0, a1: m.a1, a0: m.a0 }
}
