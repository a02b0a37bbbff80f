//! The machine's own timer-wake baseline: run `cyclictest` (Debian's rt-tests) and read its
//! histogram into an HdrHistogram in ns, so that the daemon's wake lateness can be compared with
//! it value for value.
//!
//! Used by `galfenol loadtest` and the real-time bench; never by a real-time process. cyclictest
//! runs with `-N`, so its histogram buckets are nanoseconds (its default 1 µs buckets floor every
//! value, which flatters it by up to 1 µs against the daemon's 3-significant-digit histogram).

use hdrhistogram::Histogram;
use std::process::Command;

/// cyclictest's histogram covers 0 to this many ns; later cycles are counted at the maximum.
/// Percentiles beyond it are not cyclictest's own: compare any other histogram with it over this
/// range only ([`within_range_ns`]).
pub const HISTOGRAM_NS: u64 = 1_000_000;

/// A percentile (ns) as it compares with cyclictest's: values beyond its histogram's range count
/// as the range's end, on both sides of a comparison (clipping is monotonic, so the percentile of
/// the clipped histogram is the clipped percentile).
pub fn within_range_ns(percentile_ns: u64) -> u64 {
    percentile_ns.min(HISTOGRAM_NS)
}

/// Why cyclictest gave no histogram.
#[derive(Debug, thiserror::Error)]
pub enum CyclictestError {
    #[error("cannot run cyclictest (Debian package rt-tests; scripts/test installs it): {0}")]
    Spawn(std::io::Error),
    #[error("cyclictest failed ({status}): {stderr}")]
    Failed { status: String, stderr: String },
    #[error("cyclictest printed no histogram (was it given -h?)")]
    Empty,
}

/// One cyclictest run: `loops` cycles of `period_us` at SCHED_FIFO `priority` on `cpu`, memory
/// locked, `/dev/cpu_dma_latency` held at 0 (cyclictest's default). Wake lateness in ns, with the
/// daemon's bounds (1 ns to 60 s, 3 significant digits).
pub fn run(priority: u8, cpu: usize, period_us: u64, loops: u64) -> Result<Histogram<u64>, CyclictestError> {
    let out = Command::new("cyclictest")
        .args(["-m", "-q", "-N", "-p", &priority.to_string(), "-a", &cpu.to_string()])
        .args(["-i", &period_us.to_string(), "-l", &loops.to_string(), "-h", &HISTOGRAM_NS.to_string()])
        .output()
        .map_err(CyclictestError::Spawn)?;
    if !out.status.success() {
        return Err(CyclictestError::Failed {
            status: out.status.to_string(),
            stderr: String::from_utf8_lossy(&out.stderr).trim().to_owned(),
        });
    }
    parse(&String::from_utf8_lossy(&out.stdout))
}

/// Read the output of `cyclictest -N -h …` (one thread).
pub fn parse(text: &str) -> Result<Histogram<u64>, CyclictestError> {
    // The daemon's bounds, so that the two can be compared percentile for percentile.
    let mut h = galfenol_bus::histogram::latency_histogram();
    let mut max_ns = 0u64;
    let mut overflow = 0u64;
    for line in text.lines() {
        if let Some(rest) = line.strip_prefix("# Max Latencies:") {
            max_ns = rest.split_whitespace().next().and_then(|v| v.parse().ok()).unwrap_or(0);
        } else if let Some(rest) = line.strip_prefix("# Histogram Overflows:") {
            overflow = rest.split_whitespace().next().and_then(|v| v.parse().ok()).unwrap_or(0);
        } else if !line.starts_with('#') {
            let mut it = line.split_whitespace().map(|v| v.parse::<u64>());
            if let (Some(Ok(ns)), Some(Ok(count))) = (it.next(), it.next())
                && count > 0
            {
                h.saturating_record_n(ns.max(1), count);
            }
        }
    }
    if overflow > 0 {
        // Beyond the histogram: counted at the maximum, so the tail is not hidden.
        h.saturating_record_n(max_ns.max(1), overflow);
    }
    if h.is_empty() {
        return Err(CyclictestError::Empty);
    }
    Ok(h)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_compare_within_the_histogram_range() {
        assert_eq!(within_range_ns(250_000), 250_000);
        assert_eq!(within_range_ns(8_700_000), HISTOGRAM_NS);
    }

    #[test]
    fn reads_nanosecond_buckets_and_counts_overflows_at_the_maximum() {
        let text = "# /dev/cpu_dma_latency set to 0us\n# Histogram\n013500 000003\n013501 000000\n020250 000001\n\
                    # Total: 000000005\n# Min Latencies: 13500\n# Avg Latencies: 15000\n# Max Latencies: 2500000\n\
                    # Histogram Overflows: 00001\n# Histogram Overflow at cycle number:\n# Thread 0: 17\n";
        let h = parse(text).unwrap();
        assert_eq!(h.len(), 5);
        assert!(h.equivalent(h.value_at_quantile(0.5), 13_500));
        assert!(h.equivalent(h.value_at_quantile(0.8), 20_250));
        assert!(h.equivalent(h.max(), 2_500_000));
    }

    #[test]
    fn no_histogram_is_an_error() {
        assert!(matches!(parse("# /dev/cpu_dma_latency set to 0us\n"), Err(CyclictestError::Empty)));
    }
}
