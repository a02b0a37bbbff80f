//! What an identification run recorded, sample by sample: the command the DAC applied, the
//! measured displacement and, where the samples carry them, the amplifier current and the
//! noise-free displacement (a twin's ground truth, for checks only: the fits never read it).
//!
//! Also plays a [`Program`] into a twin in-process, the way the `excite` controller plays it into
//! the real processes. Pure: no files, no clock.

use crate::program::Program;
use galfenol_twin::{Twin, TwinError, TwinParams};

/// One identification run.
#[derive(Debug, Clone, PartialEq)]
pub struct Record {
    pub sample_period_s: f64,
    /// u_c[k], the command after the clamp, V.
    pub command_v: Vec<f64>,
    /// y[k], the measured displacement, m (sampled at t_k, before u_c[k] acts).
    pub displacement_m: Vec<f64>,
    /// I(t_k) in A, when the samples carry the current.
    pub current_a: Option<Vec<f64>>,
    /// The noise-free displacement, when known (a twin).
    pub true_displacement_m: Option<Vec<f64>>,
}

impl Record {
    pub fn len(&self) -> usize {
        self.command_v.len()
    }

    pub fn is_empty(&self) -> bool {
        self.command_v.is_empty()
    }
}

/// Play `program` into a twin built from `twin`, open loop, the command clamped at the program's
/// limit (the twin's DAC clamps again at its own).
pub fn run_on_twin(program: &Program, twin: TwinParams) -> Result<Record, TwinError> {
    let mut twin = Twin::new(twin)?;
    let n = program.command_v.len();
    let mut record = Record {
        sample_period_s: program.sample_period_s,
        command_v: Vec::with_capacity(n),
        displacement_m: Vec::with_capacity(n),
        current_a: Some(Vec::with_capacity(n)),
        true_displacement_m: Some(Vec::with_capacity(n)),
    };
    for &u in &program.command_v {
        let m = twin.measurement();
        let u_c = u.clamp(-program.limit_v, program.limit_v);
        twin.advance(u_c);
        record.command_v.push(u_c);
        record.displacement_m.push(m.displacement_m);
        if let Some(c) = record.current_a.as_mut() {
            c.push(m.current_a);
        }
        if let Some(t) = record.true_displacement_m.as_mut() {
            t.push(m.true_displacement_m);
        }
    }
    Ok(record)
}
