//! A telemetry client: attach to a daemon's trace and status services, take what arrived, count
//! gaps, decode the histograms. Shared by `monitor` and `record`.
//!
//! Attaching and detaching never affects the daemon (it publishes with safe overflow). Never
//! blocks: `poll` takes what is queued.

use anyhow::Context;
use galfenol_bus::PROTOCOL_VERSION;
use galfenol_bus::ServiceNames;
use galfenol_bus::ports::{Ipc, TelemetryServices};
use galfenol_bus::telemetry::{StatusSnapshot, TRACE_BATCH, TraceBatch};
use hdrhistogram::Histogram;
use hdrhistogram::serialization::Deserializer;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::Node;

/// Largest forward jump of a sequence counted as messages lost; a longer one (4 · 10⁹ messages:
/// five days of 10 kHz ticks) is a new publisher or hostile bytes, and counted as a reset.
pub const MAX_GAP: u64 = 1 << 32;

/// What sequence number `seen` says, given the one expected next. Sequence numbers wrap by
/// design: after u64::MAX comes 0. Never panics, and no input makes a gap longer than
/// [`MAX_GAP`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    /// The first number seen.
    First,
    /// The one expected.
    InOrder,
    /// The one just before it again (a repeat is not a gap).
    Repeat,
    /// This many numbers missing before it.
    Gap(u64),
    /// Backwards, or too far ahead: the stream restarted (a new daemon) or the bytes are not to
    /// be believed; nothing is counted as missing.
    Reset,
}

impl Step {
    /// The step from `next` (None: nothing seen yet) to `seen`.
    pub fn of(next: Option<u64>, seen: u64) -> Self {
        let Some(next) = next else { return Step::First };
        match seen.wrapping_sub(next) {
            0 => Step::InOrder,
            d if d <= MAX_GAP => Step::Gap(d),
            _ if seen == next.wrapping_sub(1) => Step::Repeat,
            _ => Step::Reset,
        }
    }
}

/// Counts messages lost between consecutive sequence numbers.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Gaps {
    next: Option<u64>,
    /// Times the sequence jumped.
    pub gaps: u64,
    /// Messages missing in those jumps.
    pub missing: u64,
    /// Times it went backwards or jumped beyond [`MAX_GAP`] (see [`Step::Reset`]).
    pub resets: u64,
}

impl Gaps {
    /// Note sequence number `s`; returns how many were missing before it.
    pub fn see(&mut self, s: u64) -> u64 {
        let missing = match Step::of(self.next, s) {
            Step::Gap(n) => n,
            Step::Reset => {
                self.resets += 1;
                0
            }
            Step::First | Step::InOrder | Step::Repeat => 0,
        };
        if missing > 0 {
            self.gaps += 1;
            self.missing = self.missing.saturating_add(missing);
        }
        self.next = Some(s.wrapping_add(1));
        missing
    }
}

pub struct Client {
    _node: Node<Ipc>,
    trace: Subscriber<Ipc, TraceBatch, ()>,
    status: Subscriber<Ipc, StatusSnapshot, ()>,
    pub batch_gaps: Gaps,
    pub snapshot_gaps: Gaps,
    /// Messages skipped, never handed on: another protocol version, or a batch whose `count`
    /// exceeds its capacity (another process's bytes are never trusted).
    pub rejected: u64,
}

/// Whether a message from another process may be used.
fn usable_snapshot(s: &StatusSnapshot) -> bool {
    s.protocol_version == PROTOCOL_VERSION
}

fn usable_batch(b: &TraceBatch) -> bool {
    b.protocol_version == PROTOCOL_VERSION && b.count as usize <= TRACE_BATCH
}

impl Client {
    /// Attach to `instance`. `Ok(None)`: no daemon has ever published there (none is running).
    pub fn attach(instance: &str, name: &str) -> anyhow::Result<Option<Self>> {
        let names = ServiceNames::new(instance).context("--instance")?;
        let node = galfenol_bus::ports::node(name)?;
        let Some(services) = TelemetryServices::open_existing(&node, &names)? else { return Ok(None) };
        let trace = services.trace.subscriber_builder().create().map_err(|e| anyhow::anyhow!("subscribing to {}: {e}", names.trace()))?;
        let status =
            services.status.subscriber_builder().create().map_err(|e| anyhow::anyhow!("subscribing to {}: {e}", names.status()))?;
        Ok(Some(Self { _node: node, trace, status, batch_gaps: Gaps::default(), snapshot_gaps: Gaps::default(), rejected: 0 }))
    }

    /// Hand every queued snapshot and batch to the callbacks (with the number of messages lost just
    /// before it).
    pub fn poll(
        &mut self,
        mut on_status: impl FnMut(&StatusSnapshot, u64),
        mut on_batch: impl FnMut(&TraceBatch, u64),
    ) -> anyhow::Result<()> {
        while let Some(s) = self.status.receive().map_err(|e| anyhow::anyhow!("receiving status: {e}"))? {
            if !usable_snapshot(&s) {
                self.rejected += 1;
                continue;
            }
            let lost = self.snapshot_gaps.see(s.snapshot_sequence);
            on_status(&s, lost);
        }
        while let Some(b) = self.trace.receive().map_err(|e| anyhow::anyhow!("receiving trace: {e}"))? {
            if !usable_batch(&b) {
                self.rejected += 1;
                continue;
            }
            let lost = self.batch_gaps.see(b.batch_sequence);
            on_batch(&b, lost);
        }
        Ok(())
    }
}

/// The stack's histogram codec and bounds (one definition, in `galfenol-bus`).
pub use galfenol_bus::histogram::{decode, latency_histogram as empty_histogram};

/// Read an HdrHistogram interval log (.hlog) and merge its intervals per tag ("untagged" for
/// lines without one).
pub fn read_hlog(path: &std::path::Path) -> anyhow::Result<std::collections::BTreeMap<String, Histogram<u64>>> {
    use base64::Engine;
    use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let mut merged = std::collections::BTreeMap::new();
    for entry in IntervalLogIterator::new(&bytes) {
        let LogEntry::Interval(i) = entry.map_err(|e| anyhow::anyhow!("{}: {e:?}", path.display()))? else { continue };
        let tag = i.tag().map_or("untagged".to_owned(), |t| t.as_str().to_owned());
        let raw = base64::engine::general_purpose::STANDARD
            .decode(i.encoded_histogram())
            .with_context(|| format!("{}: interval of {tag}", path.display()))?;
        let part: Histogram<u64> =
            Deserializer::new().deserialize(&mut &raw[..]).map_err(|e| anyhow::anyhow!("{}: decoding {tag}: {e:?}", path.display()))?;
        merged.entry(tag).or_insert_with(empty_histogram).add(&part).map_err(|e| anyhow::anyhow!("{e:?}"))?;
    }
    Ok(merged)
}

#[cfg(test)]
mod tests {
    use super::*;
    use galfenol_bus::telemetry::EncodedHistogram;

    #[test]
    fn another_processs_bytes_are_checked_before_use() {
        // SAFETY (all three zeroed below): plain-old-data message types (integers, floats, byte
        // arrays), for which all-zero bytes are a valid value.
        // A histogram whose length runs past its buffer: not decoded (no panic).
        let mut h: Box<EncodedHistogram> = Box::new(unsafe { std::mem::zeroed() });
        h.len = (h.bytes.len() + 1) as u32;
        assert!(decode(&h).is_none());
        // A batch claiming more samples than it holds, or of another protocol: skipped.
        let mut b: Box<TraceBatch> = Box::new(unsafe { std::mem::zeroed() });
        b.protocol_version = PROTOCOL_VERSION;
        b.count = TRACE_BATCH as u32;
        assert!(usable_batch(&b));
        b.count = TRACE_BATCH as u32 + 1;
        assert!(!usable_batch(&b));
        b.count = 1;
        b.protocol_version = PROTOCOL_VERSION - 1;
        assert!(!usable_batch(&b));
        let mut s: Box<StatusSnapshot> = Box::new(unsafe { std::mem::zeroed() });
        assert!(!usable_snapshot(&s));
        s.protocol_version = PROTOCOL_VERSION;
        assert!(usable_snapshot(&s));
    }

    #[test]
    fn gaps_are_counted() {
        let mut g = Gaps::default();
        assert_eq!(g.see(5), 0);
        assert_eq!(g.see(6), 0);
        assert_eq!(g.see(9), 2);
        assert_eq!(g.see(9), 0); // a repeat is not a gap
        assert_eq!((g.gaps, g.missing), (1, 2));
    }

    #[test]
    fn hostile_sequences_are_resets_not_panics_or_huge_gaps() {
        let mut g = Gaps::default();
        assert_eq!(g.see(u64::MAX), 0, "the first one");
        assert_eq!(g.see(0), 0, "wraps by design: 0 follows u64::MAX");
        assert_eq!(g.see(1), 0);
        assert_eq!(g.see(u64::MAX), 0, "a jump of 2^64 − 2 is a reset, not 2^64 − 2 lost messages");
        assert_eq!(g.see(u64::MAX - 5), 0, "backwards: a reset");
        assert_eq!(g.see(0), 5, "six ahead: wrapping over u64::MAX, five lost");
        assert_eq!((g.gaps, g.missing, g.resets), (1, 5, 2));
        assert_eq!(g.see(0), 0, "a repeat");
        assert_eq!(g.see(1 + MAX_GAP), MAX_GAP, "the longest gap still counted");
        assert_eq!(g.see(MAX_GAP + 2 + MAX_GAP + 1), 0, "one beyond it: a reset");
        assert_eq!(g.see(0), 0, "a new daemon starts at 0: a reset");
        assert_eq!((g.gaps, g.missing, g.resets), (2, 5 + MAX_GAP, 4));
        // Any sequence of numbers: never a panic, and the counts add up.
        let mut g = Gaps::default();
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        let mut total = 0u64;
        for _ in 0..10_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let n = g.see(if x.is_multiple_of(3) { x } else { x % 64 });
            assert!(n <= MAX_GAP);
            total += n;
        }
        assert_eq!(total, g.missing);
    }
}
