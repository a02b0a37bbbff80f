//! A Foxglove live view: a Foxglove WebSocket server (protocol v1, in the `foxglove` crate's own
//! message types, on tokio-tungstenite and its own tokio runtime) with the channels of
//! [`crate::channels`], and, only when tuning is allowed, the daemon's live parameters behind
//! Foxglove's Parameters capability.
//!
//! Every connection is judged at the WebSocket handshake by [`crate::access`] (browser Origin,
//! token, subprotocol) before anything is sent to it; a refused one gets an HTTP error and is
//! closed. (The `foxglove` crate's own server accepts on its own listener and checks only the
//! subprotocol: it has no hook for these checks and does not tell a parameter handler which peer
//! asked, so this module serves the protocol itself.) With TLS (`TlsFiles`) the handshake runs
//! inside it.
//!
//! The server never calls back into the bus: a client's parameter request is queued
//! ([`ParameterCall`], at most [`PARAMETER_QUEUE`]; beyond, it is refused as busy and counted) for
//! the thread that owns the tuning ports. Publishing never blocks: each client has a bounded queue
//! ([`CLIENT_BACKLOG`]); a message for a full queue is dropped for that client and counted.

use crate::access::{Access, Refusal, Upgrade, admit};
use crate::channels::{
    LatencyMessage, RtMessage, STATUS_TOPIC, StatusMessage, TRACE_TOPIC, TickClock, TraceMessage, channels, encode, status_log_time_ns,
};
use foxglove::websocket::{Parameter, Status};
use foxglove::ws_protocol::client::ClientMessage;
use foxglove::ws_protocol::schema::Schema;
use foxglove::ws_protocol::server::{Advertise, Channel, MessageData, ParameterValues, RemoveStatus, ServerInfo, server_info::Capability};
use foxglove::ws_protocol::{BinaryMessage, JsonMessage};
use futures_util::{SinkExt, StreamExt};
use galfenol_bus::telemetry::{StatusSnapshot, TraceBatch};
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite};
use tokio::sync::mpsc;
use tokio_tungstenite::tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tokio_tungstenite::tungstenite::http::{HeaderValue, StatusCode};
use tokio_tungstenite::tungstenite::protocol::WebSocketConfig;
use tokio_tungstenite::tungstenite::{Message, Utf8Bytes};

/// Why the server could not start.
#[derive(Debug, thiserror::Error)]
pub enum LiveViewError {
    #[error("cannot listen on {addr}: {reason}")]
    Listen { addr: String, reason: String },
    #[error("{flag} {path}: {reason}")]
    Tls { flag: &'static str, path: String, reason: String },
    #[error("cannot start the server's runtime: {0}")]
    Runtime(String),
}

/// A certificate chain and its private key (PEM files) for `wss://`.
#[derive(Debug, Clone)]
pub struct TlsFiles {
    pub cert: PathBuf,
    pub key: PathBuf,
}

/// How the view is served.
#[derive(Debug, Clone)]
pub struct ViewOptions {
    pub host: String,
    /// 0: any free port.
    pub port: u16,
    /// The server's name, shown by Foxglove.
    pub name: String,
    /// Publish every n-th tick (1: all).
    pub every: u64,
    /// Who may connect.
    pub access: Access,
    /// Advertise the Parameters capability and pass parameter requests on; without it every
    /// parameter request is refused.
    pub tuning: bool,
    pub tls: Option<TlsFiles>,
}

/// Clients' per-client queue, messages: 2 s of ticks at 10 kHz (bounded memory; a slower client
/// loses what does not fit, counted).
pub const CLIENT_BACKLOG: usize = 20_000;
/// Parameter requests waiting for the tuning thread, all clients together; beyond, a request is
/// refused as busy (and counted).
pub const PARAMETER_QUEUE: usize = 32;
/// Connections at once; beyond, a new one is closed before its handshake.
pub const MAX_CONNECTIONS: usize = 16;
/// A handshake (TLS and WebSocket) must finish within this.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);
/// Largest message a client may send (a parameter set is at most 16 KiB of text).
const MAX_CLIENT_MESSAGE_BYTES: usize = 1 << 20;
/// Control messages (statuses, parameter values) queued per client.
const CONTROL_BACKLOG: usize = 256;

/// Where a parameter request came from, and the way back to it.
#[derive(Debug, Clone)]
pub struct ClientRef {
    peer: SocketAddr,
    control: mpsc::Sender<Message>,
}

impl ClientRef {
    /// The client's address as the TCP connection shows it.
    pub fn peer(&self) -> SocketAddr {
        self.peer
    }

    /// An error status for this client only.
    pub fn send_error(&self, message: impl Into<String>) {
        self.send_status(Status::error(message));
    }

    /// A warning status for this client only.
    pub fn send_warning(&self, message: impl Into<String>) {
        self.send_status(Status::warning(message));
    }

    /// A status for this client only.
    fn send_status(&self, status: Status) {
        let _ = self.control.try_send(text(&status));
    }

    /// Parameter values, the answer to request `id`.
    pub fn respond(&self, parameters: Vec<Parameter>, id: Option<String>) {
        let mut values = ParameterValues::new(parameters);
        values.id = id;
        let _ = self.control.try_send(text(&values));
    }
}

/// A client's parameter request, for the thread that talks to the daemon.
#[derive(Debug)]
pub enum ParameterCall {
    /// Values of `names` (empty: all).
    Get { client: ClientRef, names: Vec<String>, id: Option<String> },
    /// Set all of `parameters` together, or none.
    Set { client: ClientRef, parameters: Vec<Parameter>, id: Option<String> },
}

fn text(m: &impl JsonMessage) -> Message {
    Message::Text(Utf8Bytes::from(m.to_string()))
}

/// The channels the view advertises, by index: their ids are index + 1.
const CHANNELS: usize = 4;
const TRACE: usize = 0;
const STATUS: usize = 1;
const RT: usize = 2;
const LATENCY: usize = 3;

/// One connected client.
struct Slot {
    id: u64,
    peer: SocketAddr,
    data: mpsc::Sender<Message>,
    control: mpsc::Sender<Message>,
    /// Subscription id per channel index.
    subscriptions: Mutex<[Option<u32>; CHANNELS]>,
}

/// What the server's tasks and the publishing thread share.
struct Shared {
    access: Access,
    tuning: bool,
    server_info: String,
    advertise: String,
    clients: Mutex<Vec<Arc<Slot>>>,
    /// Subscribers per channel (publishing skips a channel nobody wants).
    subscribers: [AtomicUsize; CHANNELS],
    /// Statuses every client is told on connecting (by id).
    statuses: Mutex<BTreeMap<String, Status>>,
    calls: SyncSender<ParameterCall>,
    next_id: AtomicU64,
    counters: Counters,
}

/// What the view refused and dropped so far.
#[derive(Debug, Default)]
struct Counters {
    refused: AtomicU64,
    dropped: AtomicU64,
    busy: AtomicU64,
}

/// Counters of a live view.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ViewStats {
    /// Connections refused at the handshake (Origin, token, subprotocol, too many).
    pub refused_connections: u64,
    /// Messages dropped for clients whose queue was full.
    pub dropped_messages: u64,
    /// Parameter requests refused because [`PARAMETER_QUEUE`] were waiting.
    pub busy_requests: u64,
}

/// A running live view.
pub struct LiveView {
    shared: Arc<Shared>,
    runtime: Option<tokio::runtime::Runtime>,
    port: u16,
    clock: TickClock,
    buf: Vec<u8>,
    every: u64,
    /// Trace messages sent (to at least one subscriber).
    pub trace_sent: u64,
}

const NO_DAEMON_STATUS: &str = "galfenol-no-daemon";

impl LiveView {
    /// Listen as `options` say; clients' parameter calls (only with tuning) arrive on the
    /// returned receiver.
    pub fn start(options: &ViewOptions) -> Result<(Self, Receiver<ParameterCall>), LiveViewError> {
        let tls = options.tls.as_ref().map(tls_acceptor).transpose()?;
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("galfenol-foxglove")
            .enable_io()
            .enable_time()
            .build()
            .map_err(|e| LiveViewError::Runtime(e.to_string()))?;
        let addr = format!("{}:{}", options.host, options.port);
        let listen_err = |e: std::io::Error| LiveViewError::Listen { addr: addr.clone(), reason: e.to_string() };
        let listener = runtime.block_on(tokio::net::TcpListener::bind((options.host.as_str(), options.port))).map_err(listen_err)?;
        let port = listener.local_addr().map_err(listen_err)?.port();
        let (calls_tx, calls) = sync_channel(PARAMETER_QUEUE);
        let capabilities = if options.tuning { vec![Capability::Parameters] } else { Vec::new() };
        let mut advertised = Vec::new();
        for (i, spec) in channels(false).into_iter().enumerate().take(CHANNELS) {
            let channel = Channel::builder(i as u64 + 1, spec.topic, "json")
                .with_schema(Schema::new(spec.schema_name, "jsonschema", spec.schema.into_bytes()))
                .build()
                .map_err(|e| LiveViewError::Runtime(format!("channel {}: {e}", spec.topic)))?;
            advertised.push(channel.into_owned());
        }
        debug_assert_eq!((TRACE_TOPIC, STATUS_TOPIC), (&*advertised[TRACE].topic, &*advertised[STATUS].topic));
        let shared = Arc::new(Shared {
            access: options.access.clone(),
            tuning: options.tuning,
            server_info: ServerInfo::new(options.name.clone()).with_capabilities(capabilities).to_string(),
            advertise: Advertise::new(advertised).to_string(),
            clients: Mutex::new(Vec::new()),
            subscribers: Default::default(),
            statuses: Mutex::new(BTreeMap::new()),
            calls: calls_tx,
            next_id: AtomicU64::new(1),
            counters: Counters::default(),
        });
        runtime.spawn(accept_loop(Arc::clone(&shared), listener, tls));
        let view = Self {
            shared,
            runtime: Some(runtime),
            port,
            clock: TickClock::default(),
            buf: Vec::with_capacity(1024),
            every: options.every.max(1),
            trace_sent: 0,
        };
        Ok((view, calls))
    }

    /// The port it listens on.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// Clients connected now.
    pub fn clients(&self) -> usize {
        self.shared.clients.lock().map_or(0, |c| c.len())
    }

    /// What it refused and dropped so far.
    pub fn stats(&self) -> ViewStats {
        let c = &self.shared.counters;
        ViewStats {
            refused_connections: c.refused.load(Ordering::Relaxed),
            dropped_messages: c.dropped.load(Ordering::Relaxed),
            busy_requests: c.busy.load(Ordering::Relaxed),
        }
    }

    /// The ticks of a batch (every `every`-th), to the clients subscribed to the trace.
    pub fn batch(&mut self, b: &TraceBatch, now_unix_ns: u64) {
        if self.shared.subscribers[TRACE].load(Ordering::Relaxed) == 0 {
            return;
        }
        for s in b.samples.iter().take(b.count as usize) {
            if s.sequence % self.every != 0 {
                continue;
            }
            let t = self.clock.log_time_ns(b.run_id, s.sequence, b.period_ns, now_unix_ns);
            encode(&TraceMessage::new(b.run_id, b.period_ns, s), &mut self.buf);
            if self.shared.publish(TRACE, t, &self.buf) {
                self.trace_sent += 1;
            }
        }
    }

    /// A status snapshot: status, RT and latency messages.
    pub fn snapshot(&mut self, s: &StatusSnapshot) {
        let t = status_log_time_ns(s);
        if self.shared.subscribers[STATUS].load(Ordering::Relaxed) > 0 {
            encode(&StatusMessage::new(s), &mut self.buf);
            self.shared.publish(STATUS, t, &self.buf);
        }
        if self.shared.subscribers[RT].load(Ordering::Relaxed) > 0 {
            encode(&RtMessage::new(s), &mut self.buf);
            self.shared.publish(RT, t, &self.buf);
        }
        if self.shared.subscribers[LATENCY].load(Ordering::Relaxed) > 0 {
            encode(&LatencyMessage::new(s), &mut self.buf);
            self.shared.publish(LATENCY, t, &self.buf);
        }
    }

    /// Tell every client whether a daemon is there (a warning that stays until it is).
    pub fn daemon_present(&self, present: bool, instance: &str) {
        if present {
            self.shared.remove_status(NO_DAEMON_STATUS);
        } else {
            self.shared.set_status(
                Status::warning(format!("no daemon is running for instance \"{instance}\"; waiting for one")).with_id(NO_DAEMON_STATUS),
            );
        }
    }

    /// Tell every client these parameters' new values (only when tuning is served).
    pub fn publish_parameters(&self, parameters: Vec<Parameter>) {
        if self.shared.tuning {
            self.shared.broadcast(&text(&ParameterValues::new(parameters)));
        }
    }

    /// Stop the server (clients are disconnected).
    pub fn stop(mut self) {
        if let Some(rt) = self.runtime.take() {
            rt.shutdown_timeout(Duration::from_secs(2));
        }
    }
}

impl Shared {
    /// `payload` on channel `index` to every subscriber; whether anyone was subscribed.
    fn publish(&self, index: usize, log_time_ns: u64, payload: &[u8]) -> bool {
        let Ok(clients) = self.clients.lock() else { return false };
        let mut any = false;
        for c in clients.iter() {
            let sub = c.subscriptions.lock().map_or(None, |s| s[index]);
            if let Some(sub) = sub {
                any = true;
                let frame = MessageData::new(sub, log_time_ns, payload).to_bytes();
                if c.data.try_send(Message::Binary(frame.into())).is_err() {
                    self.counters.dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
        any
    }

    fn broadcast(&self, m: &Message) {
        if let Ok(clients) = self.clients.lock() {
            for c in clients.iter() {
                let _ = c.control.try_send(m.clone());
            }
        }
    }

    fn set_status(&self, status: Status) {
        let m = text(&status);
        if let (Some(id), Ok(mut all)) = (status.id.clone(), self.statuses.lock()) {
            all.insert(id, status);
        }
        self.broadcast(&m);
    }

    fn remove_status(&self, id: &str) {
        let was = self.statuses.lock().is_ok_and(|mut all| all.remove(id).is_some());
        if was {
            self.broadcast(&text(&RemoveStatus::new([id])));
        }
    }
}

fn tls_acceptor(files: &TlsFiles) -> Result<tokio_rustls::TlsAcceptor, LiveViewError> {
    use tokio_rustls::rustls;
    use tokio_rustls::rustls::pki_types::pem::PemObject;
    use tokio_rustls::rustls::pki_types::{CertificateDer, PrivateKeyDer};
    let cert_err = |reason: String| LiveViewError::Tls { flag: "--tls-cert", path: files.cert.display().to_string(), reason };
    let key_err = |reason: String| LiveViewError::Tls { flag: "--tls-key", path: files.key.display().to_string(), reason };
    let certs: Vec<CertificateDer<'static>> = CertificateDer::pem_file_iter(&files.cert)
        .map_err(|e| cert_err(e.to_string()))?
        .collect::<Result<_, _>>()
        .map_err(|e| cert_err(e.to_string()))?;
    if certs.is_empty() {
        return Err(cert_err("no certificate in the file (expected PEM, -----BEGIN CERTIFICATE-----)".into()));
    }
    let key = PrivateKeyDer::from_pem_file(&files.key).map_err(|e| key_err(format!("{e} (expected a PEM private key)")))?;
    // ring: the provider the tree already builds for zenoh (aws-lc-rs would add minutes of a
    // cold build). Deprecated in rustls 0.23.48 for having no post-quantum key exchange, which
    // this link does not need to promise.
    #[allow(deprecated)]
    let provider = rustls::crypto::ring::default_provider();
    let config = rustls::ServerConfig::builder_with_provider(Arc::new(provider))
        .with_safe_default_protocol_versions()
        .map_err(|e| cert_err(e.to_string()))?
        .with_no_client_auth()
        .with_single_cert(certs, key)
        .map_err(|e| key_err(format!("does not fit the certificate: {e}")))?;
    Ok(tokio_rustls::TlsAcceptor::from(Arc::new(config)))
}

async fn accept_loop(shared: Arc<Shared>, listener: tokio::net::TcpListener, tls: Option<tokio_rustls::TlsAcceptor>) {
    let slots = Arc::new(tokio::sync::Semaphore::new(MAX_CONNECTIONS));
    loop {
        let Ok((tcp, peer)) = listener.accept().await else {
            tokio::time::sleep(Duration::from_millis(50)).await;
            continue;
        };
        let Ok(permit) = Arc::clone(&slots).try_acquire_owned() else {
            shared.counters.refused.fetch_add(1, Ordering::Relaxed);
            eprintln!("galfenol foxglove: refused {peer}: {MAX_CONNECTIONS} connections are open");
            continue;
        };
        let shared = Arc::clone(&shared);
        let tls = tls.clone();
        tokio::spawn(async move {
            let _permit = permit;
            let _ = tcp.set_nodelay(true);
            match tls {
                None => serve(shared, tcp, peer).await,
                Some(acceptor) => match tokio::time::timeout(HANDSHAKE_TIMEOUT, acceptor.accept(tcp)).await {
                    Ok(Ok(stream)) => serve(shared, stream, peer).await,
                    Ok(Err(e)) => refused(&shared, peer, &format!("TLS handshake failed: {e}")),
                    Err(_) => refused(&shared, peer, "TLS handshake timed out"),
                },
            }
        });
    }
}

fn refused(shared: &Shared, peer: SocketAddr, why: &str) {
    shared.counters.refused.fetch_add(1, Ordering::Relaxed);
    eprintln!("galfenol foxglove: refused {peer}: {why}");
}

/// What a handshake request shows, for [`admit`].
fn upgrade_of(req: &Request) -> Upgrade<'_> {
    let header = |name: &str| req.headers().get(name).map(|v| v.to_str().unwrap_or("(not text)"));
    Upgrade {
        query: req.uri().query(),
        origin: header("origin"),
        subprotocols: req
            .headers()
            .get_all("sec-websocket-protocol")
            .iter()
            .flat_map(|h| h.to_str().unwrap_or_default().split(','))
            .map(str::trim)
            .collect(),
        authorization: header("authorization"),
    }
}

async fn serve<S: AsyncRead + AsyncWrite + Unpin>(shared: Arc<Shared>, stream: S, peer: SocketAddr) {
    let mut refusal: Option<Refusal> = None;
    let check = |req: &Request, mut res: Response| -> Result<Response, ErrorResponse> {
        match admit(&shared.access, &upgrade_of(req)) {
            Ok(protocol) => {
                res.headers_mut().insert("sec-websocket-protocol", HeaderValue::from_static(protocol));
                Ok(res)
            }
            Err(why) => {
                let mut e = ErrorResponse::new(Some(format!("{why}\n")));
                *e.status_mut() = StatusCode::from_u16(why.http_status()).unwrap_or(StatusCode::FORBIDDEN);
                refusal = Some(why);
                Err(e)
            }
        }
    };
    let config = WebSocketConfig::default().max_message_size(Some(MAX_CLIENT_MESSAGE_BYTES)).max_frame_size(Some(MAX_CLIENT_MESSAGE_BYTES));
    let handshake =
        tokio::time::timeout(HANDSHAKE_TIMEOUT, tokio_tungstenite::accept_hdr_async_with_config(stream, check, Some(config))).await;
    let ws = match handshake {
        Ok(Ok(ws)) => ws,
        Ok(Err(e)) => return refused(&shared, peer, &refusal.map_or_else(|| format!("handshake failed: {e}"), |r| r.to_string())),
        Err(_) => return refused(&shared, peer, "handshake timed out"),
    };
    let (data_tx, mut data_rx) = mpsc::channel(CLIENT_BACKLOG);
    let (control_tx, mut control_rx) = mpsc::channel(CONTROL_BACKLOG);
    let slot = Arc::new(Slot {
        id: shared.next_id.fetch_add(1, Ordering::Relaxed),
        peer,
        data: data_tx,
        control: control_tx,
        subscriptions: Mutex::new([None; CHANNELS]),
    });
    let (mut sink, mut incoming) = ws.split();
    let mut hello = vec![Message::Text(shared.server_info.clone().into()), Message::Text(shared.advertise.clone().into())];
    hello.extend(shared.statuses.lock().map(|s| s.values().map(text).collect::<Vec<_>>()).unwrap_or_default());
    for m in hello {
        if sink.send(m).await.is_err() {
            return;
        }
    }
    if let Ok(mut clients) = shared.clients.lock() {
        clients.push(Arc::clone(&slot));
    }
    loop {
        tokio::select! {
            biased;
            m = control_rx.recv() => match m {
                Some(m) => if sink.send(m).await.is_err() { break },
                None => break,
            },
            m = incoming.next() => match m {
                Some(Ok(m)) => on_message(&shared, &slot, m),
                Some(Err(_)) | None => break,
            },
            m = data_rx.recv() => match m {
                Some(m) => if sink.send(m).await.is_err() { break },
                None => break,
            },
        }
    }
    if let Ok(mut clients) = shared.clients.lock() {
        clients.retain(|c| c.id != slot.id);
    }
    if let Ok(subs) = slot.subscriptions.lock() {
        for (i, s) in subs.iter().enumerate() {
            if s.is_some() {
                shared.subscribers[i].fetch_sub(1, Ordering::Relaxed);
            }
        }
    }
}

/// One message from a client.
fn on_message(shared: &Shared, slot: &Slot, m: Message) {
    let client = ClientRef { peer: slot.peer, control: slot.control.clone() };
    let parsed = match &m {
        Message::Text(_) | Message::Binary(_) => ClientMessage::try_from(&m),
        _ => return, // ping, pong, close: tungstenite's
    };
    let msg = match parsed {
        Ok(msg) => msg,
        Err(e) => return client.send_error(format!("cannot read the message: {e}")),
    };
    let read_only = "parameters are not served here: start `galfenol foxglove` with --allow-tuning to read and change them";
    match msg {
        ClientMessage::Subscribe(s) => {
            let Ok(mut subs) = slot.subscriptions.lock() else { return };
            for sub in s.subscriptions {
                match usize::try_from(sub.channel_id).ok().and_then(|id| id.checked_sub(1)).filter(|i| *i < CHANNELS) {
                    Some(i) => {
                        if subs[i].replace(sub.id).is_none() {
                            shared.subscribers[i].fetch_add(1, Ordering::Relaxed);
                        }
                    }
                    None => client.send_error(format!("no channel {}", sub.channel_id)),
                }
            }
        }
        ClientMessage::Unsubscribe(u) => {
            let Ok(mut subs) = slot.subscriptions.lock() else { return };
            for id in u.subscription_ids {
                for (i, s) in subs.iter_mut().enumerate() {
                    if *s == Some(id) {
                        *s = None;
                        shared.subscribers[i].fetch_sub(1, Ordering::Relaxed);
                    }
                }
            }
        }
        ClientMessage::GetParameters(g) if shared.tuning => {
            queue(shared, &client, ParameterCall::Get { client: client.clone(), names: g.parameter_names, id: g.id })
        }
        ClientMessage::SetParameters(s) if shared.tuning => {
            queue(shared, &client, ParameterCall::Set { client: client.clone(), parameters: s.parameters, id: s.id })
        }
        ClientMessage::GetParameters(_) | ClientMessage::SetParameters(_) => client.send_error(read_only),
        ClientMessage::SubscribeParameterUpdates(_) | ClientMessage::UnsubscribeParameterUpdates(_) => {
            client.send_error("parameter subscriptions are not served here (get the parameters again after a change)")
        }
        _ => client.send_error("not served here: this server only publishes its channels (and parameters with --allow-tuning)"),
    }
}

fn queue(shared: &Shared, client: &ClientRef, call: ParameterCall) {
    match shared.calls.try_send(call) {
        Ok(()) => {}
        Err(TrySendError::Full(_)) => {
            shared.counters.busy.fetch_add(1, Ordering::Relaxed);
            client.send_error(format!("busy: {PARAMETER_QUEUE} parameter requests are waiting; try again"));
        }
        Err(TrySendError::Disconnected(_)) => client.send_error("the view is stopping"),
    }
}
