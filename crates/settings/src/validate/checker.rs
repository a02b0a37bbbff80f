//! The checks every section shares: a value finite, positive, non-negative, below Nyquist, one of
//! a list of names; each failed check recorded as a [`Problem`] at its key, in the order found.
//!
//! Records only: it never stops at the first problem, and knows no section's rules.

use crate::error::Problem;
use crate::location::KeyPath;

/// The problems found so far, in the order the sections found them.
pub(super) struct Checker {
    problems: Vec<Problem>,
}

impl Checker {
    pub(super) fn new() -> Self {
        Self { problems: Vec::new() }
    }

    pub(super) fn fail(&mut self, key: KeyPath, message: impl Into<String>) {
        self.problems.push(Problem { key, message: message.into() });
    }

    /// `Err` with every problem recorded so far, if there is one.
    pub(super) fn stop_if_any(&mut self) -> Result<(), Vec<Problem>> {
        if self.problems.is_empty() { Ok(()) } else { Err(std::mem::take(&mut self.problems)) }
    }

    /// The option named `value` (the first one if none is: the problem is recorded as
    /// "unknown `what` "value"; expected "a", "b" or "c"").
    pub(super) fn choice<T: Copy>(&mut self, key: KeyPath, what: &str, value: &str, options: &[(&str, T)]) -> T {
        if let Some(&(_, v)) = options.iter().find(|(name, _)| *name == value) {
            return v;
        }
        let names: Vec<String> = options.iter().map(|(name, _)| format!("\"{name}\"")).collect();
        let expected = match names.split_last() {
            Some((last, [])) => last.clone(),
            Some((last, rest)) => format!("{} or {last}", rest.join(", ")),
            None => String::new(),
        };
        self.fail(key, format!("unknown {what} \"{value}\"; expected {expected}"));
        options[0].1
    }

    /// Finite and > 0.
    pub(super) fn positive(&mut self, key: KeyPath, v: f64) {
        if !(v.is_finite() && v > 0.0) {
            self.fail(key, format!("must be a finite number > 0, got {v}"));
        }
    }

    /// Finite and >= 0.
    pub(super) fn non_negative(&mut self, key: KeyPath, v: f64) {
        if !(v.is_finite() && v >= 0.0) {
            self.fail(key, format!("must be a finite number >= 0, got {v}"));
        }
    }

    pub(super) fn finite(&mut self, key: KeyPath, v: f64) {
        if !v.is_finite() {
            self.fail(key, format!("must be a finite number, got {v}"));
        }
    }

    /// `f_hz` below half of `fs_hz` (not checked when either is not a usable number: their own
    /// checks say so).
    pub(super) fn frequency_below_nyquist(&mut self, key: KeyPath, f_hz: f64, fs_hz: f64, what: &str) {
        if f_hz.is_finite() && fs_hz.is_finite() && fs_hz > 0.0 && f_hz >= fs_hz / 2.0 {
            self.fail(key, format!("{what} {f_hz} Hz must be below half the sample rate ({} Hz): f_s must exceed 2·f", fs_hz / 2.0));
        }
    }
}
