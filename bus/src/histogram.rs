//! The latency histograms' one definition and their wire codec: every histogram of the stack (the
//! daemon's reports and snapshots, the clients' merges, the cyclictest baseline) has the same
//! bounds, so any two can be added or compared; a snapshot carries each one HdrHistogram V2 +
//! deflate encoded in a fixed-size field.
//!
//! Decoding never trusts the other process's bytes: a length beyond the buffer or a corrupt
//! encoding gives `None`, never a panic. Nothing here runs on the real-time thread.

use crate::telemetry::{EncodedHistogram, HISTOGRAM_BYTES};
use hdrhistogram::Histogram;
use hdrhistogram::serialization::{Deserializer, Serializer, V2DeflateSerializer};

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

/// Decode one histogram of a snapshot (None if empty, truncated, its length is beyond its buffer,
/// or the bytes are not a histogram).
pub fn decode(h: &EncodedHistogram) -> Option<Histogram<u64>> {
    if h.len == 0 || h.truncated != 0 {
        return None;
    }
    Deserializer::new().deserialize(&mut h.bytes.get(..h.len as usize)?).ok()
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
}
