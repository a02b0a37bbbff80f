//! Validation: every value of a [`RawConfig`] checked against its physical range and the others,
//! producing the [`Config`] the rest of the stack runs on.
//!
//! All problems are collected, not just the first, each with its key path, in the order of the
//! steps of [`validate`]: one module per top-level table of the file, then a last check that
//! everything validated also builds. Nothing here reads files, and a `Config` that exists is a
//! config that can run.

mod bus;
mod checker;
mod config;
mod controller;
mod daemon;
mod disturbance;
mod model;
mod plant_sim;
mod scenario;
mod twin;

pub use config::{Config, DaemonConfig, OverrunPolicy, PlantSimConfig, RecoveryPolicy, Scenario, TimingMode, WaitMode};
pub use plant_sim::{PlacementProblem, placement_problems};
pub use scenario::ReferenceFiles;
pub(crate) use scenario::{DEFAULT_MAX_GAP_S, POSITION_UNITS};

use crate::error::Problem;
use crate::location::KeyPath;
use crate::raw::RawConfig;
use checker::Checker;
use galfenol_control::{ControlLaw, ControlLawParams, ControllerKind, Reference};
use galfenol_twin::Twin;

/// Highest CPU number accepted in a file (machine checks come later, see [`crate::load_with`]).
pub const MAX_CPUS: usize = 1024;

/// Validate a parsed file.
pub fn validate(raw: &RawConfig, files: &ReferenceFiles, source_dir: &std::path::Path) -> Result<Config, Vec<Problem>> {
    let mut c = Checker::new();
    let root = KeyPath::root();
    family(&mut c, &root, &raw.family);
    let law = controller::check(&mut c, &root.key("controller"), &raw.controller);
    let model = model::check(&mut c, &root.key("model"), &raw.model);
    let controller = law.with_model(model);
    let disturbances = disturbance::check(&mut c, &root.key("disturbance"), &raw.disturbance);
    let twins = twin::check(&mut c, &root.key("twin"), &raw.twin, &controller);
    let scenarios =
        scenario::check(&mut c, &root.key("scenario"), &raw.scenario, raw.controller.sample_rate_hz, &twins, &disturbances, files);
    let instance = bus::check(&mut c, &root.key("bus"), &raw.bus);
    let daemon = daemon::check(&mut c, &root.key("daemon"), &raw.daemon);
    let plant_sim = plant_sim::check(
        &mut c,
        &root.key("plant_sim"),
        &raw.plant_sim,
        &daemon,
        controller.sample_period_s,
        raw.controller.command_limit_v,
    );
    c.stop_if_any()?;
    builds(&mut c, &root, &controller, &scenarios, &twins);
    c.stop_if_any()?;
    Ok(Config {
        family: raw.family.clone(),
        controller,
        scenarios,
        twins,
        instance,
        daemon,
        plant_sim,
        source_dir: source_dir.to_path_buf(),
    })
}

/// `family`, not empty.
fn family(c: &mut Checker, root: &KeyPath, family: &str) {
    if family.trim().is_empty() {
        c.fail(root.key("family"), "must not be empty");
    }
}

/// Last line of defence: everything validated must also construct (a filter that cannot be
/// discretized, a twin the simulator refuses): every controller kind, every scenario's twin.
fn builds(
    c: &mut Checker,
    root: &KeyPath,
    controller: &ControlLawParams,
    scenarios: &[Scenario],
    twins: &std::collections::BTreeMap<String, galfenol_twin::TwinParams>,
) {
    for kind in ControllerKind::ALL {
        if let Err(e) = ControlLaw::new(ControlLawParams { kind, learning: None, ..*controller }, Reference::zero()) {
            c.fail(root.key("controller"), format!("the {kind} controller cannot be built: {e}"));
        }
    }
    // Learning needs every scenario's reference exactly periodic in samples (DESIGN §9).
    if let Some(p) = controller.learning {
        for (i, s) in scenarios.iter().enumerate() {
            let key = root.key("scenario").index(i);
            let p = s.law_params(ControlLawParams { learning: Some(p), ..*controller }).learning.expect("learning");
            use galfenol_control::learning::{LearningError, LearningState};
            if let Err(e) = LearningState::new(&s.reference, controller.sample_period_s, p) {
                let at = match e {
                    LearningError::Gain(_) if s.learning_gain.is_some() => key.key("learning").key("gain"),
                    LearningError::Cutoff { .. } if s.learning_cutoff_hz.is_some() => key.key("learning").key("cutoff_hz"),
                    LearningError::NotPeriodic { .. } | LearningError::Constant | LearningError::Kind(_) => {
                        key.key(if s.reference.as_sines().is_some() { "sine" } else { "reference" })
                    }
                    _ => root.key("controller").key("learning"),
                };
                c.fail(at, format!("scenario \"{}\" cannot be learned ([controller.learning] enabled = true): {e}", s.name));
            }
        }
    }
    for (i, s) in scenarios.iter().enumerate() {
        if let Err(e) = Twin::new(s.twin.clone()) {
            c.fail(root.key("scenario").index(i).key("twin"), e.to_string());
        }
    }
    for (name, t) in twins {
        if let Err(e) = Twin::new(t.clone()) {
            c.fail(root.key("twin").key(name), e.to_string());
        }
    }
}
