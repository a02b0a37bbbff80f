//! The coupled twin of a stage with several axes (DESIGN §12): each axis a full §5 [`Twin`] of its
//! own (amplifier, Bouc-Wen, mechanics, mode, delay, noise with its own seed), and the sensors
//! seeing y_meas = C·y_own + n: every axis's own noise-free sensed displacement mixed by the
//! coupling C, then each sensor's own noise added.
//!
//! What "true" means here: an axis's true displacement is its row of C·y_own, the coupled
//! noise-free position at that sensor's point (what the stage really is there, DESIGN §12's "max
//! true error"); the axis's own motion before coupling is [`CoupledTwin::axis`]'s. With one axis
//! and C = I it is the single-axis twin bit for bit. No clock, no I/O; `advance` never allocates.

use crate::twin::{Measurement, Twin, TwinError, TwinParams};
use galfenol_control::coupling::{Coupling, MAX_AXES};

/// Why a coupled twin cannot be built or driven.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CoupledTwinError {
    /// The number of axes' twins is not the coupling's.
    #[error("{twins} axes' twins given for a coupling of {coupling} axes")]
    Axes { twins: usize, coupling: usize },
    /// One axis's twin was refused.
    #[error("axis {axis}: {source}")]
    Twin { axis: usize, source: TwinError },
    /// The axes do not share one sample period (one loop, one rate).
    #[error("axis {axis} has sample period {period_s} s, axis 0 has {first_s} s: every axis runs at one rate")]
    SamplePeriod { axis: usize, period_s: f64, first_s: f64 },
    /// `advance` was not given one command per axis.
    #[error("{given} commands given for {axes} axes")]
    Commands { given: usize, axes: usize },
}

/// N twins whose sensors are coupled by C.
#[derive(Debug, Clone)]
pub struct CoupledTwin {
    axes: Vec<Twin>,
    coupling: Coupling,
}

impl CoupledTwin {
    /// One twin per axis (in the coupling's order), mixed by `coupling`.
    pub fn new(axes: Vec<TwinParams>, coupling: Coupling) -> Result<Self, CoupledTwinError> {
        if axes.len() != coupling.axes() {
            return Err(CoupledTwinError::Axes { twins: axes.len(), coupling: coupling.axes() });
        }
        let first_s = axes[0].sample_period_s;
        if let Some((axis, p)) = axes.iter().enumerate().find(|(_, p)| p.sample_period_s != first_s) {
            return Err(CoupledTwinError::SamplePeriod { axis, period_s: p.sample_period_s, first_s });
        }
        let axes = axes
            .into_iter()
            .enumerate()
            .map(|(axis, p)| Twin::new(p).map_err(|source| CoupledTwinError::Twin { axis, source }))
            .collect::<Result<_, _>>()?;
        Ok(Self { axes, coupling })
    }

    pub fn axes(&self) -> usize {
        self.axes.len()
    }

    /// Axis `axis`'s own twin (its motion before coupling), if there is one.
    pub fn axis(&self, axis: usize) -> Option<&Twin> {
        self.axes.get(axis)
    }

    /// The true coupling C.
    pub fn coupling(&self) -> &Coupling {
        &self.coupling
    }

    /// The tick the next measurements belong to.
    pub fn tick(&self) -> u64 {
        self.axes[0].tick()
    }

    /// Axis `axis`'s sample of tick k, taken before u[k] acts: `displacement_m` = (C·y_own)_axis +
    /// n_axis, `true_displacement_m` = (C·y_own)_axis, `current_a` the axis's own current. None
    /// for an axis the stage does not have.
    pub fn measurement(&self, axis: usize) -> Option<Measurement> {
        let own = self.axes.get(axis)?;
        let mut sensed = [0.0; MAX_AXES];
        for (s, t) in sensed.iter_mut().zip(&self.axes) {
            *s = t.sensed_displacement_m();
        }
        let mut coupled = [0.0; MAX_AXES];
        let n = self.axes.len();
        self.coupling.apply(&sensed[..n], &mut coupled[..n]).ok()?;
        let y = coupled[axis];
        let m = own.measurement();
        Some(Measurement { displacement_m: y + own.sensor_noise_m(), true_displacement_m: y, ..m })
    }

    /// Integrate one period on every axis, axis i with command `commands_v[i]` (V, before its DAC
    /// clamp); nothing moves when the count is wrong.
    pub fn advance(&mut self, commands_v: &[f64]) -> Result<(), CoupledTwinError> {
        if commands_v.len() != self.axes.len() {
            return Err(CoupledTwinError::Commands { given: commands_v.len(), axes: self.axes.len() });
        }
        for (t, &u) in self.axes.iter_mut().zip(commands_v) {
            t.advance(u);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use galfenol_control::model::NominalModel;

    fn axis(seed: u64) -> TwinParams {
        TwinParams { sensor_noise_rms_m: 2e-9, seed, ..TwinParams::nominal(&NominalModel::PAPER, 1e-4, 10.0) }
    }

    #[test]
    fn one_axis_with_the_identity_is_the_twin_bit_for_bit() {
        let mut single = Twin::new(axis(3)).unwrap();
        let mut coupled = CoupledTwin::new(vec![axis(3)], Coupling::identity(1).unwrap()).unwrap();
        for k in 0..3000 {
            assert_eq!(coupled.measurement(0), Some(single.measurement()), "tick {k}");
            let u = 4.0 * (k as f64 * 3e-3).sin();
            single.advance(u);
            coupled.advance(&[u]).unwrap();
        }
    }

    #[test]
    fn sensors_see_the_coupled_positions_plus_their_own_noise() {
        let c = Coupling::new(&[&[1.0, 0.02], &[0.03, 1.0]]).unwrap();
        let mut coupled = CoupledTwin::new(vec![axis(1), axis(2)], c).unwrap();
        let (mut x, mut y) = (Twin::new(axis(1)).unwrap(), Twin::new(axis(2)).unwrap());
        for k in 0..2000 {
            let (ux, uy) = (5.0 * (k as f64 * 2e-3).sin(), -3.0);
            coupled.advance(&[ux, uy]).unwrap();
            x.advance(ux);
            y.advance(uy);
        }
        let (mx, my) = (coupled.measurement(0).unwrap(), coupled.measurement(1).unwrap());
        let (ox, oy) = (x.measurement(), y.measurement());
        assert_eq!(mx.true_displacement_m, ox.true_displacement_m + 0.02 * oy.true_displacement_m);
        assert_eq!(my.true_displacement_m, 0.03 * ox.true_displacement_m + oy.true_displacement_m);
        assert_eq!(mx.displacement_m, mx.true_displacement_m + x.sensor_noise_m());
        assert_eq!(my.displacement_m, my.true_displacement_m + y.sensor_noise_m());
        // Each axis its own seed: the noises differ.
        assert_ne!(x.sensor_noise_m(), y.sensor_noise_m());
        assert_eq!((mx.current_a, my.current_a), (ox.current_a, oy.current_a));
        assert!(coupled.measurement(2).is_none());
    }

    #[test]
    fn refuses_mismatched_axes_rates_and_commands() {
        let c = Coupling::identity(2).unwrap();
        assert_eq!(CoupledTwin::new(vec![axis(1)], c).unwrap_err(), CoupledTwinError::Axes { twins: 1, coupling: 2 });
        let slow = TwinParams { sample_period_s: 2e-4, ..axis(2) };
        assert!(matches!(CoupledTwin::new(vec![axis(1), slow], c), Err(CoupledTwinError::SamplePeriod { axis: 1, .. })));
        let bad = TwinParams { dac_limit_v: -1.0, ..axis(2) };
        assert!(matches!(CoupledTwin::new(vec![axis(1), bad], c), Err(CoupledTwinError::Twin { axis: 1, .. })));
        let mut t = CoupledTwin::new(vec![axis(1), axis(2)], c).unwrap();
        assert_eq!(t.advance(&[1.0]), Err(CoupledTwinError::Commands { given: 1, axes: 2 }));
        assert_eq!(t.tick(), 0);
    }
}
