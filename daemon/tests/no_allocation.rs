//! The daemon's loop thread makes no heap allocation except the one iceoryx2 0.10 makes per loan
//! (DESIGN §8). A counting global allocator counts this thread's allocations while the real loop
//! (`control_loop::run`, lockstep, real iceoryx2 ports) runs 30 000 ticks against the plant
//! simulator serving on another thread.

use galfenol_bus::ServiceNames;
use galfenol_control::{ControlLaw, ControlLawParams, ControllerKind};
use galfenol_daemon::control_loop::{self, LoopParams};
use galfenol_daemon::io::DaemonIo;
use galfenol_daemon::record::{Record, RunEnd};
use galfenol_plant_sim::{ServeOptions, serve};
use galfenol_settings::{OverrunPolicy, TimingMode, WaitMode};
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

fn run_counted(kind: ControllerKind, scenario: &str) {
    let config = galfenol_settings::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/default.toml")).unwrap();
    let instance = format!("noalloc-{}-{}", std::process::id(), kind.name());
    let names = ServiceNames::new(&instance).unwrap();
    let run_id = config.scenarios.iter().position(|s| s.name == scenario).unwrap() as u32;

    let stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let sim = {
        let (config, names, stop) = (config.clone(), names.clone(), Arc::clone(&stop));
        std::thread::spawn(move || {
            let opts = ServeOptions { config, seed: None, noise_free: false, wait: WaitMode::Spin, max_runs: Some(1) };
            serve(&opts, &names, &stop, || ready_tx.send(()).unwrap()).unwrap()
        })
    };
    ready_rx.recv().unwrap();

    let node = galfenol_bus::ports::node("noalloc-daemon").unwrap();
    let io = DaemonIo::new(&node, &names, WaitMode::Spin).unwrap();
    let scenario = &config.scenarios[run_id as usize];
    let mut law = ControlLaw::new(ControlLawParams { kind, ..config.controller }, scenario.reference).unwrap();
    let (mut producer, mut consumer) = rtrb::RingBuffer::<Record>::new(1 << 16);
    let drained = std::thread::spawn(move || {
        let mut ticks = 0u64;
        loop {
            match consumer.pop() {
                Ok(Record::Tick(_)) => ticks += 1,
                Ok(Record::RunEnded { .. }) => return ticks,
                Ok(_) => {}
                Err(_) => std::thread::yield_now(),
            }
        }
    });
    let params = LoopParams {
        run_id,
        ticks: scenario.ticks,
        period_ns: 100_000,
        mode: TimingMode::Lockstep,
        overrun_policy: OverrunPolicy::Skip,
        start_delay_ns: 0,
        max_consecutive_misses: 100,
        sample_timeout_ns: 10_000_000_000,
    };
    let loop_stop = AtomicBool::new(false);

    COUNTING.with(|c| c.set(true));
    let before = ALLOCATIONS.with(Cell::get);
    let heartbeat = std::sync::atomic::AtomicU64::new(0);
    let (end, counters) = control_loop::run(&mut law, &io, &params, &mut producer, &loop_stop, &heartbeat).unwrap();
    let allocations = ALLOCATIONS.with(Cell::get) - before;
    COUNTING.with(|c| c.set(false));

    assert_eq!(end, RunEnd::Completed);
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
    assert_eq!(summary.periods, scenario.ticks);
}

#[test]
fn hobdob_loop_allocates_only_per_loan() {
    run_counted(ControllerKind::HobDob, "1hz");
}

#[test]
fn pid_loop_allocates_only_per_loan() {
    run_counted(ControllerKind::Pid, "nonperiodic+disturbance");
}
