//! Live parameter sets with hostile sizes (issue "bounded requests"): every size-like key has an
//! upper bound, and no value of any live key can make validation allocate without bound or
//! panic. A counting allocator measures the peak heap that one `LiveConfig::set` takes, which must
//! stay within [`BUDGET_BYTES`] whatever the values (the largest program allowed is 16 MiB of
//! commands).
//!
//! One test function only: the allocator counts every thread of this binary.
//! `PROPTEST_CASES=20000 cargo test --release -p galfenol-settings --test live_bounds` for a longer run.

use galfenol_settings::live::{LiveConfig, flatten_live};
use proptest::prelude::*;
use std::alloc::{GlobalAlloc, Layout, System};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The most heap one validation may take above what was in use before it.
const BUDGET_BYTES: usize = 96 << 20;

struct Counting;

static IN_USE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards to the system allocator; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            let now = IN_USE.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
            PEAK.fetch_max(now, Ordering::Relaxed);
        }
        p
    }
    unsafe fn dealloc(&self, p: *mut u8, layout: Layout) {
        unsafe { System.dealloc(p, layout) };
        IN_USE.fetch_sub(layout.size(), Ordering::Relaxed);
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

fn lab() -> LiveConfig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let config = galfenol_settings::parse(&path, &text).unwrap();
    LiveConfig::new(text, config)
}

/// Run one set; the peak heap above the baseline it took, and its outcome's keys.
fn measured(base: &LiveConfig, assignments: &[String]) -> (usize, Result<(), Vec<String>>) {
    let before = IN_USE.load(Ordering::Relaxed);
    PEAK.store(before, Ordering::Relaxed);
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| base.set(assignments)));
    let peak = PEAK.load(Ordering::Relaxed).saturating_sub(before);
    let outcome = match outcome {
        Err(_) => panic!("validation panicked on {assignments:?}"),
        Ok(Ok(_)) => Ok(()),
        Ok(Err(refusals)) => Err(refusals.iter().map(|r| r.to_string()).collect()),
    };
    (peak, outcome)
}

/// Size-like and rate-like keys of the live tables, beyond the ones the shipped file has.
const SIZE_KEYS: [&str; 13] = [
    "controller.probe.amplitude_v",
    "controller.probe.periods",
    "controller.probe.period_s",
    "controller.probe.band_hz",
    "controller.excitation.period_s",
    "controller.excitation.measured_periods",
    "controller.excitation.transient_periods",
    "controller.excitation.loops_cycles",
    "controller.excitation.loops_frequency_hz",
    "controller.excitation.peak_v",
    "controller.hob_substeps",
    "controller.learning.divergence_periods",
    "controller.sample_rate_hz",
];

fn value() -> impl Strategy<Value = String> {
    prop_oneof![
        Just("1000000000".to_owned()),
        Just("18446744073709551615".to_owned()),
        Just("1e300".to_owned()),
        Just("1e-300".to_owned()),
        Just("-1".to_owned()),
        Just("0".to_owned()),
        Just("nan".to_owned()),
        Just("inf".to_owned()),
        Just("[1e-9, 4999.0]".to_owned()),
        Just("[5.0, 1e12]".to_owned()),
        Just("\"text\"".to_owned()),
        (0u64..u64::MAX).prop_map(|v| v.to_string()),
        (-1e6f64..1e6).prop_map(|v| v.to_string()),
        (1u32..100_000).prop_map(|v| v.to_string()),
    ]
}

#[test]
fn no_value_of_any_live_key_makes_validation_unbounded() {
    let base = lab();
    // The set that aborted a daemon with 3 GiB of address space (4 GiB asked for).
    let (peak, outcome) = measured(&base, &["controller.probe.amplitude_v=0.5".into(), "controller.probe.periods=1000000000".into()]);
    let refusals = outcome.unwrap_err();
    assert!(refusals[0].starts_with("controller.probe.periods:") && refusals[0].contains("more than the"), "{refusals:?}");
    assert!(peak < BUDGET_BYTES, "{peak} bytes");
    for (set, key) in [
        ("controller.probe.period_s=1e9", "controller.probe.period_s"),
        ("controller.probe.period_s=20", "controller.probe.period_s"),
        ("controller.excitation.measured_periods=1000000000000", "controller.excitation.measured_periods"),
        ("controller.excitation.loops_cycles=1000000000000000", "controller.excitation.loops_cycles"),
        ("controller.excitation.loops_frequency_hz=1e-12", "controller.excitation.loops_cycles"),
    ] {
        let mut assignments = vec![set.to_owned()];
        if set.starts_with("controller.probe") {
            assignments.push("controller.probe.amplitude_v=0.5".into());
        }
        let (peak, outcome) = measured(&base, &assignments);
        let refusals = outcome.expect_err(set);
        assert!(refusals.iter().any(|r| r.starts_with(key)), "{set}: {refusals:?}");
        assert!(peak < BUDGET_BYTES, "{set}: {peak} bytes");
    }
    // The largest probe allowed is accepted, within the budget.
    let (peak, outcome) = measured(
        &base,
        &["controller.probe.amplitude_v=0.5".into(), "controller.probe.period_s=0.1".into(), "controller.probe.periods=2000".into()],
    );
    assert!(outcome.is_ok(), "{outcome:?}");
    assert!(peak < BUDGET_BYTES, "{peak} bytes");

    let mut keys: Vec<String> = flatten_live(&base.text).into_keys().collect();
    keys.extend(SIZE_KEYS.iter().map(|k| (*k).to_owned()));
    let cases = std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(256);
    let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig::with_cases(cases));
    let strategy = proptest::collection::vec((proptest::sample::select(keys), value()), 1..4);
    runner
        .run(&strategy, |pairs| {
            let mut assignments: Vec<String> = pairs.iter().map(|(k, v)| format!("{k}={v}")).collect();
            if pairs.iter().any(|(k, _)| k.starts_with("controller.probe")) {
                assignments.push("controller.probe.amplitude_v=0.5".into());
            }
            let (peak, _) = measured(&base, &assignments);
            prop_assert!(peak < BUDGET_BYTES, "{assignments:?}: {peak} bytes");
            Ok(())
        })
        .unwrap();
}
