//! The coupling of a stage with several axes (DESIGN §12): an N×N matrix C (N = 1..=[`MAX_AXES`])
//! that mixes the axes' own motions into what the sensors measure, y_meas = C·y_own + n, with its
//! inverse for decoupling: each axis's law is fed back ŷ = Ĉ⁻¹·y_meas and tracks r = Ĉ⁻¹·x_d.
//!
//! The matrix is validated once, at construction (finite entries, invertible, condition number at
//! most [`MAX_CONDITION`]); applying it or its inverse never allocates and never panics (fixed-size
//! storage for up to four axes; a slice of the wrong length is an error). It knows nothing of
//! configuration files, axes' names or the bus.

/// Most axes one stage may have (issue 30: x, y, z and one more).
pub const MAX_AXES: usize = 4;

/// Largest accepted 2-norm condition number σ_max/σ_min of C. Decoupling multiplies sensor noise
/// by up to this: real cross-talk is −30 to −45 dB (condition ≈ 1.1), so anything near this bound
/// is a mistyped matrix, not a stage.
pub const MAX_CONDITION: f64 = 100.0;

/// Why a coupling matrix is refused, or a slice does not fit it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CouplingError {
    /// No rows, or more than [`MAX_AXES`].
    #[error("a coupling needs 1 to {MAX_AXES} axes, got {0}")]
    Axes(usize),
    /// A row's length is not the number of rows.
    #[error("coupling row {row} has {len} entries, the matrix has {axes} rows (it must be square)")]
    NotSquare { row: usize, len: usize, axes: usize },
    /// An entry is NaN or infinite.
    #[error("coupling entry ({row}, {column}) = {value} is not finite")]
    NotFinite { row: usize, column: usize, value: f64 },
    /// C is singular or too close to it to be inverted usefully.
    #[error("coupling matrix has condition number {condition:.3e} (at most {MAX_CONDITION} is accepted): it is singular or nearly so")]
    IllConditioned { condition: f64 },
    /// A slice given to [`Coupling::apply`] or [`Coupling::decouple`] does not have one entry per axis.
    #[error("{what} has {len} entries, the coupling has {axes} axes")]
    Length { what: &'static str, len: usize, axes: usize },
}

type Square = [[f64; MAX_AXES]; MAX_AXES];

/// A validated coupling matrix C with its inverse.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coupling {
    axes: usize,
    matrix: Square,
    inverse: Square,
    condition: f64,
}

impl Coupling {
    /// C from its rows (row i: how much of each axis's own motion sensor i sees).
    pub fn new(rows: &[&[f64]]) -> Result<Self, CouplingError> {
        let axes = rows.len();
        if !(1..=MAX_AXES).contains(&axes) {
            return Err(CouplingError::Axes(axes));
        }
        let mut matrix = [[0.0; MAX_AXES]; MAX_AXES];
        for (i, row) in rows.iter().enumerate() {
            if row.len() != axes {
                return Err(CouplingError::NotSquare { row: i, len: row.len(), axes });
            }
            for (j, &value) in row.iter().enumerate() {
                if !value.is_finite() {
                    return Err(CouplingError::NotFinite { row: i, column: j, value });
                }
                matrix[i][j] = value;
            }
        }
        let c = nalgebra::DMatrix::from_fn(axes, axes, |i, j| matrix[i][j]);
        let singular = c.singular_values();
        let (largest, smallest) = (singular.max(), singular.min());
        let condition = if smallest > 0.0 { largest / smallest } else { f64::INFINITY };
        if condition.is_nan() || condition > MAX_CONDITION {
            return Err(CouplingError::IllConditioned { condition });
        }
        let inv = c.try_inverse().ok_or(CouplingError::IllConditioned { condition: f64::INFINITY })?;
        let mut inverse = [[0.0; MAX_AXES]; MAX_AXES];
        for (i, row) in inverse.iter_mut().enumerate().take(axes) {
            for (j, v) in row.iter_mut().enumerate().take(axes) {
                *v = inv[(i, j)];
            }
        }
        // An exact identity stays exact (plain per-axis control, bit for bit).
        if matrix == Self::identity(axes)?.matrix {
            inverse = matrix;
        }
        Ok(Self { axes, matrix, inverse, condition })
    }

    /// C = I for `axes` axes: plain per-axis control.
    pub fn identity(axes: usize) -> Result<Self, CouplingError> {
        if !(1..=MAX_AXES).contains(&axes) {
            return Err(CouplingError::Axes(axes));
        }
        let mut matrix = [[0.0; MAX_AXES]; MAX_AXES];
        for (i, row) in matrix.iter_mut().enumerate().take(axes) {
            row[i] = 1.0;
        }
        Ok(Self { axes, matrix, inverse: matrix, condition: 1.0 })
    }

    pub fn axes(&self) -> usize {
        self.axes
    }

    /// C's entry (row, column); 0 outside the matrix.
    pub fn entry(&self, row: usize, column: usize) -> f64 {
        self.matrix.get(row).and_then(|r| r.get(column)).filter(|_| row < self.axes && column < self.axes).copied().unwrap_or(0.0)
    }

    /// Row `row` of C⁻¹ (empty outside the matrix): the weights of r_row = Σ_j (C⁻¹)_row,j·x_d,j.
    pub fn inverse_row(&self, row: usize) -> &[f64] {
        self.inverse.get(row).filter(|_| row < self.axes).map_or(&[], |r| &r[..self.axes])
    }

    /// σ_max/σ_min of C.
    pub fn condition(&self) -> f64 {
        self.condition
    }

    /// Whether C is exactly the identity.
    pub fn is_identity(&self) -> bool {
        Self::identity(self.axes).is_ok_and(|i| i.matrix == self.matrix)
    }

    #[inline]
    fn multiply(&self, m: &Square, what: &'static str, x: &[f64], out: &mut [f64]) -> Result<(), CouplingError> {
        let axes = self.axes;
        if x.len() != axes {
            return Err(CouplingError::Length { what, len: x.len(), axes });
        }
        if out.len() != axes {
            return Err(CouplingError::Length { what: "the output", len: out.len(), axes });
        }
        for (o, row) in out.iter_mut().zip(m) {
            let mut acc = 0.0;
            for (&c, &v) in row.iter().zip(x) {
                acc += c * v;
            }
            *o = acc;
        }
        Ok(())
    }

    /// out = C·y_own: what the sensors see of the axes' own motions.
    #[inline]
    pub fn apply(&self, y_own: &[f64], out: &mut [f64]) -> Result<(), CouplingError> {
        self.multiply(&self.matrix, "the axes' own positions", y_own, out)
    }

    /// out = C⁻¹·y_meas: each axis's own motion as this coupling model believes it.
    #[inline]
    pub fn decouple(&self, y_meas: &[f64], out: &mut [f64]) -> Result<(), CouplingError> {
        self.multiply(&self.inverse, "the measured positions", y_meas, out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn xy() -> Coupling {
        Coupling::new(&[&[1.0, 0.02], &[0.03, 1.0]]).unwrap()
    }

    #[test]
    fn decoupling_undoes_the_coupling() {
        let c = xy();
        let own = [1.3e-6, -0.7e-6];
        let (mut meas, mut back) = ([0.0; 2], [0.0; 2]);
        c.apply(&own, &mut meas).unwrap();
        assert_eq!(meas, [1.3e-6 + 0.02 * -0.7e-6, 0.03 * 1.3e-6 - 0.7e-6]);
        c.decouple(&meas, &mut back).unwrap();
        for (b, o) in back.iter().zip(&own) {
            assert!((b - o).abs() < 1e-15 * 1e-6, "{back:?}");
        }
        // The inverse of a 2×2: 1/det · [[d, −b], [−c, a]].
        let det = 1.0 - 0.02 * 0.03;
        assert!((c.inverse_row(0)[1] + 0.02 / det).abs() < 1e-15 && (c.inverse_row(1)[1] - 1.0 / det).abs() < 1e-15);
        assert!(c.condition() > 1.0 && c.condition() < 1.06, "{}", c.condition());
    }

    #[test]
    fn the_identity_is_exact_for_every_size() {
        for n in 1..=MAX_AXES {
            let i = Coupling::identity(n).unwrap();
            assert!(i.is_identity());
            let rows: Vec<Vec<f64>> = (0..n).map(|r| (0..n).map(|c| f64::from(u8::from(r == c))).collect()).collect();
            let parsed = Coupling::new(&rows.iter().map(Vec::as_slice).collect::<Vec<_>>()).unwrap();
            assert_eq!(parsed, i);
            let y: Vec<f64> = (0..n).map(|k| 0.1 * k as f64 + 1e-7 / 3.0).collect();
            let mut out = vec![0.0; n];
            i.decouple(&y, &mut out).unwrap();
            assert_eq!(out, y);
        }
    }

    #[test]
    fn refuses_bad_matrices_with_a_reason() {
        assert_eq!(Coupling::new(&[]), Err(CouplingError::Axes(0)));
        assert_eq!(Coupling::identity(5), Err(CouplingError::Axes(5)));
        assert_eq!(Coupling::new(&[&[1.0, 0.0], &[0.0]]), Err(CouplingError::NotSquare { row: 1, len: 1, axes: 2 }));
        assert!(matches!(Coupling::new(&[&[1.0, f64::NAN], &[0.0, 1.0]]), Err(CouplingError::NotFinite { row: 0, column: 1, .. })));
        assert!(matches!(Coupling::new(&[&[1.0, 1.0], &[1.0, 1.0]]), Err(CouplingError::IllConditioned { .. })));
        assert!(matches!(Coupling::new(&[&[1.0, 0.0], &[0.0, 1e-3]]), Err(CouplingError::IllConditioned { .. })));
        assert!(matches!(Coupling::new(&[&[0.0]]), Err(CouplingError::IllConditioned { .. })));
    }

    #[test]
    fn wrong_lengths_are_errors_not_panics() {
        let c = xy();
        let mut out = [0.0; 2];
        assert_eq!(c.decouple(&[1.0], &mut out), Err(CouplingError::Length { what: "the measured positions", len: 1, axes: 2 }));
        assert!(c.apply(&[1.0, 2.0], &mut [0.0; 3]).is_err());
        assert!(c.inverse_row(2).is_empty());
        assert_eq!(c.entry(1, 0), 0.03);
        assert_eq!(c.entry(2, 0), 0.0);
    }
}
