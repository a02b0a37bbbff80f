//! `[twin.NAME]`: the digital twins (DESIGN §5), each the nominal model with the parts it
//! overrides and the effects it adds (structural mode, transport delay, substeps, DAC, noise).
//!
//! Checks values and their relation to the sample period; a twin gets its disturbance from the
//! scenario that runs it, and whether it builds is the last step of [`validate`](super::validate).

use super::checker::Checker;
use super::model;
use crate::location::KeyPath;
use crate::raw::RawTwin;
use galfenol_control::{ControlLawParams, Sines};
use galfenol_twin::{StructuralMode, TwinParams};
use std::collections::BTreeMap;

/// Every twin of the file by name (each one present, with no disturbance yet), for the law
/// `controller` (its model, sample period and command limit are the defaults).
pub(super) fn check(
    c: &mut Checker,
    key: &KeyPath,
    raw: &BTreeMap<String, RawTwin>,
    controller: &ControlLawParams,
) -> BTreeMap<String, TwinParams> {
    raw.iter().map(|(name, t)| (name.clone(), twin(c, &key.key(name), t, controller))).collect()
}

fn twin(c: &mut Checker, key: &KeyPath, t: &RawTwin, controller: &ControlLawParams) -> TwinParams {
    let nominal = &controller.model;
    let sample_period_s = controller.sample_period_s;
    let amplifier = t.amplifier.as_ref().map_or(nominal.amplifier, |a| model::amplifier(c, &key.key("amplifier"), a));
    let hysteresis = t.hysteresis.as_ref().map_or(nominal.hysteresis, |h| model::hysteresis(c, &key.key("hysteresis"), h));
    let mechanics = t.mechanics.as_ref().map_or(nominal.mechanics, |m| model::mechanics(c, &key.key("mechanics"), m));
    let structural_mode = t.structural_mode.map(|m| {
        let mk = key.key("structural_mode");
        c.positive(mk.key("frequency_hz"), m.frequency_hz);
        c.non_negative(mk.key("damping"), m.damping);
        StructuralMode { frequency_hz: m.frequency_hz, damping: m.damping }
    });
    c.non_negative(key.key("transport_delay_s"), t.transport_delay_s);
    if t.transport_delay_s.is_finite() && t.transport_delay_s >= sample_period_s {
        c.fail(
            key.key("transport_delay_s"),
            format!("must be shorter than the sample period ({sample_period_s} s), got {}", t.transport_delay_s),
        );
    }
    c.positive(key.key("max_substep_s"), t.max_substep_s);
    if t.max_substep_s.is_finite() && t.max_substep_s > sample_period_s {
        c.fail(key.key("max_substep_s"), format!("must not exceed the sample period ({sample_period_s} s), got {}", t.max_substep_s));
    }
    if t.max_substep_s.is_finite() && t.max_substep_s > 0.0 && t.max_substep_s < sample_period_s / 1000.0 {
        c.fail(key.key("max_substep_s"), format!("more than 1000 substeps per sample ({} s) is not supported", t.max_substep_s));
    }
    let dac_limit_v = t.dac_limit_v.unwrap_or(controller.command_limit_v);
    if t.dac_limit_v.is_some() {
        c.positive(key.key("dac_limit_v"), dac_limit_v);
    }
    c.non_negative(key.key("sensor_noise_rms_m"), t.sensor_noise_rms_m);
    TwinParams {
        sample_period_s,
        amplifier,
        hysteresis,
        mechanics,
        structural_mode,
        transport_delay_s: t.transport_delay_s,
        max_substep_s: t.max_substep_s,
        dac_limit_v,
        disturbance_v: Sines::zero(),
        sensor_noise_rms_m: t.sensor_noise_rms_m,
        seed: t.seed,
    }
}
