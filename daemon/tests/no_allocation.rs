//! The daemon's loop thread makes no heap allocation except the one iceoryx2 0.10 makes per loan
//! (DESIGN §8). A counting global allocator counts this thread's allocations while the real loop
//! (`control_loop::run`, lockstep, real iceoryx2 ports) runs 30 000 ticks against the plant
//! simulator serving on another thread; and a real-time run through faults, recoveries and the
//! resume ramp (samples corrupted by the simulator's fault injection), against a simulator clocked
//! by the release grid (so both the notified and the un-notified send run), allocates no more;
//! nor does one whose actuations carry predictions (made on their helper thread) through a stall.

use galfenol_bus::ServiceNames;
use galfenol_control::{ControlLaw, ControlLawParams, ControllerKind};
use galfenol_daemon::control_loop::{self, LoopParams, LoopShared};
use galfenol_daemon::io::DaemonIo;
use galfenol_daemon::io_watch::IoWatch;
use galfenol_daemon::law_slot::LawChange;
use galfenol_daemon::record::{Counters, Record, RunEnd};
use galfenol_plant_sim::inject::Injection;
use galfenol_plant_sim::{ServeOptions, serve};
use galfenol_settings::{TimingMode, WaitMode};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn note() {
    // try_with: the allocator may run while thread-locals are being torn down.
    let _ = COUNTING.try_with(|on| {
        if on.get() {
            let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        }
    });
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn run_counted(kind: ControllerKind, scenario: &str, mode: TimingMode, sim_wait: WaitMode, inject: &[&str]) -> Counters {
    run_counted_with_applies(kind, scenario, mode, sim_wait, inject, With::default()).0
}

/// What a counted run does besides the loop: new laws offered, learning, look-ahead.
#[derive(Default, Clone, Copy)]
struct With {
    applies: u64,
    learning: bool,
    lookahead: bool,
}

/// [`run_counted`] while `applies` new laws are offered to the running loop, one after the
/// other, from another thread (hobdob at f_b 450 and 600 Hz and hob in turn), as the parameter
/// service will.
fn run_counted_with_applies(
    kind: ControllerKind,
    scenario: &str,
    mode: TimingMode,
    sim_wait: WaitMode,
    inject: &[&str],
    with: With,
) -> (Counters, Option<galfenol_control::learning::LearningStatus>) {
    let With { applies, learning, lookahead } = with;
    // One at a time, machine-wide: a real-time run beside spinning lockstep runs would be late all the time.
    let _serial = galfenol_tests::realtime_lock();
    let config = galfenol_settings::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/default.toml")).unwrap();
    let instance = format!("noalloc-{}-{}-{mode:?}", std::process::id(), kind.name());
    let names = ServiceNames::new(&instance).unwrap();
    let run_id = config.scenarios.iter().position(|s| s.name == scenario).unwrap() as u32;

    let stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let sim = {
        let (config, names, stop) = (config.clone(), names.clone(), Arc::clone(&stop));
        let inject: Vec<Injection> = inject.iter().map(|s| s.parse().unwrap()).collect();
        std::thread::spawn(move || {
            // As galfenol-plant-sim does: a clocked simulator must wake on the grid, not 50 µs after.
            galfenol_rt::setup::set_timer_slack_ns(1).unwrap();
            if mode == TimingMode::Realtime {
                // The shipped layout: below the loop on its CPU (degrades quietly without privilege).
                let _ = galfenol_rt::setup::pin_current_thread(1);
                let _ = galfenol_rt::setup::set_fifo(70);
            }
            let opts = ServeOptions {
                config,
                seed: None,
                noise_free: false,
                wait: sim_wait,
                max_runs: Some(1),
                inject,
                breaks: Vec::new(),
                health: None,
            };
            serve(&opts, &names, &stop, || ready_tx.send(()).unwrap()).unwrap()
        })
    };
    ready_rx.recv().unwrap();

    let node = galfenol_bus::ports::node("noalloc-daemon").unwrap();
    let io = DaemonIo::new(&node, &names, WaitMode::Spin).unwrap();
    let scenario = &config.scenarios[run_id as usize];
    // Learning (issue 15): the update runs on a helper thread, as in the daemon.
    let learning_params = learning.then(|| galfenol_control::learning::LearningParams::new(0.3, 60.0));
    // Riding through a stall (issue 29): the predictions come from a helper thread.
    let lookahead_params = lookahead.then_some(galfenol_control::lookahead::LookaheadParams { horizon_ticks: 100, refresh_ticks: 10 });
    let mut law = ControlLaw::new(
        ControlLawParams { kind, learning: learning_params, lookahead: lookahead_params, ..config.controller },
        scenario.reference.clone(),
    )
    .unwrap();
    let (mut feed, mut receiver, others) = galfenol_daemon::feed::feed();
    let galfenol_daemon::feed::FeedOthers { mut tuner, law_helpers, learning_helper, lookahead_helper } = others;
    law_helpers.adopt(run_id, 0, &mut law);
    let helper_done = Arc::new(AtomicBool::new(false));
    let helper = {
        let done = Arc::clone(&helper_done);
        std::thread::spawn(move || galfenol_daemon::learning_helper::run_helper(learning_helper, done))
    };
    let predictor = galfenol_daemon::lookahead_helper::Helper::new(lookahead_helper);
    let predictions_made = Arc::clone(&predictor.made);
    let predictor = {
        let done = Arc::clone(&helper_done);
        std::thread::spawn(move || galfenol_daemon::lookahead_helper::run_helper(predictor, done))
    };
    // Set once the run is over: a tuning thread still waiting then stops (a clear failure below,
    // never a hang). 100 switches take a few ms of a 3 s run.
    let run_over = Arc::new(AtomicBool::new(false));
    let tuning = {
        let (controller, reference) = (config.controller, config.scenarios[run_id as usize].reference.clone());
        let run_over = Arc::clone(&run_over);
        std::thread::spawn(move || {
            let mut applied = 0u64;
            let mut offered = 0u64;
            while applied < applies && !run_over.load(Ordering::Acquire) {
                if let Some(back) = tuner.collect() {
                    applied += u64::from(back.applied_at.is_some());
                    drop(back); // the old law is freed here, off the loop
                }
                if offered == applied && offered < applies {
                    let mut p = ControlLawParams {
                        kind: if offered % 3 == 2 { ControllerKind::Hob } else { ControllerKind::HobDob },
                        ..controller
                    };
                    if let galfenol_control::QFilterKind::FourthOrder { damping, .. } = p.dob.q {
                        let bandwidth_hz = if offered.is_multiple_of(2) { 450.0 } else { 600.0 };
                        p.dob.q = galfenol_control::QFilterKind::FourthOrder { bandwidth_hz, damping };
                    }
                    let law = Box::new(LawChange::new(run_id, offered + 1, 200, ControlLaw::new(p, reference.clone()).unwrap(), None));
                    if tuner.offer(law).is_ok() {
                        offered += 1;
                    }
                }
                std::thread::sleep(std::time::Duration::from_micros(200));
            }
            applied
        })
    };
    let drained = std::thread::spawn(move || {
        let mut ticks = 0u64;
        loop {
            while receiver.counters.pop().is_ok() {}
            match receiver.records.pop() {
                Ok(Record::Tick(_)) => ticks += 1,
                Ok(Record::RunEnded { .. }) => return ticks,
                Ok(_) => {}
                Err(_) => std::thread::yield_now(),
            }
        }
    });
    // The configuration's parameters (50 ms resume ramp, 100 recovery ticks, skip), with a start
    // delay that is not needed here, a timeout long enough for a cold machine, and the hand-over
    // yield on (so that the test covers it).
    let mut params = LoopParams::from_config(&config, run_id, mode);
    params.start_delay_ns = 1_000_000;
    params.sample_timeout_ns = 10_000_000_000;
    params.yield_to_io = true;
    if lookahead {
        // 3 ms missed at 1.5 s: the actuations carried predictions, the resume steps the law
        // through what the stage got.
        params.test_stall = Some((15_000, 30));
    }
    assert_eq!((params.rules.recovery_ticks, params.rules.resume_ramp_ticks), (100, 500));
    let loop_stop = AtomicBool::new(false);
    if mode == TimingMode::Realtime {
        // The loop as the daemon runs it: FIFO 80 on CPU 1 (this test's own thread).
        let _ = galfenol_rt::setup::pin_current_thread(1);
        let _ = galfenol_rt::setup::set_fifo(80);
    }

    COUNTING.with(|c| c.set(true));
    let before = ALLOCATIONS.with(Cell::get);
    let heartbeat = std::sync::atomic::AtomicU64::new(0);
    let (watch, clears) = (IoWatch::default(), galfenol_daemon::clear_request::ClearMailbox::default());
    let shared = LoopShared { stop: &loop_stop, heartbeat: &heartbeat, watch: &watch, clear: &clears };
    let (end, counters) = control_loop::run(&mut law, &io, &params, &mut feed, &shared).unwrap();
    let allocations = ALLOCATIONS.with(Cell::get) - before;
    COUNTING.with(|c| c.set(false));

    run_over.store(true, Ordering::Release);
    helper_done.store(true, Ordering::Relaxed);
    helper.join().unwrap();
    predictor.join().unwrap();
    if lookahead {
        assert!(predictions_made.load(Ordering::Relaxed) >= counters.ticks / 20, "a prediction every 10 ticks, mostly");
        assert!(feed.lookahead.counts.replayed_ticks >= 30, "the stall's releases were stepped: {:?}", feed.lookahead.counts);
    } else {
        assert_eq!(predictions_made.load(Ordering::Relaxed), 0);
    }
    assert_eq!(end, RunEnd::Completed);
    assert_eq!(tuning.join().unwrap(), applies, "every offered law was applied");
    assert_eq!(counters.parameter_changes, applies);
    assert_eq!(counters.parameter_generation, applies);
    assert_eq!(heartbeat.load(Ordering::Relaxed), scenario.ticks, "one heartbeat per tick");
    assert_eq!(counters.ticks, scenario.ticks);
    assert!(counters.ticks >= 10_000);
    assert_eq!(drained.join().unwrap(), scenario.ticks, "every tick reached the telemetry queue");
    // ARM + one actuation per tick + END_OF_RUN: one iceoryx2 loan each, nothing else.
    assert_eq!(counters.loans, scenario.ticks + 2);
    assert_eq!(allocations, counters.loans, "{kind}: {allocations} allocations for {} loans", counters.loans);
    // The simulator serves one run (max_runs = 1): it exits once it has handled END_OF_RUN.
    let summary = sim.join().unwrap();
    let _ = stop.load(Ordering::Relaxed);
    match mode {
        // The ARM answer, then one sample per actuation.
        TimingMode::Lockstep => assert_eq!(summary.samples, scenario.ticks + 1),
        // The ARM answer, then one per release of the grid until END_OF_RUN (skipped ones too).
        TimingMode::Realtime => assert!(summary.samples >= counters.ticks, "{summary:?} {counters:?}"),
    }
    (counters, law.learning().map(|l| *l.status()))
}

#[test]
fn hobdob_loop_allocates_only_per_loan() {
    run_counted(ControllerKind::HobDob, "1hz", TimingMode::Lockstep, WaitMode::Spin, &[]);
}

#[test]
fn pid_loop_allocates_only_per_loan() {
    run_counted(ControllerKind::Pid, "nonperiodic+disturbance", TimingMode::Lockstep, WaitMode::Spin, &[]);
}

#[test]
fn realtime_faults_and_recoveries_allocate_only_per_loan() {
    // 40 NaN in a row fault the loop (bad samples: 10 rejected in a row, even if some arrive late),
    // 60 missing ones (I/O lost: 20 in a row); each recovers after 100 good samples and ramps for
    // 500 ticks; bursts of 30 of every other kind are rejected (each burst faults too). A burst is
    // long so that some of it is taken on time even on a late day: a sample that arrives after its
    // tick is discarded as late, and an ahead one that arrives with the expected sample is
    // displaced by it, neither rejected (a CI run with 5 % late ticks lost all 5 of a short burst).
    let c = run_counted(
        ControllerKind::HobDob,
        "1hz",
        TimingMode::Realtime,
        WaitMode::Clock,
        &[
            "nan@2000x40",
            "drop@20000x60",
            "duplicate@9000x5",
            "time-backwards@10000x30",
            "sequence-ahead@11000x30",
            "out-of-range@12000x30",
            "inf@13000x30",
        ],
    );
    assert!(c.faults_bad_samples >= 1 && c.faults_io_lost >= 1 && c.recoveries >= 2, "{c:?}");
    assert!(c.rejected.iter().all(|&n| n >= 1), "every kind of rejection happened: {c:?}");
    // Clocked: notified are the ARM, tick 0, the ticks in fault and END_OF_RUN, not every tick.
    assert!(c.notifications >= 3 + c.fault_ticks && c.notifications < c.ticks / 2, "{c:?}");
}

#[test]
fn a_realtime_run_with_100_law_switches_allocates_only_per_loan() {
    // Live tuning's path (issue 13): 100 new laws, built on another thread, taken by the loop at
    // the start of a tick, switched to bumplessly, the old one handed back to be freed there.
    let (c, _) = run_counted_with_applies(
        ControllerKind::HobDob,
        "1hz",
        TimingMode::Realtime,
        WaitMode::Clock,
        &[],
        With { applies: 100, ..With::default() },
    );
    assert_eq!(c.parameter_changes, 100);
}

#[test]
fn a_learning_loop_allocates_only_per_loan_with_its_update_on_the_helper() {
    // Lab 1 Hz, 3 s: periods of 10 000 ticks from 1 s; each period's error goes to the helper
    // thread and its correction comes back (the loop waits for it in lockstep).
    let (_, learning) = run_counted_with_applies(
        ControllerKind::HobDob,
        "1hz",
        TimingMode::Lockstep,
        WaitMode::Spin,
        &[],
        With { learning: true, ..With::default() },
    );
    let s = learning.expect("the law learns");
    assert_eq!((s.periods, s.iteration, s.late_updates, s.leaked_messages), (2, 1, 0, 0), "{s:?}");
}

#[test]
fn a_learning_realtime_run_through_faults_allocates_only_per_loan_and_resets_on_recovery() {
    let (c, learning) = run_counted_with_applies(
        ControllerKind::HobDob,
        "1hz",
        TimingMode::Realtime,
        WaitMode::Clock,
        &["nan@12000x40", "drop@25000x60"],
        With { learning: true, ..With::default() },
    );
    let s = learning.expect("the law learns");
    assert!(c.recoveries >= 2, "{c:?}");
    // One reset per recovery (the run's own start is the law's construction).
    assert_eq!(s.resets, c.recoveries, "{s:?}");
    assert_eq!(s.leaked_messages, 0);
}

#[test]
fn a_realtime_run_with_its_predictions_on_a_helper_and_a_stall_allocates_only_per_loan() {
    // Riding through a stall (issue 29): every actuation carries the predictions the helper made
    // from the loop's state; after the 3 ms stall the loop steps the releases it missed.
    let (c, _) = run_counted_with_applies(
        ControllerKind::HobDob,
        "1hz",
        TimingMode::Realtime,
        WaitMode::Clock,
        &[],
        With { lookahead: true, ..With::default() },
    );
    assert!(c.skipped >= 30, "the stall's releases were skipped: {c:?}");
}
