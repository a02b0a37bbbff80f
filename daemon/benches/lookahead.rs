//! What riding through a stall costs (issue 29, DESIGN §13): on the loop, one tick of hobdob with
//! the look-ahead's hand-over (the error every tick, the law's state every `refresh_ticks`, the
//! newest prediction taken and attached) against the step alone, in the same run; on the helper,
//! one prediction (restore the state, step a horizon and its slack ahead), from which its CPU
//! share at a refresh follows.
//!
//! The measurements replayed are a closed-loop run of lab 100 Hz against the twin (in-process), so
//! the observers take the paths they take in operation. A block of 10 ticks (one refresh) is
//! timed at a time; between two blocks the helper makes its prediction, untimed, as it would on its
//! own CPU.
use criterion::{Criterion, criterion_group, criterion_main};
use galfenol_control::lookahead::LookaheadParams;
use galfenol_control::{ControlLaw, ControlLawParams, ControllerKind};
use galfenol_daemon::lookahead_helper::{Helper, LawKey, lookahead_link};
use std::hint::black_box;
use std::path::Path;
use std::time::{Duration, Instant};

const REFRESH_TICKS: u32 = 10;
const KEY: LawKey = LawKey { run_id: 1, generation: 0 };

fn bench(c: &mut Criterion) {
    let config = galfenol_settings::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/default.toml")).unwrap();
    let scenario = config.scenario("100hz").unwrap();
    let params = |lookahead| ControlLawParams { kind: ControllerKind::HobDob, lookahead, ..config.controller };
    let rows = galfenol_experiment::lockstep::run_lockstep(params(None), scenario, scenario.twin.clone(), |_| {}).unwrap();
    let measured: Vec<f64> = rows.iter().map(|r| r.signals.measured_m).collect();
    let ticks = measured.len() as u64;
    let lookahead = Some(LookaheadParams { horizon_ticks: 100, refresh_ticks: REFRESH_TICKS });
    let build = |lookahead| ControlLaw::new(scenario.law_params(params(lookahead)), scenario.reference.clone()).unwrap();

    let mut group = c.benchmark_group("tick");
    // The step alone, 10 ticks per timed block; between blocks the same prediction is made
    // (untimed), so that both arms start their blocks with the caches it leaves (on the daemon
    // it runs on another CPU).
    {
        let mut law = build(None);
        let shadow = build(lookahead);
        let (mut lp, copies, end) = lookahead_link();
        copies.send(KEY, &shadow);
        let mut helper = Helper::new(end);
        let mut tick = 0u64;
        group.bench_function("hobdob (10 ticks)", |b| {
            b.iter_custom(|blocks| {
                let mut spent = Duration::ZERO;
                for _ in 0..blocks {
                    let start = Instant::now();
                    for _ in 0..REFRESH_TICKS {
                        tick += 1;
                        black_box(law.step(tick, measured[tick as usize]));
                    }
                    spent += start.elapsed();
                    lp.begin_run();
                    lp.after_step(KEY, &shadow, tick, 0.0);
                    helper.pump();
                    if tick + u64::from(REFRESH_TICKS) >= ticks {
                        law.reset();
                        tick = 0;
                    }
                }
                spent
            })
        });
    }
    // The step and the loop's side of the look-ahead; the helper predicts between blocks.
    {
        let mut law = build(lookahead);
        let (mut lp, copies, end) = lookahead_link();
        copies.send(KEY, &law);
        let mut helper = Helper::new(end);
        let mut tick = 0u64;
        group.bench_function("hobdob+lookahead (10 ticks)", |b| {
            b.iter_custom(|blocks| {
                let mut spent = Duration::ZERO;
                for _ in 0..blocks {
                    let start = Instant::now();
                    for _ in 0..REFRESH_TICKS {
                        tick += 1;
                        let out = law.step(tick, measured[tick as usize]);
                        lp.after_step(KEY, &law, tick, out.error_m);
                        black_box(lp.for_actuation(KEY, tick, out.command_v, 99));
                    }
                    spent += start.elapsed();
                    helper.pump();
                    if tick + u64::from(REFRESH_TICKS) >= ticks {
                        law.reset();
                        lp.begin_run();
                        tick = 0;
                    }
                }
                spent
            })
        });
        assert_eq!(lp.counts.dropped, 0, "the helper took every state");
    }
    group.finish();

    // The helper's prediction: restore, then a horizon of 100 and its slack (26 ticks at refresh 10).
    let mut group = c.benchmark_group("helper");
    {
        let mut law = build(lookahead);
        let (mut lp, copies, end) = lookahead_link();
        copies.send(KEY, &law);
        let mut helper = Helper::new(end);
        for tick in 0..1000u64 {
            let out = law.step(tick, measured[tick as usize]);
            lp.after_step(KEY, &law, tick, out.error_m);
            helper.pump();
            lp.for_actuation(KEY, tick, out.command_v, 99);
        }
        group.bench_function("one prediction (126 ticks)", |b| {
            b.iter(|| {
                // A fresh state each time (the queue takes it: the helper drained the last).
                lp.begin_run();
                lp.after_step(KEY, &law, 999, 0.0);
                black_box(helper.pump());
                lp.for_actuation(KEY, 999, 0.0, 99);
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
