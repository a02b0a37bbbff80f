//! The loop's queues, wired once before it runs: its records and counters to the telemetry
//! thread, the law slot to and from the tuning thread, learning control's hand-over to its
//! helper, the prediction helper's hand-over (riding through a stall), and learning's state as
//! telemetry carries it.
//!
//! Everything here is allocated in [`feed`]; the loop's ends never allocate, block or lock.

use crate::record::{COUNTER_QUEUE_DEPTH, Counters, LearningSummary, RECORD_QUEUE_DEPTH, Record, TraceFlags};

/// The loop's ends of the two queues, and of the law slot.
pub struct Feed {
    pub records: rtrb::Producer<Record>,
    pub counters: rtrb::Producer<Counters>,
    /// New laws to switch to (live tuning), and the old ones handed back.
    pub laws: crate::law_slot::LoopSlot,
    /// Learning control's periods to the helper thread, and corrections back.
    pub learning: crate::learning_helper::LoopLearning,
    /// Riding through a stall: the law's state to the prediction helper, its predictions back.
    pub lookahead: crate::lookahead_helper::LoopLookahead,
    /// Learning control's state after each tick that changed it (a period's end, a correction
    /// applied, a reset, a freeze), with the tick: not in every record, which would cost the
    /// record queue 70 bytes × its depth of locked memory.
    pub learning_status: rtrb::Producer<(u64, LearningSummary)>,
}

/// The telemetry thread's ends.
pub struct FeedReceiver {
    pub records: rtrb::Consumer<Record>,
    pub counters: rtrb::Consumer<Counters>,
    pub learning_status: rtrb::Consumer<(u64, LearningSummary)>,
}

/// Depth of the learning status queue: a few entries per period; the telemetry thread drains it
/// with the records.
pub const LEARNING_STATUS_DEPTH: usize = 256;

/// The loop's other ends: the law slot's tuning end, what the side that builds laws hands the
/// helpers, and the two helpers' ends.
pub struct FeedOthers {
    pub tuner: crate::law_slot::TunerSlot,
    pub law_helpers: LawHelpers,
    pub learning_helper: crate::learning_helper::HelperEnd,
    pub lookahead_helper: crate::lookahead_helper::HelperEnd,
}

/// What the side that builds laws (the daemon between runs, the tuning thread) gives the loop's
/// helpers of each law before it reaches the loop: its learning update to the learning helper,
/// its copy to the prediction helper. Cloneable; never used by the loop.
#[derive(Clone)]
pub struct LawHelpers {
    pub engines: crate::learning_helper::EngineSender,
    pub copies: crate::lookahead_helper::LawCopies,
}

impl LawHelpers {
    /// `law` may reach the loop as run `run_id`'s law of parameter generation `generation`.
    pub fn adopt(&self, run_id: u32, generation: u64, law: &mut galfenol_control::ControlLaw) {
        self.engines.adopt(law);
        self.copies.send(crate::lookahead_helper::LawKey { run_id, generation }, law);
    }

    /// `law` is dropped for good (its learning engine goes too; the prediction helper's copies
    /// go as newer ones come).
    pub fn retire(&self, law: &galfenol_control::ControlLaw) {
        self.engines.retire(law);
    }
}

/// Both queues, the law slot and learning's hand-over, allocated once (before the loop runs).
pub fn feed() -> (Feed, FeedReceiver, FeedOthers) {
    let (records, records_rx) = rtrb::RingBuffer::new(RECORD_QUEUE_DEPTH);
    let (counters, counters_rx) = rtrb::RingBuffer::new(COUNTER_QUEUE_DEPTH);
    let (tuner, laws) = crate::law_slot::slot();
    let (learning, engines, learning_helper) = crate::learning_helper::learning_link();
    let (learning_status, learning_status_rx) = rtrb::RingBuffer::new(LEARNING_STATUS_DEPTH);
    let (lookahead, law_copies, lookahead_helper) = crate::lookahead_helper::lookahead_link();
    (
        Feed { records, counters, laws, learning, lookahead, learning_status },
        FeedReceiver { records: records_rx, counters: counters_rx, learning_status: learning_status_rx },
        FeedOthers { tuner, law_helpers: LawHelpers { engines, copies: law_copies }, learning_helper, lookahead_helper },
    )
}

/// Learning control's state as telemetry carries it (phase 0: `law` does not learn).
#[inline]
pub fn learning_summary(law: &galfenol_control::ControlLaw) -> LearningSummary {
    match law.learning() {
        None => LearningSummary::default(),
        Some(l) => {
            let s = l.status();
            LearningSummary {
                phase: s.phase.code(),
                period_ticks: l.period_samples() as u32,
                iteration: s.iteration,
                periods: s.periods,
                last_rms_error_m: s.last_rms_error_m,
                last_max_error_m: s.last_max_error_m,
                correction_max_m: s.correction_max_m,
                resets: s.resets,
                late_updates: s.late_updates,
                skipped_periods: s.skipped_periods,
            }
        }
    }
}

/// The trace flags of a step's learning events.
#[inline]
pub fn learning_flags(events: u32) -> u32 {
    use galfenol_control::learning::LearningEvents as E;
    let bit = |e: u32, f: u32| if events & e != 0 { f } else { 0 };
    bit(E::RESET, TraceFlags::LEARNING_RESET)
        | bit(E::APPLIED, TraceFlags::LEARNING_APPLIED)
        | bit(E::FROZEN, TraceFlags::LEARNING_FROZEN)
        | bit(E::PERIOD_END, TraceFlags::LEARNING_PERIOD_END)
}
