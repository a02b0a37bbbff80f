//! What arrived for tick k, in one place: the samples drained from the bus sorted into the one
//! that claims to be tick k's and the ones discarded (late, duplicate, foreign), validated, and
//! counted. The loop turns the result into one [`Input`] per tick.
//!
//! Pure over plain values: no clock, no ports, no allocation. It must never let a non-finite or
//! out-of-range displacement through, and never panic on any input.

use galfenol_bus::telemetry::{Counters, RejectReason};
use galfenol_bus::{PROTOCOL_VERSION, SampleFlags, SensorSample};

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

    /// The sequence of the last accepted sample.
    pub fn last_accepted(&self) -> Option<u64> {
        self.last_sequence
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

/// The samples drained during one tick, sorted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Arrivals {
    run_id: u32,
    expected: u64,
    last_accepted: Option<u64>,
    /// The sample claiming to be the expected one: sequence equal to it, or (a protocol violation
    /// that validation rejects) ahead of it.
    pub candidate: Option<SensorSample>,
    /// Samples of an earlier tick that arrived after it (first arrivals).
    pub late: u64,
    /// Samples already received (same sequence again, or not after the last accepted one).
    pub duplicates: u64,
    /// Samples of another run or protocol version (or, in the ARM handshake, of a previous pass;
    /// or claiming a later sequence and displaced by the expected one).
    pub foreign: u64,
    /// The I/O process's own lateness: the longest publish − sample instant of this run's
    /// samples drained (the evidence that it could not run), ns; 0 if none told.
    pub io_lateness_ns: u64,
    /// Of this run's first arrivals: how many say the I/O side held an older command over the
    /// tick before theirs, and how many say it played a prediction (DESIGN §13).
    pub io_held: u64,
    pub io_predicted: u64,
}

impl Arrivals {
    /// Expect sample `expected` of run `run_id`; `last_accepted` is the last sequence accepted
    /// (a sequence at or before it is a duplicate, not a late first arrival).
    pub fn new(run_id: u32, expected: u64, last_accepted: Option<u64>) -> Self {
        Self {
            run_id,
            expected,
            last_accepted,
            candidate: None,
            late: 0,
            duplicates: 0,
            foreign: 0,
            io_lateness_ns: 0,
            io_held: 0,
            io_predicted: 0,
        }
    }

    /// The run and the sequence expected.
    pub fn expected(&self) -> (u32, u64) {
        (self.run_id, self.expected)
    }

    /// Sort one received sample.
    #[inline]
    pub fn sort(&mut self, s: SensorSample) {
        if s.protocol_version != PROTOCOL_VERSION || s.run_id != self.run_id {
            self.foreign += 1;
            return;
        }
        if s.io_published_ns > 0 {
            self.io_lateness_ns = self.io_lateness_ns.max(s.io_published_ns.saturating_sub(s.sample_time_ns));
        }
        if s.sequence >= self.expected {
            match self.candidate {
                None => self.candidate = Some(s),
                // The expected sample beats one that is ahead of it (that one is counted as foreign).
                Some(c) if c.sequence > self.expected && s.sequence == self.expected => {
                    self.candidate = Some(s);
                    self.foreign += 1;
                }
                Some(_) => {
                    self.duplicates += 1;
                    return;
                }
            }
        } else if self.last_accepted.is_some_and(|last| s.sequence <= last) {
            self.duplicates += 1;
            return;
        } else {
            self.late += 1;
        }
        // A first arrival: what the I/O side says it output over the tick before it.
        self.io_held += u64::from(s.has(SampleFlags::APPLIED_HELD));
        self.io_predicted += u64::from(s.has(SampleFlags::APPLIED_PREDICTED));
    }

    /// Everything that was received but not used.
    pub fn discarded(&self) -> u64 {
        self.late + self.duplicates + self.foreign
    }

    /// A candidate ahead of the expected sequence (in the ARM handshake: a previous pass's
    /// leftover, counted as foreign) is discarded.
    pub fn discard_ahead(&mut self) {
        if self.candidate.is_some_and(|c| c.sequence != self.expected) {
            self.candidate = None;
            self.foreign += 1;
        }
    }

    /// Add another drain's counts and candidate (a wait that drained several times).
    pub fn merge(&mut self, later: Arrivals) {
        self.late += later.late;
        self.duplicates += later.duplicates;
        self.foreign += later.foreign;
        self.io_lateness_ns = self.io_lateness_ns.max(later.io_lateness_ns);
        self.io_held += later.io_held;
        self.io_predicted += later.io_predicted;
        if self.candidate.is_none() {
            self.candidate = later.candidate;
        }
    }
}

/// What one tick found, classified and counted: the input, and the sample it came with.
#[inline]
pub fn classify(arrivals: &Arrivals, check: &mut SampleCheck, c: &mut Counters) -> (Input, Option<SensorSample>) {
    c.discarded_samples += arrivals.discarded();
    c.duplicate_samples += arrivals.duplicates;
    c.io_held_ticks += arrivals.io_held;
    c.io_predicted_ticks += arrivals.io_predicted;
    match arrivals.candidate {
        None => {
            c.stale_samples += 1;
            (Input::Missing, None)
        }
        Some(s) => match check.check(&s, arrivals.expected) {
            Ok(()) => (Input::Good, Some(s)),
            Err(reason) => {
                c.note_rejected(reason);
                (Input::Rejected(reason), Some(s))
            }
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fault_state::FaultDetector;
    use galfenol_bus::telemetry::FaultCause;
    use proptest::prelude::*;

    fn sample(sequence: u64, time_ns: u64, displacement_m: f64) -> SensorSample {
        SensorSample::new(0, sequence, time_ns, displacement_m)
    }

    fn check() -> SampleCheck {
        SampleCheck::new(SampleLimits { max_abs_displacement_m: 100e-6 })
    }

    #[test]
    fn what_the_io_side_says_it_output_is_counted_once_per_first_arrival() {
        let flagged = |k: u64, flags: u32| SensorSample { flags, ..sample(k, 1000 * k, 0.0) };
        // Expecting sample 5 after a stall: 2–4 arrive late, 5 on time; 1 again (accepted
        // before) is a duplicate and says nothing new.
        let mut a = Arrivals::new(0, 5, Some(1));
        for s in [
            flagged(2, 0),
            flagged(3, SampleFlags::APPLIED_HELD),
            flagged(4, SampleFlags::APPLIED_HELD),
            flagged(5, SampleFlags::predicted(2)),
            flagged(1, SampleFlags::APPLIED_HELD),
        ] {
            a.sort(s);
        }
        assert_eq!((a.late, a.duplicates, a.io_held, a.io_predicted), (3, 1, 2, 1));
        let mut c = Counters::default();
        classify(&a, &mut check(), &mut c);
        assert_eq!((c.io_held_ticks, c.io_predicted_ticks), (2, 1));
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
        assert_eq!(c.last_accepted(), Some(1));
        c.restart();
        assert_eq!(c.check(&sample(7, 10, 0.0), 7), Ok(()), "a restarted I/O process may start its clock anew");
    }

    #[test]
    fn arrivals_are_sorted_by_the_contract() {
        let mut a = Arrivals::new(0, 5, Some(3));
        a.sort(sample(5, 50, 0.0));
        a.sort(sample(5, 50, 0.0)); // again
        a.sort(sample(2, 20, 0.0)); // accepted before: duplicate
        a.sort(sample(4, 40, 0.0)); // never accepted, after its tick: late
        let mut other = sample(5, 50, 0.0);
        other.run_id = 1;
        a.sort(other);
        let mut old = sample(5, 50, 0.0);
        old.protocol_version -= 1;
        a.sort(old);
        assert_eq!((a.candidate.map(|s| s.sequence), a.late, a.duplicates, a.foreign), (Some(5), 1, 2, 2));
        assert_eq!(a.discarded(), 5);
        // The expected sample beats one claiming to be ahead, whatever the order.
        let mut a = Arrivals::new(0, 5, None);
        a.sort(sample(7, 70, 0.0));
        a.sort(sample(5, 50, 0.0));
        assert_eq!(a.candidate.map(|s| s.sequence), Some(5));
        assert_eq!((a.duplicates, a.foreign), (0, 1), "the displaced one is counted");
        a.sort(sample(8, 80, 0.0));
        assert_eq!((a.candidate.map(|s| s.sequence), a.duplicates), (Some(5), 1));
        // In the handshake an ahead candidate is a leftover.
        let mut a = Arrivals::new(0, 0, None);
        a.sort(sample(9, 90, 0.0));
        a.discard_ahead();
        assert_eq!((a.candidate, a.foreign), (None, 1));
    }

    #[test]
    fn classification_counts_what_it_decides() {
        let mut check = check();
        let mut c = Counters::default();
        let none = Arrivals::new(0, 0, None);
        assert_eq!(classify(&none, &mut check, &mut c).0, Input::Missing);
        let mut bad = Arrivals::new(0, 0, None);
        bad.sort(sample(0, 10, f64::NAN));
        bad.sort(sample(0, 10, f64::NAN));
        assert_eq!(classify(&bad, &mut check, &mut c).0, Input::Rejected(RejectReason::NonFinite));
        let mut good = Arrivals::new(0, 0, None);
        good.sort(sample(0, 10, 1e-6));
        assert_eq!(classify(&good, &mut check, &mut c).0, Input::Good);
        assert_eq!((c.stale_samples, c.rejected, c.duplicate_samples, c.discarded_samples), (1, [1, 0, 0, 0], 1, 1));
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
