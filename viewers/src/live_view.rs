//! A Foxglove live view: a Foxglove WebSocket server (the `foxglove` crate, on its own tokio
//! runtime) with the channels of [`crate::channels`], and the daemon's live parameters behind
//! Foxglove's Parameters capability.
//!
//! The server never calls back into the bus: a client's parameter request is queued
//! ([`ParameterCall`]) for the thread that owns the tuning ports, which answers it with the daemon's
//! own validation. Publishing never blocks: each client has a bounded queue, and a slow client
//! loses its oldest messages (the `foxglove` crate's policy).

use crate::channels::{
    LatencyMessage, RtMessage, STATUS_TOPIC, StatusMessage, TRACE_TOPIC, TickClock, TraceMessage, channels, encode, status_log_time_ns,
};
use foxglove::websocket::{AnyClient, GetParametersResponder, Parameter, ParameterHandler, SetParametersResponder, Status};
use foxglove::{Context, PartialMetadata, RawChannel, Schema, WebSocketServer, WebSocketServerHandle};
use galfenol_bus::telemetry::{StatusSnapshot, TraceBatch};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex};

/// Why the server could not start.
#[derive(Debug, thiserror::Error)]
pub enum LiveViewError {
    #[error("cannot listen on {addr}: {reason}")]
    Listen { addr: String, reason: String },
    #[error("cannot create channel {topic}: {reason}")]
    Channel { topic: &'static str, reason: String },
}

/// A client's parameter request, for the thread that talks to the daemon.
pub enum ParameterCall {
    /// Values of `names` (empty: all).
    Get { client: AnyClient, names: Vec<String>, responder: GetParametersResponder },
    /// Set all of `parameters` together, or none.
    Set { client: AnyClient, parameters: Vec<Parameter>, responder: SetParametersResponder },
}

struct Handler {
    calls: Mutex<Sender<ParameterCall>>,
}

impl ParameterHandler for Handler {
    fn get(&self, client: AnyClient, names: Vec<String>, _request_id: Option<String>, responder: GetParametersResponder) {
        // A closed queue (the view is stopping) drops the responder: the client is told.
        let _ = self.calls.lock().map(|tx| tx.send(ParameterCall::Get { client, names, responder }));
    }

    fn set(&self, client: AnyClient, parameters: Vec<Parameter>, _request_id: Option<String>, responder: SetParametersResponder) {
        let _ = self.calls.lock().map(|tx| tx.send(ParameterCall::Set { client, parameters, responder }));
    }
}

/// Clients' per-client queue, messages: 2 s of ticks at 10 kHz (bounded memory; a slower client
/// loses the oldest).
pub const CLIENT_BACKLOG: usize = 20_000;

/// A running live view.
pub struct LiveView {
    _ctx: Arc<Context>,
    server: Option<WebSocketServerHandle>,
    trace: Arc<RawChannel>,
    status: Arc<RawChannel>,
    rt: Arc<RawChannel>,
    latency: Arc<RawChannel>,
    clock: TickClock,
    buf: Vec<u8>,
    every: u64,
    /// Trace messages sent (to at least one subscriber).
    pub trace_sent: u64,
}

const NO_DAEMON_STATUS: &str = "galfenol-no-daemon";

impl LiveView {
    /// Listen on `host:port` (0: any free port) as `name`, with the Parameters capability:
    /// clients' parameter calls arrive on the returned receiver. `every`: publish every n-th
    /// tick (1: all).
    pub fn start(host: &str, port: u16, name: &str, every: u64) -> Result<(Self, Receiver<ParameterCall>), LiveViewError> {
        let ctx = Context::new();
        let (tx, calls) = channel();
        let builder = WebSocketServer::new()
            .name(name)
            .bind(host, port)
            .context(&ctx)
            .message_backlog_size(CLIENT_BACKLOG)
            .parameter_handler(Arc::new(Handler { calls: Mutex::new(tx) }));
        let server =
            builder.start_blocking().map_err(|e| LiveViewError::Listen { addr: format!("{host}:{port}"), reason: e.to_string() })?;
        let mut made = Vec::new();
        for spec in channels(false) {
            let channel = ctx
                .channel_builder(spec.topic)
                .message_encoding("json")
                .schema(Schema::new(spec.schema_name, "jsonschema", spec.schema.into_bytes()))
                .build_raw()
                .map_err(|e| LiveViewError::Channel { topic: spec.topic, reason: e.to_string() })?;
            made.push(channel);
        }
        debug_assert_eq!((TRACE_TOPIC, STATUS_TOPIC), (made[0].topic(), made[1].topic()));
        let [trace, status, rt, latency]: [Arc<RawChannel>; 4] =
            made.try_into().map_err(|_| LiveViewError::Channel { topic: TRACE_TOPIC, reason: "channel list changed".into() })?;
        let view = Self {
            _ctx: ctx,
            server: Some(server),
            trace,
            status,
            rt,
            latency,
            clock: TickClock::default(),
            buf: Vec::with_capacity(1024),
            every: every.max(1),
            trace_sent: 0,
        };
        Ok((view, calls))
    }

    /// The port it listens on.
    pub fn port(&self) -> u16 {
        self.server.as_ref().map_or(0, WebSocketServerHandle::port)
    }

    /// Clients connected now.
    pub fn clients(&self) -> usize {
        self.server.as_ref().map_or(0, WebSocketServerHandle::client_count)
    }

    /// The ticks of a batch (every `every`-th), to the clients subscribed to the trace.
    pub fn batch(&mut self, b: &TraceBatch, now_unix_ns: u64) {
        if !self.trace.has_sinks() {
            return;
        }
        for s in b.samples.iter().take(b.count as usize) {
            if s.sequence % self.every != 0 {
                continue;
            }
            let t = self.clock.log_time_ns(b.run_id, s.sequence, b.period_ns, now_unix_ns);
            encode(&TraceMessage::new(b.run_id, b.period_ns, s), &mut self.buf);
            self.trace.log_with_meta(&self.buf, PartialMetadata::with_log_time(t));
            self.trace_sent += 1;
        }
    }

    /// A status snapshot: status, RT and latency messages.
    pub fn snapshot(&mut self, s: &StatusSnapshot) {
        let t = PartialMetadata::with_log_time(status_log_time_ns(s));
        if self.status.has_sinks() {
            encode(&StatusMessage::new(s), &mut self.buf);
            self.status.log_with_meta(&self.buf, t);
        }
        if self.rt.has_sinks() {
            encode(&RtMessage::new(s), &mut self.buf);
            self.rt.log_with_meta(&self.buf, t);
        }
        if self.latency.has_sinks() {
            encode(&LatencyMessage::new(s), &mut self.buf);
            self.latency.log_with_meta(&self.buf, t);
        }
    }

    /// Tell every client whether a daemon is there (a warning that stays until it is).
    pub fn daemon_present(&self, present: bool, instance: &str) {
        let Some(server) = &self.server else { return };
        if present {
            server.remove_status(vec![NO_DAEMON_STATUS.to_owned()]);
        } else {
            server.publish_status(
                Status::warning(format!("no daemon is running for instance \"{instance}\"; waiting for one")).with_id(NO_DAEMON_STATUS),
            );
        }
    }

    /// Tell the clients subscribed to these parameters their new values.
    pub fn publish_parameters(&self, parameters: Vec<Parameter>) {
        if let Some(server) = &self.server {
            server.publish_parameter_values(parameters);
        }
    }

    /// Stop the server (clients are disconnected).
    pub fn stop(mut self) {
        if let Some(server) = self.server.take() {
            server.stop().wait_blocking();
        }
    }
}
