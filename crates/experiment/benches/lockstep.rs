//! A whole scenario in lockstep (controller + twin, in-process): ticks per second.
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use galfenol_control::ControllerKind;
use galfenol_experiment::run_lockstep;
use std::path::Path;

fn bench(c: &mut Criterion) {
    let cfg = galfenol_settings::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml")).unwrap();
    let scenario = cfg.scenario("100hz").unwrap().clone();
    let mut group = c.benchmark_group("lockstep_lab_100hz");
    group.throughput(Throughput::Elements(scenario.ticks));
    group.sample_size(30);
    for kind in [ControllerKind::Hob, ControllerKind::HobDob] {
        let law = galfenol_control::ControlLawParams { kind, ..cfg.controller };
        group.bench_function(kind.name(), |b| b.iter(|| run_lockstep(law, &scenario, scenario.twin.clone(), |_| {}).unwrap()));
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
