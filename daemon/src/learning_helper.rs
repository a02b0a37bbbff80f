//! Learning control's update off the real-time thread (DESIGN §9, issue 15): a helper thread runs
//! each law's [`LearningEngine`] (a period-long FFT) and the loop moves period buffers and
//! corrections to and from it through two rtrb queues allocated once.
//!
//! The loop's end ([`LoopLearning`]) never allocates, frees or waits in real time: a message it
//! cannot queue stays in the law's outbox for the next tick; a message of another law goes back to
//! the helper to be dropped there. Only lockstep waits (for the correction due at a period's end,
//! so that a run over the processes equals the in-process one byte for byte).

use galfenol_control::ControlLaw;
use galfenol_control::learning::{FromEngine, LearningEngine, ToEngine};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::Duration;

/// Messages in flight each way: a period's job and two spent corrections per period, with room.
const QUEUE_DEPTH: usize = 32;

/// Engines kept by the helper (each run's law has one; a live parameter set brings a new one).
const MAX_ENGINES: usize = 64;

/// How often an idle helper looks for work. A correction has a whole period to arrive; at 100 Hz
/// that is 10 ms.
const POLL: Duration = Duration::from_micros(250);

/// The loop's end.
pub struct LoopLearning {
    to_helper: rtrb::Producer<ToEngine>,
    from_helper: rtrb::Consumer<FromEngine>,
    /// Messages that could not be handed back (never expected): leaked, never freed here.
    pub leaked: u64,
}

/// What the side that builds laws tells the helper.
enum Arrival {
    /// A new law's engine.
    Engine(Box<LearningEngine>),
    /// The law of this learning id is gone for good: its engine goes too.
    Retire(u64),
}

/// Where the side that builds laws sends their engines (cloneable, never used by the loop).
#[derive(Clone)]
pub struct EngineSender(mpsc::Sender<Arrival>);

impl EngineSender {
    /// Take `law`'s update out of it and give it to the helper (before the law reaches the loop).
    /// A law that does not learn is left alone.
    pub fn adopt(&self, law: &mut ControlLaw) {
        if let Some(engine) = law.learning_mut().and_then(|l| l.detach_engine()) {
            // The helper outlives every law; if it is gone the daemon is shutting down.
            let _ = self.0.send(Arrival::Engine(engine));
        }
    }

    /// `law` is dropped for good (replaced between runs, or handed back by the loop): its engine
    /// and buffers in the helper are freed (a learning period's can be megabytes; without this a
    /// stream of live sets kept up to [`MAX_ENGINES`] of them).
    pub fn retire(&self, law: &ControlLaw) {
        if let Some(l) = law.learning() {
            let _ = self.0.send(Arrival::Retire(l.id()));
        }
    }
}

/// The helper's end: run it on its own thread ([`run_helper`]).
pub struct HelperEnd {
    from_loop: rtrb::Consumer<ToEngine>,
    to_loop: rtrb::Producer<FromEngine>,
    engines: mpsc::Receiver<Arrival>,
}

/// The three ends, allocated once.
pub fn learning_link() -> (LoopLearning, EngineSender, HelperEnd) {
    let (to_helper, from_loop) = rtrb::RingBuffer::new(QUEUE_DEPTH);
    let (to_loop, from_helper) = rtrb::RingBuffer::new(QUEUE_DEPTH);
    let (tx, rx) = mpsc::channel();
    (LoopLearning { to_helper, from_helper, leaked: 0 }, EngineSender(tx), HelperEnd { from_loop, to_loop, engines: rx })
}

impl LoopLearning {
    /// Move what `law`'s learning has to send, and deliver what came back. Wait-free; call once
    /// per tick, after the actuation went out.
    #[inline]
    pub fn service(&mut self, law: &mut ControlLaw) {
        let learning = law.learning_mut();
        if let Some(l) = learning {
            while self.to_helper.slots() > 0 {
                match l.take_outgoing() {
                    Some(m) => {
                        let _ = self.to_helper.push(m);
                    }
                    None => break,
                }
            }
            while let Ok(m) = self.from_helper.pop() {
                if let Err(foreign) = l.deliver(m) {
                    self.discard(foreign);
                }
            }
        } else {
            while let Ok(m) = self.from_helper.pop() {
                self.discard(m);
            }
        }
    }

    /// Lockstep: before stepping `tick`, wait until the correction due at its end has come back
    /// (for at most `timeout`; false if it did not).
    pub fn wait_for_due(&mut self, law: &mut ControlLaw, tick: u64, timeout: Duration, stop: &AtomicBool) -> bool {
        let start = std::time::Instant::now();
        loop {
            self.service(law);
            if !law.learning().is_some_and(|l| l.awaiting(tick)) {
                return true;
            }
            if start.elapsed() > timeout || stop.load(Ordering::Relaxed) {
                return false;
            }
            std::thread::sleep(Duration::from_micros(20));
        }
    }

    #[inline]
    fn discard(&mut self, m: FromEngine) {
        if let Err(rtrb::PushError::Full(m)) = self.to_helper.push(ToEngine::Discard(m)) {
            self.leaked += 1;
            std::mem::forget(m);
        }
    }
}

/// The helper's state: its end of the queues, the engines it knows, replies the loop had no
/// room for.
pub struct Helper {
    end: HelperEnd,
    engines: Vec<LearningEngine>,
    replies: Vec<FromEngine>,
    backlog: std::collections::VecDeque<FromEngine>,
}

impl Helper {
    pub fn new(end: HelperEnd) -> Self {
        Self { end, engines: Vec::new(), replies: Vec::with_capacity(4), backlog: std::collections::VecDeque::new() }
    }

    /// Take the engines sent so far (the oldest go beyond [`MAX_ENGINES`]).
    fn adopt_engines(&mut self) {
        while let Ok(a) = self.end.engines.try_recv() {
            match a {
                Arrival::Engine(e) => {
                    if self.engines.len() == MAX_ENGINES {
                        self.engines.remove(0);
                    }
                    self.engines.push(*e);
                }
                Arrival::Retire(id) => self.engines.retain(|e| e.id() != id),
            }
        }
    }

    /// Handle everything queued; whether there was anything.
    pub fn pump(&mut self) -> bool {
        let mut worked = false;
        // Replies the loop had no room for go first, in order.
        while let Some(r) = self.backlog.pop_front() {
            match self.end.to_loop.push(r) {
                Ok(()) => worked = true,
                Err(rtrb::PushError::Full(r)) => {
                    self.backlog.push_front(r);
                    return worked;
                }
            }
        }
        while let Ok(m) = self.end.from_loop.pop() {
            worked = true;
            let id = match &m {
                ToEngine::Period(job) => job.id,
                ToEngine::Spare { id, .. } => *id,
                ToEngine::Discard(_) => continue,
            };
            if !self.engines.iter().any(|e| e.id() == id) {
                // Its engine was sent before its law reached the loop.
                self.adopt_engines();
            }
            match self.engines.iter_mut().find(|e| e.id() == id) {
                Some(engine) => engine.handle(m, |r| self.replies.push(r)),
                None => tracing::warn!(learning = id, "a learning message for a law the helper does not know: dropped"),
            }
            for r in self.replies.drain(..) {
                if !self.backlog.is_empty() {
                    self.backlog.push_back(r);
                } else if let Err(rtrb::PushError::Full(r)) = self.end.to_loop.push(r) {
                    self.backlog.push_back(r);
                }
            }
            if !self.backlog.is_empty() {
                return worked;
            }
        }
        worked
    }
}

/// The helper thread's body: compute every job that comes, until `done`.
pub fn run_helper(end: HelperEnd, done: Arc<AtomicBool>) {
    let mut helper = Helper::new(end);
    while !done.load(Ordering::Relaxed) {
        if !helper.pump() {
            // No law that learns yet (the usual deployment): no need to wake 4000 times a second.
            // A law's engine arrives before the law reaches the loop, a period ahead of its first job.
            helper.adopt_engines();
            std::thread::sleep(if helper.engines.is_empty() { IDLE_POLL } else { POLL });
        }
    }
}

/// How often a helper that knows no engine looks for one.
const IDLE_POLL: Duration = Duration::from_millis(5);

#[cfg(test)]
mod tests {
    use super::*;
    use galfenol_control::ControlLawParams;
    use galfenol_control::learning::LearningParams;

    fn law() -> ControlLaw {
        let config = galfenol_settings::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/default.toml")).unwrap();
        let scenario = config.scenario("100hz").unwrap();
        let params = ControlLawParams { learning: Some(LearningParams::new(0.3, 350.0)), ..config.controller };
        ControlLaw::new(scenario.law_params(params), scenario.reference.clone()).unwrap()
    }

    #[test]
    fn the_helper_computes_what_the_inline_law_computes() {
        let (mut inline, mut detached) = (law(), law());
        let (mut lp, engines, helper) = learning_link();
        engines.adopt(&mut detached);
        let done = Arc::new(AtomicBool::new(false));
        let thread = {
            let done = Arc::clone(&done);
            std::thread::spawn(move || run_helper(helper, done))
        };
        let stop = AtomicBool::new(false);
        for tick in 0..3000u64 {
            // A made-up stage: 97 % of the reference.
            let y = 0.97 * inline.reference_at_tick_m(tick);
            assert!(lp.wait_for_due(&mut detached, tick, Duration::from_secs(10), &stop), "tick {tick}");
            let (a, b) = (inline.step(tick, y), detached.step(tick, y));
            assert_eq!(a, b, "tick {tick}");
            lp.service(&mut detached);
        }
        let (s, t) = (inline.learning().unwrap().status(), detached.learning().unwrap().status());
        assert!(s.iteration > 20, "{s:?}");
        assert_eq!(s, t);
        done.store(true, Ordering::Relaxed);
        thread.join().unwrap();
        assert_eq!(lp.leaked, 0);
    }

    #[test]
    fn results_of_another_law_go_back_to_be_dropped() {
        let (mut old, mut new) = (law(), law());
        let (mut lp, engines, helper) = learning_link();
        engines.adopt(&mut old);
        engines.adopt(&mut new);
        let mut helper = Helper::new(helper);
        // The old law sends its first period's job (100 Hz, learning from tick 200); the helper
        // answers after the switch to the new law.
        for tick in 0..300u64 {
            old.step(tick, 0.97 * old.reference_at_tick_m(tick));
        }
        lp.service(&mut old);
        assert!(helper.pump());
        lp.service(&mut new);
        assert_eq!(new.learning().unwrap().status().iteration, 0);
        // The old law's correction and buffer went back as discards, and are dropped there.
        assert_eq!(lp.to_helper.slots(), QUEUE_DEPTH - 2);
        assert!(helper.pump());
        assert_eq!(lp.to_helper.slots(), QUEUE_DEPTH);
        assert_eq!(lp.leaked, 0);
    }

    #[test]
    fn a_retired_law_takes_its_engine_with_it() {
        let (mut a, mut b, plain) = (
            law(),
            law(),
            ControlLaw::new(
                galfenol_control::ControlLawParams::design(galfenol_control::ControllerKind::Hob, 1e-4),
                galfenol_control::Reference::zero(),
            )
            .unwrap(),
        );
        let (_lp, engines, helper) = learning_link();
        engines.adopt(&mut a);
        engines.adopt(&mut b);
        let mut helper = Helper::new(helper);
        helper.adopt_engines();
        assert_eq!(helper.engines.len(), 2);
        engines.retire(&a);
        engines.retire(&plain); // a law that does not learn: nothing to retire
        helper.adopt_engines();
        let ids: Vec<u64> = helper.engines.iter().map(LearningEngine::id).collect();
        assert_eq!(ids, vec![b.learning().unwrap().id()], "only the retired law's engine is gone");
    }
}
