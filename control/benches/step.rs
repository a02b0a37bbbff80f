//! One `step()` of each controller, including the reference generator, at a 10 kHz period.
use criterion::{Criterion, criterion_group, criterion_main};
use galfenol_control::{ControlLaw, ControlLawParams, ControllerKind, DobParams, NominalModel, PidParams, QFilterKind, Reference, Sine};
use std::hint::black_box;

fn params(kind: ControllerKind) -> ControlLawParams {
    ControlLawParams {
        kind,
        sample_period_s: 1e-4,
        model: NominalModel::PAPER,
        command_limit_v: 10.0,
        dob: DobParams { q: QFilterKind::FourthOrder { bandwidth_hz: 600.0, damping: 0.8 }, back_calculation: false },
        pid: PidParams::DESIGN,
        observer_anti_windup: true,
        hob_substeps: 2,
        slope_floor_fraction: 0.05,
    }
}

fn bench(c: &mut Criterion) {
    let reference = Reference::new(
        &[
            Sine { amplitude: 0.24e-6, frequency_hz: 5.0, phase_rad: 0.0 },
            Sine { amplitude: 0.18e-6, frequency_hz: 23.0, phase_rad: 0.7 },
            Sine { amplitude: 0.15e-6, frequency_hz: 47.0, phase_rad: 1.9 },
            Sine { amplitude: 0.15e-6, frequency_hz: 89.0, phase_rad: 2.6 },
        ],
        0.2,
    )
    .unwrap();
    let mut group = c.benchmark_group("step");
    for kind in ControllerKind::ALL {
        let mut law = ControlLaw::new(params(kind), reference).unwrap();
        let mut tick = 0u64;
        group.bench_function(kind.name(), |b| {
            b.iter(|| {
                // Walk through the whole 1.5 s scenario and around again so every branch is hit.
                tick = (tick + 1) % 15_000;
                let y = law.reference_at_tick_m(tick) * 0.99;
                black_box(law.step(black_box(tick), black_box(y)))
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
