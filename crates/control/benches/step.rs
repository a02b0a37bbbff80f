//! One `step()` of each controller, including the reference generator, at 10 kHz, under realistic
//! conditions: the measurements replayed are those of a closed-loop HOB+DOB run of the lab
//! nonperiodic scenario on a simple nominal plant model (`closed_loop_measurements`: no clamping,
//! small errors), so the DOB and the anti-windup take the paths they take in operation.
use criterion::{Criterion, criterion_group, criterion_main};
use galfenol_control::filter::Tdf2;
use galfenol_control::tustin::ContinuousTf;
use galfenol_control::{ControlLaw, ControlLawParams, ControllerKind, NominalModel, Reference, Sine};
use std::hint::black_box;

fn params(kind: ControllerKind) -> ControlLawParams {
    ControlLawParams::design(kind, 1e-4)
}

/// The measurements of a closed-loop HOB+DOB run of `reference` on a simple nominal plant: the
/// amplifier, a linear force law at a slope between the Bouc-Wen branches (0.004 N/A, between
/// 0.00125 just after a reversal and 0.0069 saturated, DESIGN §2) and the mechanics, Tustin at
/// 10 kHz, one period from command to measurement, with 2 nm of pseudo-random sensor noise.
fn closed_loop_measurements(reference: &Reference, ticks: u64) -> Vec<f64> {
    let m = NominalModel::PAPER;
    let (tau, a1, a0) = (m.amplifier.time_constant_s, m.mechanics.a1, m.mechanics.a0);
    let slope_n_per_a = 0.004;
    // K1·k·b0 / ((1 + τs)(s² + a1·s + a0)), ascending powers of s.
    let plant = ContinuousTf::new(&[m.amplifier.gain_a_per_v * slope_n_per_a * m.mechanics.b0], &[a0, a1 + tau * a0, 1.0 + tau * a1, tau]);
    let mut plant = Tdf2::new(plant.tustin(1e-4).expect("the plant discretizes"));
    let mut law = ControlLaw::new(params(ControllerKind::HobDob), reference.clone()).unwrap();
    let mut state = 0x2545_f491_4f6c_dd1d_u64;
    let mut position_m = 0.0;
    let mut worst_m: f64 = 0.0;
    let measured: Vec<f64> = (0..ticks)
        .map(|k| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            // Uniform with 2 nm rms: width 2·√3·2 nm.
            let noise_m = ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 6.93e-9;
            let y = position_m + noise_m;
            let out = law.step(k, y);
            if k as f64 * 1e-4 > reference.fade_in_s() {
                worst_m = worst_m.max((out.reference_m - position_m).abs());
            }
            position_m = plant.step(out.command_v);
            y
        })
        .collect();
    // A realistic loop tracks within a fraction of its 0.5 µm reference; a broken one would not.
    assert!(worst_m < 0.1e-6, "the closed loop does not track: {worst_m} m");
    measured
}

fn bench(c: &mut Criterion) {
    let reference = Reference::sines(
        &[
            Sine { amplitude: 0.24e-6, frequency_hz: 5.0, phase_rad: 0.0 },
            Sine { amplitude: 0.18e-6, frequency_hz: 23.0, phase_rad: 0.7 },
            Sine { amplitude: 0.15e-6, frequency_hz: 47.0, phase_rad: 1.9 },
            Sine { amplitude: 0.15e-6, frequency_hz: 89.0, phase_rad: 2.6 },
        ],
        0.2,
    )
    .unwrap();
    const TICKS: u64 = 15_000;
    let measured = closed_loop_measurements(&reference, TICKS);
    let mut group = c.benchmark_group("step");
    // One law stepped through the replayed measurements, reset at their end.
    let mut bench_law = |name: &str, law: ControlLawParams| {
        let mut law = ControlLaw::new(law, reference.clone()).unwrap();
        let mut tick = 0u64;
        group.bench_function(name, |b| {
            b.iter(|| {
                tick += 1;
                if tick == TICKS {
                    tick = 0;
                    law.reset();
                }
                black_box(law.step(black_box(tick), black_box(measured[tick as usize])))
            })
        });
    };
    for kind in ControllerKind::ALL {
        bench_law(kind.name(), params(kind));
    }
    // hobdob learning the repeating error (issue 15): the per-tick part (the correction's lookup
    // and the error's record). The reference repeats every 10 000 ticks and learning starts at
    // the first boundary after the fade-in, so no period update (a 10 000-point FFT, for a helper
    // thread) falls inside these 15 000 ticks.
    let learning =
        ControlLawParams { learning: Some(galfenol_control::learning::LearningParams::new(0.3, 350.0)), ..params(ControllerKind::HobDob) };
    bench_law("hobdob+learning", learning);
    group.finish();

    // The Bouc-Wen power |h|^n in a dependent chain (as RK4 stages use it), `powf` against the
    // tabulated FixedPower, in the same run: the latency that bounds the HOB's step.
    let mut power = c.benchmark_group("power_chain_of_8");
    let fixed = galfenol_control::power::FixedPower::new(1.12);
    power.bench_function("powf", |b| {
        b.iter(|| {
            let mut h = black_box(0.731f64);
            for _ in 0..8 {
                h = 0.9 * h.abs().powf(1.12) + 0.05;
            }
            black_box(h)
        })
    });
    power.bench_function("fixed_power", |b| {
        b.iter(|| {
            let mut h = black_box(0.731f64);
            for _ in 0..8 {
                h = 0.9 * fixed.of(h) + 0.05;
            }
            black_box(h)
        })
    });
    power.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
