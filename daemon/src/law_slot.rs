//! The hand-over of a new control law to the running loop (DESIGN §11): a wait-free single slot.
//! The tuning side builds the whole law off the real-time thread and offers it; the loop takes it
//! at the start of a tick (never mid-step), switches to it bumplessly and hands the old law back in
//! the same box, to be dropped off the loop.
//!
//! The loop alone decides whether a law can be taken while it is in fault: in a fault that ends
//! by itself (the I/O) it hands the law back unapplied with the fault's cause; in a latched fault
//! (the law's own: following error, clamped) it keeps the law waiting for the clear and says so
//! through the slot's notice word.
//!
//! The loop side never allocates, frees or waits: both directions are rtrb queues allocated once,
//! the notice is one atomic, and a law offered while the previous one is still in flight is
//! refused on the tuning side.

use galfenol_bus::telemetry::FaultCause;
use galfenol_control::{ControlLaw, StepOutput};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// A law on its way to the loop, and (after the swap) the old law on its way back.
#[derive(Debug)]
pub struct LawChange {
    /// The run the law was built for (its reference): another run's loop hands it back unused.
    pub run_id: u32,
    /// The parameter generation it carries.
    pub generation: u64,
    /// Fade of the switch offset (and of d̂ for hobdob → hob), ticks.
    pub fade_ticks: u64,
    /// Going: the new law. Coming back: the old one if applied, the new one if not.
    pub law: ControlLaw,
    /// Set by the loop: the tick (release index) it took effect at, or None if not applied.
    pub applied_at: Option<u64>,
    /// Take effect at this tick of the run, not before (None: at the next tick).
    pub at_tick: Option<u64>,
    /// Set by the loop: it handed the law back unapplied because it was in a fault of this cause
    /// (one that ends by itself: the controller does not run, there is nothing to switch from).
    pub declined: Option<FaultCause>,
}

impl LawChange {
    /// A change for run `run_id` carrying `law` of `generation`, faded over `fade_ticks`, to take
    /// effect at `at_tick` (None: the next tick the controller runs).
    pub fn new(run_id: u32, generation: u64, fade_ticks: u64, law: ControlLaw, at_tick: Option<u64>) -> Self {
        Self { run_id, generation, fade_ticks, law, applied_at: None, at_tick, declined: None }
    }
}

/// The loop's notice that it keeps a law waiting in a latched fault: `generation << 8 | cause`
/// (0: none).
fn held_word(generation: u64, cause: FaultCause) -> u64 {
    generation << 8 | cause as u64
}

/// The loop's end.
pub struct LoopSlot {
    incoming: rtrb::Consumer<Box<LawChange>>,
    outgoing: rtrb::Producer<Box<LawChange>>,
    /// Boxes that could not be handed back (never expected): leaked rather than freed here.
    pub leaked: u64,
    held: Arc<AtomicU64>,
}

/// The tuning side's end.
pub struct TunerSlot {
    incoming: rtrb::Producer<Box<LawChange>>,
    outgoing: rtrb::Consumer<Box<LawChange>>,
    in_flight: bool,
    held: Arc<AtomicU64>,
}

/// Why a law could not be offered.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum OfferError {
    #[error("the previous parameter set has not been taken up by the loop yet")]
    Busy,
}

/// A connected pair of ends.
pub fn slot() -> (TunerSlot, LoopSlot) {
    let (to_loop, from_tuner) = rtrb::RingBuffer::new(1);
    let (to_tuner, from_loop) = rtrb::RingBuffer::new(1);
    let held = Arc::new(AtomicU64::new(0));
    (
        TunerSlot { incoming: to_loop, outgoing: from_loop, in_flight: false, held: held.clone() },
        LoopSlot { incoming: from_tuner, outgoing: to_tuner, leaked: 0, held },
    )
}

impl LoopSlot {
    /// A law waiting to be switched to at tick `tick`, if any (wait-free): one scheduled for a
    /// later tick of this run stays in the slot.
    #[inline]
    pub fn take(&mut self, run_id: u32, tick: u64) -> Option<Box<LawChange>> {
        let later = self.incoming.peek().ok().is_some_and(|c| c.run_id == run_id && c.at_tick.is_some_and(|at| tick < at));
        if later { None } else { self.incoming.pop().ok() }
    }

    /// Step `law` at tick `k` of run `run_id` (release index `slot`, the law's time) with
    /// `measured_m`, switching first (bumplessly) to a new law waiting in the slot: the old one
    /// goes back in the same box (nothing allocated or freed here), and the generation switched to
    /// is returned. A change's `at_tick` and `applied_at` count ticks (`k`, the trace's sequence),
    /// not releases: they differ by the releases skipped so far. A change built for another run
    /// goes back unused.
    #[inline]
    pub fn step(&mut self, run_id: u32, law: &mut ControlLaw, k: u64, slot: u64, measured_m: f64) -> (StepOutput, Option<u64>) {
        match self.take(run_id, k) {
            Some(mut change) if change.run_id == run_id => {
                let out = change.law.switch_from(law, slot, measured_m, change.fade_ticks);
                std::mem::swap(law, &mut change.law);
                change.applied_at = Some(k);
                let generation = change.generation;
                self.hand_back(change);
                (out, Some(generation))
            }
            Some(change) => {
                self.hand_back(change);
                (law.step(slot, measured_m), None)
            }
            None => (law.step(slot, measured_m), None),
        }
    }

    /// The loop is in a fault of `cause` at this tick of run `run_id` (the controller does not
    /// run): a law waiting for this run is handed back declined if the fault ends by itself, and
    /// kept for the clear (with the notice set once) if it latches; one built for another run goes
    /// back unused. Wait-free.
    #[inline]
    pub fn in_fault(&mut self, run_id: u32, cause: FaultCause) {
        let Ok(waiting) = self.incoming.peek() else { return };
        if waiting.run_id == run_id && crate::fault_state::latches(cause) {
            let word = held_word(waiting.generation, cause);
            if self.held.load(Ordering::Relaxed) != word {
                self.held.store(word, Ordering::Release);
            }
            return;
        }
        if let Ok(mut change) = self.incoming.pop() {
            if change.run_id == run_id {
                change.declined = Some(cause);
            }
            self.hand_back(change);
        }
    }

    /// Hand a change back (the old law to drop, or an unused new one). Never frees on this thread:
    /// with at most one change in flight the queue always has room.
    #[inline]
    pub fn hand_back(&mut self, change: Box<LawChange>) {
        if let Err(rtrb::PushError::Full(change)) = self.outgoing.push(change) {
            self.leaked += 1;
            std::mem::forget(change);
        }
    }
}

impl TunerSlot {
    /// Offer a new law; refused while the previous one is still in flight.
    pub fn offer(&mut self, change: Box<LawChange>) -> Result<(), (OfferError, Box<LawChange>)> {
        if self.in_flight {
            return Err((OfferError::Busy, change));
        }
        match self.incoming.push(change) {
            Ok(()) => {
                self.in_flight = true;
                Ok(())
            }
            Err(rtrb::PushError::Full(change)) => Err((OfferError::Busy, change)),
        }
    }

    /// The change the loop handed back, if it has (its `applied_at` says whether it was applied;
    /// dropping it frees the old law here).
    pub fn collect(&mut self) -> Option<Box<LawChange>> {
        let back = self.outgoing.pop().ok()?;
        self.in_flight = false;
        Some(back)
    }

    /// Whether a change is still with the loop.
    pub fn in_flight(&self) -> bool {
        self.in_flight
    }

    /// The loop keeps the change of `generation` waiting for a clear of its latched fault of
    /// `cause`, if it said so.
    pub fn held(&self) -> Option<(u64, FaultCause)> {
        let word = self.held.load(Ordering::Acquire);
        let cause = FaultCause::from_code((word & 0xff) as u8)?;
        Some((word >> 8, cause))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use galfenol_control::{ControlLawParams, ControllerKind};

    /// A law of the lab configuration.
    fn law(kind: ControllerKind) -> ControlLaw {
        let config = galfenol_settings::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/default.toml")).unwrap();
        ControlLaw::new(ControlLawParams { kind, ..config.controller }, config.scenarios[0].reference.clone()).unwrap()
    }

    #[test]
    fn one_change_in_flight_at_a_time_and_the_old_law_comes_back() {
        let (mut tuner, mut lp) = slot();
        let change = |generation| Box::new(LawChange::new(0, generation, 0, law(ControllerKind::Hob), None));
        tuner.offer(change(1)).unwrap();
        assert_eq!(tuner.offer(change(2)).unwrap_err().0, OfferError::Busy);
        let mut running = law(ControllerKind::HobDob);
        let mut got = lp.take(0, 3).expect("offered");
        std::mem::swap(&mut running, &mut got.law);
        got.applied_at = Some(7);
        lp.hand_back(got);
        assert_eq!(running.params().kind, ControllerKind::Hob);
        let back = tuner.collect().expect("handed back");
        assert_eq!((back.generation, back.applied_at, back.law.params().kind), (1, Some(7), ControllerKind::HobDob));
        assert!(!tuner.in_flight());
        let mut scheduled = change(2);
        scheduled.at_tick = Some(10);
        tuner.offer(scheduled).unwrap();
        assert!(lp.take(0, 9).is_none(), "not before its tick");
        assert_eq!(lp.take(0, 10).map(|c| c.generation), Some(2));
        assert_eq!(lp.leaked, 0);
    }

    #[test]
    fn in_fault_the_loop_declines_or_keeps_a_law_by_the_fault_it_is_in() {
        let (mut tuner, mut lp) = slot();
        tuner.offer(Box::new(LawChange::new(0, 1, 0, law(ControllerKind::Hob), None))).unwrap();
        lp.in_fault(0, FaultCause::IoLost);
        let back = tuner.collect().expect("an I/O fault hands it back");
        assert_eq!((back.declined, back.applied_at), (Some(FaultCause::IoLost), None));
        assert_eq!(tuner.held(), None);

        tuner.offer(Box::new(LawChange::new(0, 2, 0, law(ControllerKind::Hob), None))).unwrap();
        lp.in_fault(0, FaultCause::FollowingError);
        lp.in_fault(0, FaultCause::FollowingError);
        assert!(tuner.collect().is_none(), "a latched fault keeps it for the clear");
        assert_eq!(tuner.held(), Some((2, FaultCause::FollowingError)));
        let mut running = law(ControllerKind::HobDob);
        let (_, switched) = lp.step(0, &mut running, 10, 12, 0.0);
        assert_eq!(switched, Some(2), "taken at the first tick the controller runs again");
        assert_eq!(tuner.collect().map(|b| (b.applied_at, b.declined)), Some((Some(10), None)), "the tick, not the release");

        // Another run's law goes back unused, not declined.
        tuner.offer(Box::new(LawChange::new(5, 3, 0, law(ControllerKind::Hob), None))).unwrap();
        lp.in_fault(0, FaultCause::IoLost);
        assert_eq!(tuner.collect().map(|b| (b.applied_at, b.declined)), Some((None, None)));
    }
}
