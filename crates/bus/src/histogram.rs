//! The latency histograms' one definition and their wire codec: every histogram of the stack (the
//! daemon's reports and snapshots, the clients' merges, the cyclictest baseline) has the same
//! bounds, so any two can be added or compared; a snapshot carries each one HdrHistogram V2 +
//! deflate encoded in a fixed-size field.
//!
//! Decoding never trusts the other process's bytes (another process, or a bridge from another
//! host): hdrhistogram sizes a buffer from a 32-bit length inside them, so [`decode`] first
//! inflates at most what one of the stack's own histograms can encode to, and checks the header
//! itself (format, lengths, the stack's bounds) before hdrhistogram sees a byte. No input makes
//! it allocate more than one of the stack's histograms takes; a length beyond the buffer, a
//! foreign header or a corrupt encoding gives `None`, never a panic. Nothing here runs on the
//! real-time thread.

use crate::telemetry::{EncodedHistogram, HISTOGRAM_BYTES};
use hdrhistogram::Histogram;
use hdrhistogram::serialization::{Deserializer, Serializer, V2DeflateSerializer};
use std::io::Read;
use std::sync::OnceLock;

/// Smallest value a latency histogram tells apart, ns.
pub const LOWEST_NS: u64 = 1;
/// Largest value it records, ns (60 s: anything longer is a hang, not a latency).
pub const HIGHEST_NS: u64 = 60_000_000_000;
/// Significant decimal digits kept over the whole range (0.1 % resolution).
pub const SIGNIFICANT_DIGITS: u8 = 3;

/// An empty latency histogram with the stack's bounds.
pub fn latency_histogram() -> Histogram<u64> {
    // The bounds are constants that hdrhistogram accepts (tested below).
    Histogram::new_with_bounds(LOWEST_NS, HIGHEST_NS, SIGNIFICANT_DIGITS).expect("constant bounds are valid")
}

/// Encode `h` for a snapshot: empty → `len` 0; an encoding larger than the field → `truncated`.
pub fn encode(h: &Histogram<u64>) -> EncodedHistogram {
    let mut out = EncodedHistogram { len: 0, truncated: 0, bytes: [0; HISTOGRAM_BYTES] };
    if h.is_empty() {
        return out;
    }
    let mut buf = Vec::new();
    match V2DeflateSerializer::new().serialize(h, &mut buf) {
        Ok(_) if buf.len() <= HISTOGRAM_BYTES => {
            out.bytes[..buf.len()].copy_from_slice(&buf);
            out.len = buf.len() as u32;
        }
        _ => out.truncated = 1,
    }
    out
}

/// Cookie of HdrHistogram's V2 + deflate encoding (what [`encode`] writes): then the deflated
/// length (u32, big-endian) and the zlib stream of a V2 encoding.
const V2_DEFLATE_COOKIE: u32 = 0x1c84_9314;
/// Cookie of the V2 encoding inside it.
const V2_COOKIE: u32 = 0x1c84_9313;
/// The V2 header: cookie, counts length, normalizing offset, significant digits (u32 each),
/// lowest, highest (u64 each), integer-to-double ratio (f64), all big-endian.
const V2_HEADER_BYTES: usize = 40;
/// Longest encoding of one count (a zig-zag LEB128 varint of at most 64 bits, as HdrHistogram
/// writes it: 8 bytes of 7 bits and a last one of 8).
const MAX_COUNT_BYTES: usize = 9;

/// The longest V2 counts payload one of the stack's histograms can have: every counter of
/// [`latency_histogram`] at its longest encoding.
pub fn max_counts_bytes() -> usize {
    static MAX: OnceLock<usize> = OnceLock::new();
    *MAX.get_or_init(|| latency_histogram().distinct_values() * MAX_COUNT_BYTES)
}

/// Why an encoded histogram was refused before hdrhistogram saw it (for tests and messages).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refused {
    /// `len` 0 (an empty interval) or the encoding did not fit (`truncated`).
    Empty,
    /// `len` beyond the field, or the bytes end inside a header.
    Short,
    /// Not the V2 + deflate format (the outer or the inner cookie).
    Format,
    /// The deflated length goes beyond the bytes that came.
    DeflatedLength,
    /// The zlib stream is corrupt, or inflates to more than the stack's own histograms take.
    Inflate,
    /// The counts length in the header is not what the stream holds, or more than the stack's
    /// histograms can encode to.
    CountsLength,
    /// Bounds, precision, normalizing offset or ratio are not the stack's.
    Bounds,
}

fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_be_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

fn u64_at(b: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_be_bytes(b.get(at..at + 8)?.try_into().ok()?))
}

/// Our own check of an encoded histogram: the V2 encoding inside it, inflated with a bound, if
/// its header is one the stack itself writes (the stack's bounds and precision, a counts length
/// that is exactly what follows and within [`max_counts_bytes`]).
pub fn checked_v2(h: &EncodedHistogram) -> Result<Vec<u8>, Refused> {
    if h.len == 0 || h.truncated != 0 {
        return Err(Refused::Empty);
    }
    let bytes = h.bytes.get(..h.len as usize).ok_or(Refused::Short)?;
    if u32_at(bytes, 0).ok_or(Refused::Short)? != V2_DEFLATE_COOKIE {
        return Err(Refused::Format);
    }
    let deflated_len = u32_at(bytes, 4).ok_or(Refused::Short)? as usize;
    let deflated = bytes.get(8..8usize.saturating_add(deflated_len)).ok_or(Refused::DeflatedLength)?;
    // Inflate one byte more than the largest honest encoding, to tell "too long" from "fits".
    let limit = V2_HEADER_BYTES + max_counts_bytes();
    let mut v2 = Vec::new();
    flate2::read::ZlibDecoder::new(deflated).take(limit as u64 + 1).read_to_end(&mut v2).map_err(|_| Refused::Inflate)?;
    if v2.len() > limit {
        return Err(Refused::Inflate);
    }
    if v2.len() < V2_HEADER_BYTES {
        return Err(Refused::Short);
    }
    if u32_at(&v2, 0) != Some(V2_COOKIE) {
        return Err(Refused::Format);
    }
    let counts_len = u32_at(&v2, 4).ok_or(Refused::Short)? as usize;
    if counts_len != v2.len() - V2_HEADER_BYTES || counts_len > max_counts_bytes() {
        return Err(Refused::CountsLength);
    }
    let ours = u32_at(&v2, 8) == Some(0)
        && u32_at(&v2, 12) == Some(u32::from(SIGNIFICANT_DIGITS))
        && u64_at(&v2, 16) == Some(LOWEST_NS)
        && u64_at(&v2, 24) == Some(HIGHEST_NS)
        && u64_at(&v2, 32) == Some(1.0f64.to_bits());
    if !ours {
        return Err(Refused::Bounds);
    }
    Ok(v2)
}

/// Decode one histogram of a snapshot (None if empty, truncated, refused by our own header check
/// ([`checked_v2`]), or not a histogram after all).
pub fn decode(h: &EncodedHistogram) -> Option<Histogram<u64>> {
    let v2 = checked_v2(h).ok()?;
    Deserializer::new().deserialize(&mut &v2[..]).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_refuses_bad_bytes() {
        let mut h = latency_histogram();
        for v in [1, 1_000, 12_345, 100_000, HIGHEST_NS] {
            h.record(v).unwrap();
        }
        let back = decode(&encode(&h)).expect("decodes");
        assert_eq!(back.len(), 5);
        assert_eq!(back.max(), h.max());
        assert_eq!(back.value_at_quantile(0.5), h.value_at_quantile(0.5));
        assert!(h.record(HIGHEST_NS * 2).is_err(), "beyond the bounds is refused, not clipped silently");
        assert_eq!(encode(&latency_histogram()).len, 0);
        let mut bad = encode(&h);
        bad.len = HISTOGRAM_BYTES as u32 + 1;
        assert!(decode(&bad).is_none());
        let mut garbage = encode(&h);
        garbage.bytes[..8].copy_from_slice(&[0xff; 8]);
        assert!(decode(&garbage).is_none());
    }

    fn sample_histogram() -> Histogram<u64> {
        let mut h = latency_histogram();
        for v in [1, 7, 1_000, 12_345, 100_000, 3_000_000, HIGHEST_NS] {
            h.record_n(v, 3).unwrap();
        }
        h
    }

    /// An `EncodedHistogram` holding `outer` (an outer V2 + deflate encoding, possibly hostile).
    fn field(outer: &[u8]) -> EncodedHistogram {
        let mut e = EncodedHistogram { len: outer.len().min(HISTOGRAM_BYTES) as u32, truncated: 0, bytes: [0; HISTOGRAM_BYTES] };
        let n = outer.len().min(HISTOGRAM_BYTES);
        e.bytes[..n].copy_from_slice(&outer[..n]);
        e
    }

    /// The outer encoding of a V2 encoding `v2` (deflated as hdrhistogram does).
    fn wrap(v2: &[u8]) -> Vec<u8> {
        use std::io::Write;
        let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
        z.write_all(v2).unwrap();
        let deflated = z.finish().unwrap();
        let mut out = V2_DEFLATE_COOKIE.to_be_bytes().to_vec();
        out.extend((deflated.len() as u32).to_be_bytes());
        out.extend(deflated);
        out
    }

    /// The V2 encoding of `h` (what is inside `encode`).
    fn v2_of(h: &Histogram<u64>) -> Vec<u8> {
        checked_v2(&encode(h)).expect("our own encoding passes our own check")
    }

    #[test]
    fn our_own_encodings_pass_the_header_check() {
        let h = sample_histogram();
        let v2 = v2_of(&h);
        assert_eq!(u32_at(&v2, 4).unwrap() as usize, v2.len() - V2_HEADER_BYTES);
        assert!(v2.len() <= V2_HEADER_BYTES + max_counts_bytes());
        // The bound is a few hundred KiB: what one of our histograms' counters take, no more.
        assert!(max_counts_bytes() < 1 << 20, "{}", max_counts_bytes());
        assert_eq!(decode(&field(&wrap(&v2))).map(|d| d.len()), Some(h.len()));
    }

    #[test]
    fn hostile_headers_are_refused_before_hdrhistogram_sizes_anything() {
        let v2 = v2_of(&sample_histogram());
        let patched = |at: usize, with: &[u8]| {
            let mut b = v2.clone();
            b[at..at + with.len()].copy_from_slice(with);
            field(&wrap(&b))
        };
        // A counts length of 4 GiB − 1 (hdrhistogram would resize a buffer to it), and of one
        // byte more than the stream holds.
        assert_eq!(checked_v2(&patched(4, &u32::MAX.to_be_bytes())), Err(Refused::CountsLength));
        assert_eq!(checked_v2(&patched(4, &(v2.len() as u32 - 39).to_be_bytes())), Err(Refused::CountsLength));
        // Foreign bounds (the sizes of hdrhistogram's counters array come from them).
        assert_eq!(checked_v2(&patched(12, &5u32.to_be_bytes())), Err(Refused::Bounds), "5 digits");
        assert_eq!(checked_v2(&patched(24, &u64::MAX.to_be_bytes())), Err(Refused::Bounds), "highest u64::MAX");
        assert_eq!(checked_v2(&patched(16, &2u64.to_be_bytes())), Err(Refused::Bounds), "lowest 2");
        assert_eq!(checked_v2(&patched(8, &1u32.to_be_bytes())), Err(Refused::Bounds), "normalizing offset");
        assert_eq!(checked_v2(&patched(32, &2.0f64.to_be_bytes())), Err(Refused::Bounds), "ratio");
        assert_eq!(checked_v2(&patched(0, &[0; 4])), Err(Refused::Format), "inner cookie");
        // A deflated length beyond the field, and of 4 GiB.
        let mut outer = wrap(&v2);
        outer[4..8].copy_from_slice(&u32::MAX.to_be_bytes());
        assert_eq!(checked_v2(&field(&outer)), Err(Refused::DeflatedLength));
        // A zip bomb: a valid header followed by 4 MiB of zeros, deflated to 4 KiB.
        let mut bomb = v2[..V2_HEADER_BYTES].to_vec();
        bomb.resize(4 << 20, 0);
        let bomb = wrap(&bomb);
        assert!(bomb.len() < HISTOGRAM_BYTES, "{}", bomb.len());
        assert_eq!(checked_v2(&field(&bomb)), Err(Refused::Inflate));
        // Truncated anywhere: never accepted, never a panic.
        let whole = wrap(&v2);
        for n in 0..whole.len() {
            let mut e = field(&whole);
            e.len = n as u32;
            assert!(decode(&e).is_none(), "truncated to {n} bytes");
        }
        // Uncompressed V2 in the field (hdrhistogram would take it; we write only V2 + deflate).
        assert_eq!(checked_v2(&field(&v2)), Err(Refused::Format));
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(512))]
        /// Random bytes, random headers over our own stream, random lengths: decode returns, and
        /// whatever it accepts has the stack's bounds.
        #[test]
        fn random_bytes_never_panic_or_pass_foreign_bounds(
            raw in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..256),
            header in proptest::collection::vec(proptest::prelude::any::<u8>(), V2_HEADER_BYTES),
            len in proptest::prelude::any::<u32>(),
            keep_cookies in proptest::prelude::any::<bool>(),
        ) {
            let mut e = field(&raw);
            e.len = len;
            proptest::prop_assert!(decode(&e).is_none() || decode(&e).is_some_and(|h| h.high() == HIGHEST_NS));
            let mut v2 = v2_of(&sample_histogram());
            v2[..V2_HEADER_BYTES].copy_from_slice(&header);
            if keep_cookies {
                v2[..4].copy_from_slice(&V2_COOKIE.to_be_bytes());
            }
            if let Some(h) = decode(&field(&wrap(&v2))) {
                proptest::prop_assert_eq!((h.low(), h.high(), h.sigfig()), (LOWEST_NS, HIGHEST_NS, SIGNIFICANT_DIGITS));
            }
        }
    }
}

/// Percentiles of one histogram, ns: the figures every report of the stack gives (the daemon's
/// run report and `runs.csv`, io-check's evidence, the Foxglove latency channel). All 0 for an
/// empty histogram (`count` says so).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Percentiles {
    pub count: u64,
    pub p50: u64,
    pub p90: u64,
    pub p99: u64,
    pub p999: u64,
    pub max: u64,
}

impl Percentiles {
    pub fn of(h: &Histogram<u64>) -> Self {
        Self {
            count: h.len(),
            p50: h.value_at_quantile(0.5),
            p90: h.value_at_quantile(0.9),
            p99: h.value_at_quantile(0.99),
            p999: h.value_at_quantile(0.999),
            max: h.max(),
        }
    }
}

impl std::fmt::Display for Percentiles {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let us = |ns: u64| ns as f64 / 1000.0;
        write!(f, "p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs", us(self.p50), us(self.p99), us(self.p999), us(self.max))
    }
}

#[cfg(test)]
mod percentiles_tests {
    use super::*;

    #[test]
    fn percentiles_of_a_histogram_in_ns() {
        let mut h = latency_histogram();
        for v in 1..=1000u64 {
            h.record(v * 1000).unwrap();
        }
        let p = Percentiles::of(&h);
        assert_eq!(p.count, 1000);
        assert!(h.equivalent(p.p50, 500_000) && h.equivalent(p.p90, 900_000) && h.equivalent(p.p99, 990_000), "{p:?}");
        assert!(h.equivalent(p.p999, 999_000) && h.equivalent(p.max, 1_000_000), "{p:?}");
        assert_eq!(Percentiles::of(&latency_histogram()), Percentiles::default());
        let shown = Percentiles { count: 1, p50: 1500, p90: 0, p99: 2000, p999: 2500, max: 3000 }.to_string();
        assert_eq!(shown, "p50 1.5 µs, p99 2.0 µs, p99.9 2.5 µs, max 3.0 µs");
    }
}
