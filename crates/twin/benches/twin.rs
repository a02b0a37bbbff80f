//! One twin period (10 kHz, the full §5 twin: mode, delay, noise, disturbance).
use criterion::{Criterion, criterion_group, criterion_main};
use galfenol_control::model::{AmplifierParams, BoucWenParams, MechanicsParams};
use galfenol_control::reference::{Sine, Sines};
use galfenol_twin::{StructuralMode, Twin, TwinParams};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let p = TwinParams {
        sample_period_s: 1e-4,
        amplifier: AmplifierParams { gain_a_per_v: 0.198, time_constant_s: 1.56e-3 },
        hysteresis: BoucWenParams { k_l_n_per_a: 0.006969, k_h_n_per_a: 0.008585, alpha: -0.4455, beta: 0.3193, gamma: -0.1067, n: 1.13 },
        mechanics: MechanicsParams { b0: 33.609, a1: 840.02, a0: 94743.0 },
        structural_mode: Some(StructuralMode { frequency_hz: 1800.0, damping: 0.04 }),
        transport_delay_s: 20e-6,
        max_substep_s: 25e-6,
        dac_limit_v: 10.0,
        disturbance_v: Sines::new(&[Sine { amplitude: 0.4, frequency_hz: 15.0, phase_rad: 0.0 }]).unwrap(),
        sensor_noise_rms_m: 2e-9,
        seed: 1,
    };
    let mut twin = Twin::new(p).unwrap();
    let mut k = 0u64;
    c.bench_function("twin_period", |b| {
        b.iter(|| {
            k += 1;
            twin.advance(black_box(5.0 * (k as f64 * 0.0628).sin()));
            black_box(twin.measurement())
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
