//! The operator's clear-fault request and the loop's answer: a wait-free mailbox of atomics
//! between the tuning thread (which receives `ParamOp::CLEAR_FAULT` from the bus) and the loop
//! (which alone knows whether a clear is awaited and whether its I/O is healthy).
//!
//! The tuning thread posts a request (a new sequence number) and polls for the answer; the loop
//! answers it on its next tick, through the fault supervisor, and never keeps it: a request the
//! loop did not see (no run in progress) is never answered, and the tuning thread refuses it once
//! its wait runs out. Atomics only: the loop never waits, locks or allocates here.

use crate::fault_state::ClearAnswer;
use std::sync::atomic::{AtomicU64, Ordering};

/// Codes of an answer.
const ACCEPTED: u64 = 1;
const NOT_IN_FAULT: u64 = 2;
const RESUMES_BY_ITSELF: u64 = 3;
const IO_UNHEALTHY: u64 = 4;

/// The mailbox (one per daemon).
#[derive(Debug, Default)]
pub struct ClearMailbox {
    /// Sequence number of the newest request (0: none yet).
    request: AtomicU64,
    /// The answer's code and detail, then (last, with Release) the sequence it answers.
    answer_code: AtomicU64,
    answer_detail: AtomicU64,
    answer_tick: AtomicU64,
    answer_seq: AtomicU64,
}

/// An answer as the tuning thread reads it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Answered {
    pub answer: ClearAnswer,
    /// The tick of the run it was answered at.
    pub tick: u64,
}

impl ClearMailbox {
    /// Post a request (tuning thread); returns its sequence number.
    pub fn post(&self) -> u64 {
        self.request.fetch_add(1, Ordering::AcqRel) + 1
    }

    /// The answer to request `seq`, once the loop has given it (tuning thread).
    pub fn answer_to(&self, seq: u64) -> Option<Answered> {
        if self.answer_seq.load(Ordering::Acquire) != seq {
            return None;
        }
        let detail = self.answer_detail.load(Ordering::Relaxed);
        let answer = match self.answer_code.load(Ordering::Relaxed) {
            ACCEPTED => ClearAnswer::Accepted,
            NOT_IN_FAULT => ClearAnswer::NotInFault,
            RESUMES_BY_ITSELF => ClearAnswer::ResumesByItself,
            _ => ClearAnswer::IoUnhealthy { last_bad_tick: detail },
        };
        Some(Answered { answer, tick: self.answer_tick.load(Ordering::Relaxed) })
    }

    /// The loop's side at the start of a run: what was posted before it is not for it.
    pub fn seen_at_start(&self) -> u64 {
        self.request.load(Ordering::Acquire)
    }

    /// The loop's side each tick: whether a request newer than `seen` arrived (it is marked seen).
    #[inline]
    pub fn take(&self, seen: &mut u64) -> Option<u64> {
        let newest = self.request.load(Ordering::Acquire);
        (newest != *seen).then(|| {
            *seen = newest;
            newest
        })
    }

    /// The loop's answer to request `seq` at tick `tick`.
    #[inline]
    pub fn answer(&self, seq: u64, tick: u64, answer: ClearAnswer) {
        let (code, detail) = match answer {
            ClearAnswer::Accepted => (ACCEPTED, 0),
            ClearAnswer::NotInFault => (NOT_IN_FAULT, 0),
            ClearAnswer::ResumesByItself => (RESUMES_BY_ITSELF, 0),
            ClearAnswer::IoUnhealthy { last_bad_tick } => (IO_UNHEALTHY, last_bad_tick),
        };
        self.answer_code.store(code, Ordering::Relaxed);
        self.answer_detail.store(detail, Ordering::Relaxed);
        self.answer_tick.store(tick, Ordering::Relaxed);
        self.answer_seq.store(seq, Ordering::Release);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_request_is_answered_once_and_a_stale_one_never() {
        let m = ClearMailbox::default();
        let before = m.post();
        // A run that starts now does not take the request posted before it.
        let mut seen = m.seen_at_start();
        assert_eq!(m.take(&mut seen), None);
        assert_eq!(m.answer_to(before), None, "never answered: the tuning thread refuses it at its deadline");
        let seq = m.post();
        assert_eq!(m.take(&mut seen), Some(seq));
        assert_eq!(m.take(&mut seen), None, "taken once");
        m.answer(seq, 42, ClearAnswer::IoUnhealthy { last_bad_tick: 40 });
        assert_eq!(m.answer_to(seq), Some(Answered { answer: ClearAnswer::IoUnhealthy { last_bad_tick: 40 }, tick: 42 }));
        let next = m.post();
        assert_eq!(m.answer_to(next), None, "the old answer is not the new request's");
        m.take(&mut seen);
        m.answer(next, 50, ClearAnswer::Accepted);
        assert_eq!(m.answer_to(next).map(|a| a.answer), Some(ClearAnswer::Accepted));
    }
}
