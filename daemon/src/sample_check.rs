//! Sample validation: what the I/O process sent for tick k is checked here before the controller
//! sees it, and a fault is declared after too many bad or missing samples in a row.
//!
//! Pure state machines over plain values: no clock, no ports, no allocation. They must never let a
//! non-finite or out-of-range displacement through, and never panic on any input.

use galfenol_bus::SensorSample;
use galfenol_bus::telemetry::{FaultCause, RejectReason};

/// Limits a sample must respect.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleLimits {
    /// |displacement| above this is rejected, m.
    pub max_abs_displacement_m: f64,
}

/// The validator of one run: remembers the last accepted sample's time and sequence.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleCheck {
    limits: SampleLimits,
    last_time_ns: Option<u64>,
    last_sequence: Option<u64>,
}

impl SampleCheck {
    pub fn new(limits: SampleLimits) -> Self {
        Self { limits, last_time_ns: None, last_sequence: None }
    }

    /// Forget the history (the I/O process restarted: its clock and sequence start afresh).
    pub fn restart(&mut self) {
        self.last_time_ns = None;
        self.last_sequence = None;
    }

    /// Check the sample that claims to be the one of tick `expected`. Accepted samples become the
    /// reference for the next check; rejected ones do not.
    pub fn check(&mut self, s: &SensorSample, expected: u64) -> Result<(), RejectReason> {
        if s.sequence > expected {
            return Err(RejectReason::SequenceAhead);
        }
        if !s.displacement_m.is_finite() {
            return Err(RejectReason::NonFinite);
        }
        if s.displacement_m.abs() > self.limits.max_abs_displacement_m {
            return Err(RejectReason::OutOfRange);
        }
        if self.last_time_ns.is_some_and(|t| s.sample_time_ns <= t) {
            return Err(RejectReason::TimeNotAdvancing);
        }
        self.last_time_ns = Some(s.sample_time_ns);
        self.last_sequence = Some(s.sequence);
        Ok(())
    }

    /// Whether `sequence` (of this run, not the expected one) was already accepted or is older
    /// than the last accepted one: a duplicate, not a late arrival.
    pub fn is_duplicate(&self, sequence: u64) -> bool {
        self.last_sequence.is_some_and(|last| sequence <= last)
    }
}

/// What one tick's input was.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Input {
    /// A valid sample for this tick.
    Good,
    /// No sample for this tick.
    Missing,
    /// A sample for this tick that validation rejected.
    Rejected(RejectReason),
}

/// Counts bad ticks in a row and says when to fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FaultDetector {
    max_misses: u32,
    max_bad: u32,
    misses_in_a_row: u32,
    bad_in_a_row: u32,
}

impl FaultDetector {
    /// `max_misses` ticks in a row without a sample → I/O lost; `max_bad` rejected samples in a
    /// row → bad samples. A missing tick does not end a run of rejected ones (and vice versa).
    pub fn new(max_misses: u32, max_bad: u32) -> Self {
        Self { max_misses: max_misses.max(1), max_bad: max_bad.max(1), misses_in_a_row: 0, bad_in_a_row: 0 }
    }

    pub fn reset(&mut self) {
        self.misses_in_a_row = 0;
        self.bad_in_a_row = 0;
    }

    /// Feed one tick; `Some(cause)` when the daemon must fault now.
    pub fn observe(&mut self, input: Input) -> Option<FaultCause> {
        match input {
            Input::Good => {
                self.reset();
                None
            }
            Input::Missing => {
                self.misses_in_a_row += 1;
                (self.misses_in_a_row >= self.max_misses).then_some(FaultCause::IoLost)
            }
            Input::Rejected(_) => {
                self.bad_in_a_row += 1;
                (self.bad_in_a_row >= self.max_bad).then_some(FaultCause::BadSamples)
            }
        }
    }
}

/// Counts good ticks after a fault until the I/O is healthy again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Recovery {
    needed: u32,
    good_in_a_row: u32,
}

impl Recovery {
    pub fn new(needed: u32) -> Self {
        Self { needed: needed.max(1), good_in_a_row: 0 }
    }

    /// Feed one tick in fault; true once `needed` good ticks came in a row.
    pub fn observe(&mut self, input: Input) -> bool {
        self.good_in_a_row = if input == Input::Good { self.good_in_a_row.saturating_add(1) } else { 0 };
        self.good_in_a_row >= self.needed
    }

    pub fn reset(&mut self) {
        self.good_in_a_row = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sample(sequence: u64, time_ns: u64, displacement_m: f64) -> SensorSample {
        SensorSample::new(0, sequence, time_ns, displacement_m)
    }

    fn check() -> SampleCheck {
        SampleCheck::new(SampleLimits { max_abs_displacement_m: 100e-6 })
    }

    #[test]
    fn each_reason_is_recognised() {
        let mut c = check();
        assert_eq!(c.check(&sample(0, 1000, 1e-6), 0), Ok(()));
        assert_eq!(c.check(&sample(1, 2000, f64::NAN), 1), Err(RejectReason::NonFinite));
        assert_eq!(c.check(&sample(1, 2000, f64::INFINITY), 1), Err(RejectReason::NonFinite));
        assert_eq!(c.check(&sample(1, 2000, -1e-3), 1), Err(RejectReason::OutOfRange));
        assert_eq!(c.check(&sample(1, 1000, 1e-6), 1), Err(RejectReason::TimeNotAdvancing));
        assert_eq!(c.check(&sample(1, 500, 1e-6), 1), Err(RejectReason::TimeNotAdvancing));
        assert_eq!(c.check(&sample(3, 3000, 1e-6), 1), Err(RejectReason::SequenceAhead));
        // Rejections left the reference alone: the good sample 1 still passes.
        assert_eq!(c.check(&sample(1, 2000, 99e-6), 1), Ok(()));
        assert!(c.is_duplicate(1) && c.is_duplicate(0) && !c.is_duplicate(2));
        c.restart();
        assert_eq!(c.check(&sample(7, 10, 0.0), 7), Ok(()), "a restarted I/O process may start its clock anew");
    }

    #[test]
    fn faults_after_the_configured_run_of_bad_ticks() {
        let mut d = FaultDetector::new(2, 3);
        assert_eq!(d.observe(Input::Missing), None);
        assert_eq!(d.observe(Input::Good), None);
        assert_eq!(d.observe(Input::Missing), None);
        assert_eq!(d.observe(Input::Missing), Some(FaultCause::IoLost), "two misses in a row");
        d.reset();
        let bad = Input::Rejected(RejectReason::NonFinite);
        assert_eq!(d.observe(bad), None);
        assert_eq!(d.observe(Input::Missing), None);
        assert_eq!(d.observe(bad), None);
        assert_eq!(d.observe(bad), Some(FaultCause::BadSamples), "three rejected, a miss between them does not reset");
    }

    #[test]
    fn recovery_needs_good_ticks_in_a_row() {
        let mut r = Recovery::new(3);
        assert!(!r.observe(Input::Good));
        assert!(!r.observe(Input::Good));
        assert!(!r.observe(Input::Missing));
        assert!(!r.observe(Input::Good));
        assert!(!r.observe(Input::Good));
        assert!(r.observe(Input::Good));
    }

    fn any_f64() -> impl Strategy<Value = f64> {
        prop_oneof![Just(f64::NAN), Just(f64::INFINITY), Just(f64::NEG_INFINITY), Just(f64::MAX), Just(-0.0), -1e-3..1e-3f64, any::<f64>()]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(
            std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(4096)
        ))]

        /// Whatever arrives, an accepted sample is finite, in range, for this tick or earlier, and
        /// strictly later than the previous accepted one; the detector faults exactly when a run of
        /// bad ticks reaches its limit.
        #[test]
        fn fuzz_validation(
            stream in proptest::collection::vec((0u64..40, any::<u64>(), any_f64(), proptest::bool::weighted(0.1)), 1..200),
            max_misses in 1u32..6,
            max_bad in 1u32..6,
        ) {
            let mut c = check();
            let mut d = FaultDetector::new(max_misses, max_bad);
            let (mut misses, mut bad) = (0u32, 0u32);
            let mut last_time: Option<u64> = None;
            for (expected, &(offset, time_ns, x, missing)) in stream.iter().enumerate() {
                let expected = expected as u64;
                let input = if missing {
                    Input::Missing
                } else {
                    let s = sample(expected.saturating_add(offset).saturating_sub(20), time_ns, x);
                    match c.check(&s, expected) {
                        Ok(()) => {
                            prop_assert!(x.is_finite() && x.abs() <= 100e-6);
                            prop_assert!(s.sequence <= expected);
                            prop_assert!(last_time.is_none_or(|t| time_ns > t));
                            last_time = Some(time_ns);
                            Input::Good
                        }
                        Err(r) => Input::Rejected(r),
                    }
                };
                match input {
                    Input::Good => { misses = 0; bad = 0; }
                    Input::Missing => misses += 1,
                    Input::Rejected(_) => bad += 1,
                }
                let fault = d.observe(input);
                let expect = match input {
                    Input::Missing if misses >= max_misses => Some(FaultCause::IoLost),
                    Input::Rejected(_) if bad >= max_bad => Some(FaultCause::BadSamples),
                    _ => None,
                };
                prop_assert_eq!(fault, expect);
                if fault.is_some() {
                    d.reset();
                    misses = 0;
                    bad = 0;
                }
            }
        }
    }
}
