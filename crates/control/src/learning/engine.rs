//! The engine protocol: a period's error out to the update ([`PeriodJob`]), the correction
//! back ([`LearnedCorrection`]), and the engine that runs the update on a helper thread or
//! inline ([`LearningEngine`]). Buffers move between the two sides; nothing is allocated or
//! freed per period.

use super::*;

/// One period's error, on its way to the update.
#[derive(Debug, Clone)]
pub struct PeriodJob {
    /// The learning state it came from.
    pub id: u64,
    /// Resets of that state so far: a job of an earlier epoch starts the update from zero.
    pub epoch: u64,
    /// The period's index from the first learned one.
    pub index: u64,
    pub error_m: Box<[f64]>,
}

/// A correction computed from one period's error.
#[derive(Debug, Clone)]
pub struct LearnedCorrection {
    pub id: u64,
    pub epoch: u64,
    /// The period whose error it was learned from.
    pub index: u64,
    pub correction: Correction,
    /// max |Δ| at the ticks, m.
    pub max_abs_m: f64,
}

/// From the loop to the update ([`LearningEngine::handle`]).
#[derive(Debug, Clone)]
pub enum ToEngine {
    Period(PeriodJob),
    /// A correction no longer in use, for the update to fill again.
    Spare {
        id: u64,
        correction: Correction,
    },
    /// Something of another learning state: to be dropped off the loop.
    Discard(FromEngine),
}

/// From the update back to the loop ([`LearningState::deliver`]).
#[derive(Debug, Clone)]
pub enum FromEngine {
    Learned(LearnedCorrection),
    /// A job's error buffer, to record another period into.
    Buffer {
        id: u64,
        error_m: Box<[f64]>,
    },
}

/// The update's side: the [`Learner`], the last correction at the ticks (what the next update
/// starts from) and spare buffers to compute into. Runs inline in the law (experiments) or on a
/// helper thread (the daemon: [`LearningState::detach_engine`]). Allocates at construction only.
#[derive(Debug, Clone)]
pub struct LearningEngine {
    pub(super) id: u64,
    pub(super) learner: Learner,
    pub(super) epoch: u64,
    pub(super) latest_m: Box<[f64]>,
    pub(super) spares: Vec<Correction>,
    /// Updates computed.
    pub updates: u64,
}

/// Corrections per learning state: one in use, one waiting, one being computed, one on its way back.
pub(super) const CORRECTIONS: usize = 4;

impl LearningEngine {
    /// The learning state whose jobs this engine computes.
    pub fn id(&self) -> u64 {
        self.id
    }

    /// Handle one message; what goes back to the loop is passed to `send` (at most two: the
    /// correction and the error buffer). Jobs of another learning state are dropped. Does not
    /// allocate.
    pub fn handle(&mut self, message: ToEngine, mut send: impl FnMut(FromEngine)) {
        match message {
            ToEngine::Period(job) if job.id == self.id => {
                if job.epoch != self.epoch {
                    self.epoch = job.epoch;
                    self.latest_m.iter_mut().for_each(|v| *v = 0.0);
                }
                // A pool of four is never empty (three in use at most); a fresh buffer is the
                // fallback, off the loop in the daemon.
                let mut correction = self.spares.pop().unwrap_or_else(|| Correction::zero(self.learner.period()));
                let max_abs_m = self.learner.update(&job.error_m, &self.latest_m, &mut correction);
                self.latest_m.copy_from_slice(&correction.at_tick_m);
                self.updates += 1;
                send(FromEngine::Learned(LearnedCorrection { id: self.id, epoch: job.epoch, index: job.index, correction, max_abs_m }));
                send(FromEngine::Buffer { id: self.id, error_m: job.error_m });
            }
            ToEngine::Spare { id, correction } if id == self.id && self.spares.len() < self.spares.capacity() => {
                self.spares.push(correction);
            }
            _ => {}
        }
    }
}

/// A fixed-capacity queue of messages from the loop (never reallocates).
#[derive(Debug, Clone)]
pub(super) struct Outbox {
    items: [Option<ToEngine>; 8],
    head: usize,
    len: usize,
}

impl Outbox {
    pub(super) fn new() -> Self {
        Self { items: Default::default(), head: 0, len: 0 }
    }

    pub(super) fn push(&mut self, message: ToEngine) -> Result<(), ToEngine> {
        if self.len == self.items.len() {
            return Err(message);
        }
        let at = (self.head + self.len) % self.items.len();
        self.items[at] = Some(message);
        self.len += 1;
        Ok(())
    }

    pub(super) fn pop(&mut self) -> Option<ToEngine> {
        let m = self.items[self.head].take()?;
        self.head = (self.head + 1) % self.items.len();
        self.len -= 1;
        Some(m)
    }
}
