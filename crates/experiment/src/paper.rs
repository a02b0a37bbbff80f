//! Reference values to print beside our results: the paper's Table 2 (hardware) and DESIGN §7's
//! reference simulation of this design on the twin.
//!
//! Data only.

use galfenol_control::ControllerKind;

/// Table 2 of the paper (hardware), max tracking error in µm, for the paper family.
pub fn table_2_um(family: &str, scenario: &str, controller: ControllerKind) -> Option<f64> {
    if family != "paper" {
        return None;
    }
    let (hob, hobdob) = match scenario {
        "1hz" => (0.082, 0.049),
        "100hz" => (0.125, 0.056),
        "nonperiodic" => (0.131, 0.052),
        "nonperiodic+disturbance" => (0.259, 0.059),
        _ => return None,
    };
    match controller {
        ControllerKind::Hob => Some(hob),
        ControllerKind::HobDob => Some(hobdob),
        _ => None,
    }
}

/// DESIGN §7: the reference simulation on the twin, noise-free, max error in µm (paper family).
pub fn reference_simulation_noise_free_um(family: &str, scenario: &str, controller: ControllerKind) -> Option<f64> {
    if family != "paper" {
        return None;
    }
    let (hob, hobdob) = match scenario {
        "1hz" => (0.07446, 0.00030),
        "100hz" => (0.11743, 0.04750),
        "nonperiodic" => (0.10371, 0.01708),
        "nonperiodic+disturbance" => (0.24519, 0.02496),
        _ => return None,
    };
    match controller {
        ControllerKind::Hob => Some(hob),
        ControllerKind::HobDob => Some(hobdob),
        _ => None,
    }
}

/// DESIGN §7: the reference simulation on the twin with 2 nm noise, max error in µm (paper family).
pub fn reference_simulation_noisy_um(family: &str, scenario: &str, controller: ControllerKind) -> Option<f64> {
    if family != "paper" {
        return None;
    }
    let (hob, hobdob) = match scenario {
        "1hz" => (0.081, 0.009),
        "100hz" => (0.122, 0.055),
        "nonperiodic" => (0.106, 0.022),
        "nonperiodic+disturbance" => (0.247, 0.029),
        _ => return None,
    };
    match controller {
        ControllerKind::Hob => Some(hob),
        ControllerKind::HobDob => Some(hobdob),
        _ => None,
    }
}

/// DESIGN §9's reference figures for learning control on the lab twin with 2 nm noise (Python,
/// Q4 f_b 200 Hz, γ 0.3; hobdob): (measured max, true max) in µm and command noise in V rms over
/// the scored periods, for family `lab-learning` (config/learning.toml).
pub fn learning_reference(family: &str, scenario: &str, controller: ControllerKind) -> Option<(f64, f64, f64)> {
    if family != "lab-learning" || controller != ControllerKind::HobDob {
        return None;
    }
    match scenario {
        "100hz" => Some((0.0085, 0.0020, 0.08)),
        "1hz" => Some((0.0089, 0.0013, 0.40)),
        _ => None,
    }
}
