//! Bridge throughput and added latency over loopback, in one process: two iceoryx2 roots (two
//! "hosts"), a publisher standing in for the daemon on root A, `Bridge` export (A) and import (B)
//! on their own threads as `galfenol bridge` runs them, and a subscriber on root B.
//!
//! 1. Added latency (publish on A → receive on B), p50/p99/max, at the daemon's 100 batches/s.
//! 2. Throughput: rising rates of trace batches (10.4 kB each), the highest sustained with no gap.
//! 3. CPU: the process's CPU time over wall time at 100 batches/s (both bridge sides, zenoh's
//!    threads, the publisher and the subscriber), against the same process idle.
//!
//! Run: `cargo bench -p galfenol-bridge --bench bridge`. Prints figures; asserts nothing.

use galfenol_bridge::link::LinkConfig;
use galfenol_bridge::{Bridge, Side};
use galfenol_bus::ports::{TelemetryServices, config_with_root, node_with};
use galfenol_bus::telemetry::TraceBatch;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

fn cpu_s() -> f64 {
    // SAFETY: getrusage fills the struct we own.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let t = |v: libc::timeval| v.tv_sec as f64 + v.tv_usec as f64 * 1e-6;
    t(u.ru_utime) + t(u.ru_stime)
}

fn main() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    std::fs::create_dir_all(&a).unwrap();
    std::fs::create_dir_all(&b).unwrap();
    let instance = format!("bench-bridge-{}", std::process::id());
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let stop = Arc::new(AtomicBool::new(false));
    let (ca, cb) = (config_with_root(a.to_str().unwrap()).unwrap(), config_with_root(b.to_str().unwrap()).unwrap());

    // The daemon's stand-in first (the exporter opens its services).
    let names = galfenol_bus::ServiceNames::new(&instance).unwrap();
    let node_a = node_with("bench-daemon", &ca).unwrap();
    let services = TelemetryServices::open_or_create(&node_a, &names).unwrap();
    let publisher = services.trace.publisher_builder().create().unwrap();
    let mut sides = Vec::new();
    for (side, config, link) in [
        (Side::Export, ca.clone(), LinkConfig { listen: vec![endpoint.clone()], ..Default::default() }),
        (Side::Import, cb.clone(), LinkConfig { connect: vec![endpoint.clone()], ..Default::default() }),
    ] {
        let (stop, instance) = (Arc::clone(&stop), instance.clone());
        sides.push(std::thread::spawn(move || {
            let node = node_with("bench-bridge", &config).unwrap();
            let mut bridge = Bridge::new(side, &instance, &link, false, node).unwrap();
            bridge.serve(&stop, None, |_| {}).unwrap();
        }));
    }
    std::thread::sleep(Duration::from_millis(1500));
    let node_b = node_with("bench-watcher", &cb).unwrap();
    let remote = TelemetryServices::open_existing(&node_b, &names).unwrap().expect("the importer serves the trace");
    let subscriber = remote.trace.subscriber_builder().create().unwrap();
    let epoch = Instant::now();
    let mut sequence = 0u64;

    // One phase: `count` batches at `rate` per second; returns (received, gaps, latencies ns).
    let mut phase = |rate: f64, count: u64| -> (u64, u64, Vec<u64>) {
        let start = Instant::now();
        let (mut received, mut gaps, mut lat) = (0u64, 0u64, Vec::new());
        let mut next_expected: Option<u64> = None;
        let mut sent = 0u64;
        let mut take = |received: &mut u64, gaps: &mut u64, lat: &mut Vec<u64>| {
            while let Some(s) = subscriber.receive().unwrap() {
                let now = epoch.elapsed().as_nanos() as u64;
                lat.push(now.saturating_sub(s.records_dropped_total));
                if let Some(n) = next_expected
                    && s.batch_sequence != n
                {
                    *gaps += 1;
                }
                next_expected = Some(s.batch_sequence + 1);
                *received += 1;
            }
        };
        while sent < count {
            let due = start + Duration::from_secs_f64(sent as f64 / rate);
            if Instant::now() >= due {
                let mut loan = publisher.loan_uninit().unwrap();
                // SAFETY: a plain-old-data message: all zeros is a valid value.
                let mut batch: TraceBatch = unsafe { std::mem::zeroed() };
                batch.protocol_version = galfenol_bus::PROTOCOL_VERSION;
                batch.batch_sequence = sequence;
                batch.count = galfenol_bus::telemetry::TRACE_BATCH as u32;
                // The send time rides in a field the bench does not otherwise use.
                batch.records_dropped_total = epoch.elapsed().as_nanos() as u64;
                loan.payload_mut().write(batch);
                // SAFETY: written in full above.
                unsafe { loan.assume_init() }.send().unwrap();
                sequence += 1;
                sent += 1;
            }
            take(&mut received, &mut gaps, &mut lat);
            std::thread::sleep(Duration::from_micros(50));
        }
        let settle = Instant::now();
        while settle.elapsed() < Duration::from_millis(500) {
            take(&mut received, &mut gaps, &mut lat);
            std::thread::sleep(Duration::from_micros(100));
        }
        if received < count {
            gaps += 1;
        }
        (received, gaps, lat)
    };
    let pct = |v: &mut Vec<u64>, q: f64| {
        v.sort_unstable();
        v.get(((v.len().max(1) - 1) as f64 * q) as usize).map_or(f64::NAN, |x| *x as f64 / 1e3)
    };

    // 3 (baseline): the process idle with both bridges serving.
    let (c0, t0) = (cpu_s(), Instant::now());
    std::thread::sleep(Duration::from_secs(3));
    let idle = (cpu_s() - c0) / t0.elapsed().as_secs_f64();

    // 1 and 3: the daemon's rate.
    let (c0, t0) = (cpu_s(), Instant::now());
    let (received, gaps, mut lat) = phase(100.0, 1000);
    let busy = (cpu_s() - c0) / t0.elapsed().as_secs_f64();
    println!(
        "1. added latency A → B at 100 batches/s: {received}/1000 received, {gaps} gap(s); p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs",
        pct(&mut lat, 0.5),
        pct(&mut lat, 0.99),
        pct(&mut lat, 1.0)
    );

    // 2.
    let mut best = 0.0;
    for rate in [200.0, 500.0, 1000.0, 2000.0, 5000.0, 10000.0] {
        let count = (rate * 2.0) as u64;
        let (received, gaps, mut lat) = phase(rate, count);
        println!(
            "2. {rate:>6.0} batches/s ({:.1} MB/s) for 2 s: {received}/{count} received, {gaps} gap(s), p99 {:.0} µs",
            rate * size_of::<TraceBatch>() as f64 / 1e6,
            pct(&mut lat, 0.99)
        );
        if gaps == 0 {
            best = rate;
        } else {
            break;
        }
    }
    println!("   highest rate sustained with no gap: {best:.0} batches/s = {:.0}× the daemon's 100/s", best / 100.0);
    println!(
        "3. CPU of the process (both bridge sides + zenoh + publisher + subscriber): {:.1} % of one core at 100 batches/s, {:.1} % idle",
        100.0 * busy,
        100.0 * idle
    );
    stop.store(true, Ordering::Relaxed);
    for s in sides {
        s.join().unwrap();
    }
}
