//! An MCAP recording of a running daemon (Foxglove and PlotJuggler open it): every channel of
//! [`crate::channels`], the histograms included, JSON with JSON schemas, uncompressed chunks.
//!
//! [`McapRecording::flush`] ends the open chunk and hands it to the file, so a recorder killed
//! mid-run leaves every message up to its last flush readable (the file then has no summary: a
//! streaming reader reads it, see docs/foxglove.md); written through a `galfenol_trace::durable::StagedFile`
//! the file only ever ends on such a flush, a failed write included. It never talks to the bus.

use crate::channels::{
    ChannelSpec, HistogramsMessage, LatencyMessage, RtMessage, StatusMessage, TickClock, TraceMessage, channels, encode, status_log_time_ns,
};
use galfenol_bus::telemetry::{StatusSnapshot, TraceSample};
use mcap::records::MessageHeader;
use std::collections::BTreeMap;
use std::io::{Seek, Write};

/// Why a recording could not be written.
#[derive(Debug, thiserror::Error)]
#[error("MCAP: {0}")]
pub struct McapError(#[from] mcap::McapError);

/// The chunk size at which a chunk ends by itself, bytes (flushes end one sooner).
const CHUNK_BYTES: u64 = 1024 * 1024;

/// One MCAP file being written.
pub struct McapRecording<W: Write + Seek> {
    writer: mcap::Writer<W>,
    /// Channel ids in [`channels`] order: trace, status, rt, latency, histograms.
    ids: Vec<u16>,
    sequence: u32,
    clock: TickClock,
    buf: Vec<u8>,
    /// Message bytes written since the last flush (the open chunk's size, about).
    unflushed_bytes: usize,
    /// Messages written per channel, in [`channels`] order.
    pub counts: Vec<u64>,
}

impl<W: Write + Seek> McapRecording<W> {
    /// Start a recording into `out`: the header, the schemas and channels (flushed at once, so even
    /// a recording killed before its first message lists them), and `metadata` (instance, host…).
    pub fn new(out: W, metadata: &BTreeMap<String, String>) -> Result<Self, McapError> {
        let options = mcap::WriteOptions::new()
            .compression(None)
            .use_chunks(true)
            .chunk_size(Some(CHUNK_BYTES))
            .profile("")
            .library(format!("galfenol {}", env!("CARGO_PKG_VERSION")));
        let mut writer = options.create(out)?;
        let mut ids = Vec::new();
        for ChannelSpec { topic, schema_name, schema } in channels(true) {
            let schema_id = writer.add_schema(schema_name, "jsonschema", schema.as_bytes())?;
            ids.push(writer.add_channel(schema_id, topic, "json", &BTreeMap::new())?);
        }
        writer.write_metadata(&mcap::records::Metadata { name: "galfenol".into(), metadata: metadata.clone() })?;
        writer.flush()?;
        let counts = vec![0; ids.len()];
        Ok(Self { writer, ids, sequence: 0, clock: TickClock::default(), buf: Vec::with_capacity(1024), unflushed_bytes: 0, counts })
    }

    fn write(&mut self, channel: usize, log_time: u64) -> Result<(), McapError> {
        self.sequence = self.sequence.wrapping_add(1);
        let header = MessageHeader { channel_id: self.ids[channel], sequence: self.sequence, log_time, publish_time: log_time };
        self.writer.write_to_known_channel(&header, &self.buf)?;
        self.counts[channel] += 1;
        self.unflushed_bytes += self.buf.len();
        Ok(())
    }

    /// Tick `s` of run `run_id` (sample period `period_ns`), received at `now_unix_ns`.
    pub fn tick(&mut self, run_id: u32, period_ns: u32, s: &TraceSample, now_unix_ns: u64) -> Result<(), McapError> {
        let t = self.clock.log_time_ns(run_id, s.sequence, period_ns, now_unix_ns);
        encode(&TraceMessage::new(run_id, period_ns, s), &mut self.buf);
        self.write(0, t)
    }

    /// A status snapshot: its status, RT, latency and histograms messages.
    pub fn status(&mut self, s: &StatusSnapshot) -> Result<(), McapError> {
        let t = status_log_time_ns(s);
        encode(&StatusMessage::new(s), &mut self.buf);
        self.write(1, t)?;
        encode(&RtMessage::new(s), &mut self.buf);
        self.write(2, t)?;
        encode(&LatencyMessage::new(s), &mut self.buf);
        self.write(3, t)?;
        encode(&HistogramsMessage::new(s), &mut self.buf);
        self.write(4, t)
    }

    /// End the open chunk and flush it to the file: everything written so far survives a kill.
    pub fn flush(&mut self) -> Result<(), McapError> {
        self.unflushed_bytes = 0;
        Ok(self.writer.flush()?)
    }

    /// Message bytes written since the last [`McapRecording::flush`].
    pub fn unflushed_bytes(&self) -> usize {
        self.unflushed_bytes
    }

    /// Write the summary and the footer and flush them to the writer (the file is then indexed
    /// and complete); returns the message counts and the writer (to fsync a file). After a failed
    /// write the summary is not written, and what the writer holds ends where the failure left it.
    pub fn finish(self) -> Result<(Vec<u64>, W), McapError> {
        let Self { mut writer, counts, .. } = self;
        writer.finish()?;
        let mut out = writer.into_inner();
        out.flush().map_err(mcap::McapError::Io)?;
        Ok((counts, out))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use galfenol_bus::telemetry::TraceSample;

    fn ticks(rec: &mut McapRecording<impl Write + Seek>, run: u32, range: std::ops::Range<u64>) {
        for k in range {
            let mut s = TraceSample { sequence: k, ..Default::default() };
            s.signals.reference_m = k as f64 * 1e-9;
            rec.tick(run, 100_000, &s, 1_000_000_000).unwrap();
        }
    }

    #[test]
    fn a_finished_recording_reads_back_with_every_message() {
        let mut out = std::io::Cursor::new(Vec::new());
        let mut rec = McapRecording::new(&mut out, &BTreeMap::from([("instance".into(), "lab".into())])).unwrap();
        ticks(&mut rec, 1, 0..250);
        // SAFETY: a plain-old-data message type: all zeros is a valid value.
        let snap: Box<StatusSnapshot> = Box::new(unsafe { std::mem::zeroed() });
        rec.status(&snap).unwrap();
        let (counts, _) = rec.finish().unwrap();
        assert_eq!(counts, vec![250, 1, 1, 1, 1]);
        let bytes = out.into_inner();
        let summary = mcap::Summary::read(&bytes).unwrap().expect("a finished file has a summary");
        let stats = summary.stats.unwrap();
        assert_eq!(stats.message_count, 254);
        let mut k = 0;
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            if m.channel.topic == "/trace" {
                let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
                assert_eq!(v["k"].as_u64(), Some(k));
                assert_eq!(m.log_time, 1_000_000_000 + k * 100_000);
                k += 1;
            }
        }
        assert_eq!(k, 250);
    }

    #[test]
    fn a_recording_cut_after_a_flush_keeps_what_was_flushed() {
        let file = tempfile::NamedTempFile::new().unwrap();
        let mut rec = McapRecording::new(file.reopen().unwrap(), &BTreeMap::new()).unwrap();
        ticks(&mut rec, 1, 0..100);
        rec.flush().unwrap();
        ticks(&mut rec, 1, 100..130);
        // Killed here: what is in the file is all there is (no summary, no footer, a torn chunk).
        let cut = std::fs::read(file.path()).unwrap();
        std::mem::forget(rec);
        let mut read = 0;
        for m in mcap::MessageStream::new_with_options(&cut, enumset::EnumSet::only(mcap::read::Options::IgnoreEndMagic)).unwrap() {
            match m {
                Ok(_) => read += 1,
                Err(_) => break,
            }
        }
        assert!(read >= 100, "every flushed message is readable, got {read}");
    }
}
