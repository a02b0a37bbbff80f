//! `ControlLaw::step()` never touches the heap, for every controller, through clamping and
//! anti-windup, a live-FRF probe and learning control's period updates. A counting global allocator counts this thread's allocations around the loop.

use galfenol_control::{ControlLaw, ControlLawParams, ControllerKind, DobParams, QFilterKind, Reference, Sine};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(|c| c.get())
}

#[test]
fn step_never_allocates() {
    let reference = Reference::sines(
        &[Sine { amplitude: 2e-6, frequency_hz: 100.0, phase_rad: 0.0 }, Sine { amplitude: 0.5e-6, frequency_hz: 47.0, phase_rad: 1.9 }],
        0.02,
    )
    .unwrap();
    for q in [
        QFilterKind::FourthOrder { bandwidth_hz: 600.0, damping: 0.8 },
        QFilterKind::PaperSecondOrder { cutoff_hz: 500.0, damping: 0.8, derivative_cutoff_hz: 2000.0 },
    ] {
        for kind in ControllerKind::NAMED {
            // The 10 V limit binds: exercises the clamp and anti-windup paths. The standard 9.5 V
            // excitation against it: the excite kind's clamp is exercised by lowering the ceiling
            // below.
            let params = ControlLawParams {
                dob: DobParams { q, back_calculation: true },
                // The closed-loop kinds play a live-FRF probe in the first 3000 ticks.
                probe: (kind != ControllerKind::Excite).then_some(galfenol_control::program::MultisineSegment {
                    period_samples: 500,
                    band_hz: [20.0, 1000.0],
                    spectrum: galfenol_control::excitation::Spectrum::Flat,
                    peak_v: 1.0,
                    transient_periods: 1,
                    measured_periods: 4,
                    seed: 3,
                }),
                // hob and hobdob learn (the reference repeats every second and learning starts at
                // the first boundary after the fade-in: one 10 000-point update inside the loop).
                learning: matches!(kind, ControllerKind::Hob | ControllerKind::HobDob).then_some(
                    galfenol_control::learning::LearningParams {
                        limit_m: 1e-3,
                        ..galfenol_control::learning::LearningParams::new(0.3, 350.0)
                    },
                ),
                ..ControlLawParams::design(kind, 1e-4)
            };
            let mut law = ControlLaw::new(params, reference.clone()).unwrap();
            if kind == ControllerKind::Excite {
                law.set_command_ceiling_v(2.0);
            }
            let before = allocations();
            let mut clamped = 0;
            for k in 0..20_000u64 {
                // PID needs a large error to reach the clamp; the others clamp on the 2 µm / 100 Hz demand.
                let gain = if kind == ControllerKind::Pid { -20.0 } else { 0.9 };
                let y = law.reference_at_tick_m(k) * gain + 1e-9 * ((k % 7) as f64 - 3.0);
                clamped += law.step(k, y).clamped as u32;
            }
            let during = allocations() - before;
            assert_eq!(law.probe_ticks_left(), 0, "{kind}: the probe played out");
            if let Some(l) = law.learning() {
                let s = l.status();
                assert_eq!((s.periods, s.phase), (1, galfenol_control::learning::LearningPhase::Learning), "{kind}: one period learned");
            }
            assert_eq!(during, 0, "{kind} with {q:?}: {during} allocations in 20 000 steps");
            if kind != ControllerKind::NoComp {
                assert!(clamped > 0, "{kind}: the test must exercise the clamp");
            }
        }
    }
}

/// Every kind of reference (issue 17), each under hob+dob with a binding clamp: building may
/// allocate, stepping never does.
#[test]
fn every_reference_kind_steps_without_allocating() {
    use galfenol_control::reference::{Envelope, Move, MoveLimits, Moves, Samples, Shape, Sines, Triangle};
    let times: Vec<f64> = (0..25_001).map(|i| i as f64 * 1e-4).collect();
    let xs: Vec<f64> = times.iter().map(|t| 1e-6 * (2.0 * std::f64::consts::PI * 23.0 * t).sin()).collect();
    let burst = Sines::with_envelopes(&[(
        Sine { amplitude: 1e-6, frequency_hz: 80.0, phase_rad: 0.0 },
        Some(Envelope { start_s: 0.3, end_s: 1.5, ramp_s: 0.1 }),
    )])
    .unwrap();
    let moves: Vec<Move> = (1..=5).map(|k| Move { target_m: k as f64 * 0.5e-6, dwell_s: 0.2 }).collect();
    let limits = MoveLimits { velocity_m_per_s: 1e-3, acceleration_m_per_s2: 2.0, jerk_m_per_s3: 5e3 };
    let scan = Reference::new(Shape::Triangle(Triangle::new(1e-6, 20.0, 0.0, 0.1).unwrap()), 0.1).unwrap();
    let slow = Reference::sines(&[Sine { amplitude: 1.5e-6, frequency_hz: 1.0, phase_rad: 0.0 }], 0.2).unwrap();
    // A decoupled reference r = Ĉ⁻¹·x_d (DESIGN §12).
    let decoupled = Reference::combination(&[(1.0006, scan), (-0.02, slow)]).unwrap();
    let shapes = [
        (Shape::Sines(burst), 0.0),
        (Shape::Triangle(Triangle::new(1e-6, 10.0, 0.0, 0.1).unwrap()), 0.05),
        (Shape::Moves(Moves::new(0.05, &moves, limits).unwrap()), 0.0),
        (Shape::Samples(Samples::new(&times, &xs).unwrap()), 0.1),
        (decoupled.shape().clone(), 0.0),
    ];
    for (shape, fade_in_s) in shapes {
        let name = shape.kind();
        let periodic = matches!(shape, Shape::Triangle(_));
        let reference = Reference::new(shape, fade_in_s).unwrap();
        let params = ControlLawParams {
            command_limit_v: 3.0,
            learning: periodic.then(|| galfenol_control::learning::LearningParams::new(0.3, 350.0)),
            ..ControlLawParams::design(ControllerKind::HobDob, 1e-4)
        };
        let mut law = ControlLaw::new(params, reference).unwrap();
        let before = allocations();
        let mut moved = 0.0f64;
        for k in 0..20_000u64 {
            let y = law.reference_at_tick_m(k) * 0.95;
            moved = moved.max(law.step(k, y).reference_m.abs());
        }
        let during = allocations() - before;
        assert_eq!(during, 0, "{name}: {during} allocations in 20 000 steps");
        assert!(moved > 0.4e-6, "{name}: the reference must move ({moved} m)");
    }
}

#[test]
fn the_learning_update_never_allocates() {
    use galfenol_control::learning::{Correction, Learner, LearningParams};
    // 1 Hz at 10 kHz: the longest period the lab learns.
    let n = 10_000;
    let mut learner = Learner::new(n, 1e-4, LearningParams::new(0.3, 60.0)).unwrap();
    let error: Vec<f64> = (0..n).map(|k| 1e-8 * (k as f64 * 6.283e-4).sin()).collect();
    let (mut a, mut b) = (Correction::zero(n), Correction::zero(n));
    let before = allocations();
    for _ in 0..3 {
        learner.update(&error, &a.at_tick_m, &mut b);
        std::mem::swap(&mut a, &mut b);
    }
    assert_eq!(allocations() - before, 0, "the learning update allocated");
    assert!(a.at_tick_m.iter().any(|&d| d != 0.0), "the update did something");
}
