//! One service carried one way: [`Outbound`] takes a local service's messages and puts them on
//! zenoh; [`Inbound`] takes them off zenoh and publishes them on the local service (created with
//! the daemon's settings when the daemon is on the other side).
//!
//! Parameter requests travel apart by what they do ([`RequestsOut`], [`RequestsIn`]): reads on
//! one zenoh key, changes on another, so zenoh's access control can tell them apart; the side that
//! takes them off zenoh delivers a request only if its op belongs on its key, and stamps its
//! `via` with the zenoh peer it came from, whatever the request said.
//!
//! Never blocks: local ports are polled, zenoh puts drop under congestion, and zenoh's side
//! queues into a bounded ring that drops its oldest. Every loss shows as a gap in the messages'
//! own sequence numbers, as for a slow local client.

use crate::wire::{Route, bytes_of, fill, key};
use galfenol_bus::params::{ParamRequest, VIA_BYTES, put_text};
use galfenol_bus::ports::{BusError, Ipc};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{Node, ZeroCopySend};
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use std::fmt::Debug;
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::handlers::{RingChannel, RingChannelHandler};
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;

/// Opens (or creates) the local service of a route; `Ok(None)`: it does not exist (yet).
pub type OpenService<T> = Box<dyn Fn(&Node<Ipc>) -> Result<Option<PortFactory<Ipc, T, ()>>, BusError>>;

/// A local service and this route's subscriber on it.
type Subscribed<T> = (PortFactory<Ipc, T, ()>, Subscriber<Ipc, T, ()>);
/// A local service and this route's publisher on it.
type Publishing<T> = (PortFactory<Ipc, T, ()>, Publisher<Ipc, T, ()>);

/// Why a route failed.
#[derive(Debug, thiserror::Error)]
pub enum RouteError {
    #[error("{route:?}: {source}")]
    Bus { route: Route, source: BusError },
    #[error("{route:?}: {what}: {reason}")]
    Port { route: Route, what: &'static str, reason: String },
    #[error("{route:?}: zenoh: {reason}")]
    Zenoh { route: Route, reason: String },
}

/// What a route did so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RouteStats {
    /// Messages carried (put on zenoh, or published locally).
    pub carried: u64,
    /// Received with the wrong size (another build): not delivered.
    pub wrong_size: u64,
    /// Arrived while the local service was not there (no daemon on this side): not delivered.
    pub no_service: u64,
    /// zenoh refused a put.
    pub put_errors: u64,
    /// A request whose op does not belong on the key it came on (a change on the read key), or
    /// an op the bridge does not carry: not delivered.
    pub wrong_op: u64,
}

/// A route (or two, sharing one local service) being pumped.
pub trait Pump {
    /// Carry what is queued now; returns how many messages.
    fn pump(&mut self, node: &Node<Ipc>) -> Result<usize, RouteError>;
    /// Each route's counters.
    fn stats(&self) -> Vec<(Route, RouteStats)>;
    /// Open the local service now if this route publishes on it (the importing side serves its
    /// clients from the start, before the first message).
    fn prepare(&mut self, _node: &Node<Ipc>) -> Result<(), RouteError> {
        Ok(())
    }
}

/// How long a daemon's service may be silent before the route looks for it again (the daemon
/// restarted: its services are new).
const SILENCE: Duration = Duration::from_secs(3);
/// How often a missing service is looked for.
const RETRY: Duration = Duration::from_millis(20);

/// Publish on the route's local service if not yet publishing and the service exists (its daemon
/// runs).
fn publish<T: ZeroCopySend + Copy + Debug + 'static>(
    slot: &mut Option<Publishing<T>>,
    open: &OpenService<T>,
    node: &Node<Ipc>,
    route: Route,
) -> Result<(), RouteError> {
    if slot.is_none()
        && let Some(factory) = open(node).map_err(|source| RouteError::Bus { route, source })?
    {
        let publisher =
            factory.publisher_builder().create().map_err(|e| RouteError::Port { route, what: "publish", reason: e.to_string() })?;
        *slot = Some((factory, publisher));
    }
    Ok(())
}

/// Subscribe to the route's local service if not yet subscribed and the last try is [`RETRY`] ago
/// (the service exists once its daemon runs); whether it subscribed now.
fn subscribe<T: ZeroCopySend + Copy + Debug + 'static>(
    slot: &mut Option<Subscribed<T>>,
    last_try: &mut Option<Instant>,
    open: &OpenService<T>,
    node: &Node<Ipc>,
    route: Route,
) -> Result<bool, RouteError> {
    if slot.is_some() || last_try.is_some_and(|t| t.elapsed() < RETRY) {
        return Ok(false);
    }
    *last_try = Some(Instant::now());
    let Some(factory) = open(node).map_err(|source| RouteError::Bus { route, source })? else { return Ok(false) };
    let sub = factory.subscriber_builder().create().map_err(|e| RouteError::Port { route, what: "subscribe", reason: e.to_string() })?;
    *slot = Some((factory, sub));
    Ok(true)
}

/// Local service → zenoh.
pub struct Outbound<T: ZeroCopySend + Copy + Debug + 'static> {
    route: Route,
    open: OpenService<T>,
    subscriber: Option<Subscribed<T>>,
    publisher: zenoh::pubsub::Publisher<'static>,
    /// The service is another process's (the daemon's): after a silence, look for it again.
    reattach: bool,
    last_message: Instant,
    last_try: Option<Instant>,
    stats: RouteStats,
}

impl<T: ZeroCopySend + Copy + Debug + 'static> Outbound<T> {
    pub fn new(session: &zenoh::Session, instance: &str, route: Route, open: OpenService<T>, reattach: bool) -> Result<Self, RouteError> {
        let publisher = session
            .declare_publisher(key::<T>(instance, route))
            .congestion_control(CongestionControl::Drop)
            .express(true)
            .wait()
            .map_err(|e| RouteError::Zenoh { route, reason: e.to_string() })?;
        Ok(Self {
            route,
            open,
            subscriber: None,
            publisher,
            reattach,
            last_message: Instant::now(),
            last_try: None,
            stats: RouteStats::default(),
        })
    }
}

impl<T: ZeroCopySend + Copy + Debug + 'static> Pump for Outbound<T> {
    fn pump(&mut self, node: &Node<Ipc>) -> Result<usize, RouteError> {
        let route = self.route;
        if self.subscriber.is_some() && self.reattach && self.last_message.elapsed() > SILENCE {
            self.subscriber = None;
        }
        if subscribe(&mut self.subscriber, &mut self.last_try, &self.open, node, route)? {
            self.last_message = Instant::now();
        }
        let Some((_, sub)) = &self.subscriber else { return Ok(0) };
        let mut n = 0;
        while let Some(sample) = sub.receive().map_err(|e| RouteError::Port { route, what: "receive", reason: e.to_string() })? {
            match self.publisher.put(bytes_of::<T>(sample.payload())).wait() {
                Ok(()) => self.stats.carried += 1,
                Err(_) => self.stats.put_errors += 1,
            }
            n += 1;
        }
        if n > 0 {
            self.last_message = Instant::now();
        }
        Ok(n)
    }

    fn stats(&self) -> Vec<(Route, RouteStats)> {
        vec![(self.route, self.stats)]
    }
}

/// Messages zenoh holds for an inbound route before dropping the oldest (10 s of trace batches).
pub const INBOUND_QUEUE: usize = 1024;

/// zenoh → local service.
pub struct Inbound<T: ZeroCopySend + Copy + Debug + 'static> {
    route: Route,
    open: OpenService<T>,
    publisher: Option<Publishing<T>>,
    subscriber: zenoh::pubsub::Subscriber<RingChannelHandler<Sample>>,
    stats: RouteStats,
}

impl<T: ZeroCopySend + Copy + Debug + 'static> Inbound<T> {
    pub fn new(session: &zenoh::Session, instance: &str, route: Route, open: OpenService<T>) -> Result<Self, RouteError> {
        let subscriber = session
            .declare_subscriber(key::<T>(instance, route))
            .with(RingChannel::new(INBOUND_QUEUE))
            .wait()
            .map_err(|e| RouteError::Zenoh { route, reason: e.to_string() })?;
        Ok(Self { route, open, publisher: None, subscriber, stats: RouteStats::default() })
    }
}

impl<T: ZeroCopySend + Copy + Debug + 'static> Pump for Inbound<T> {
    fn pump(&mut self, node: &Node<Ipc>) -> Result<usize, RouteError> {
        let route = self.route;
        let mut n = 0;
        while let Some(sample) = self.subscriber.try_recv().map_err(|e| RouteError::Zenoh { route, reason: e.to_string() })? {
            n += 1;
            if self.publisher.is_none() {
                self.prepare(node)?;
                if self.publisher.is_none() {
                    self.stats.no_service += 1;
                    continue;
                }
            }
            let Some((_, publisher)) = &self.publisher else { continue };
            let bytes = sample.payload().to_bytes();
            let mut loan = publisher.loan_uninit().map_err(|e| RouteError::Port { route, what: "loan", reason: e.to_string() })?;
            if fill(loan.payload_mut(), &bytes).is_err() {
                self.stats.wrong_size += 1;
                continue;
            }
            // SAFETY: `fill` wrote all of the payload's bytes, and every bit pattern is a valid bus
            // message (see `wire::fill`).
            let loan = unsafe { loan.assume_init() };
            loan.send().map_err(|e| RouteError::Port { route, what: "send", reason: e.to_string() })?;
            self.stats.carried += 1;
        }
        Ok(n)
    }

    fn stats(&self) -> Vec<(Route, RouteStats)> {
        vec![(self.route, self.stats)]
    }

    fn prepare(&mut self, node: &Node<Ipc>) -> Result<(), RouteError> {
        publish(&mut self.publisher, &self.open, node, self.route)
    }
}

/// Requests that wait in zenoh's queue before the oldest is dropped (the daemon answers a few
/// hundred per second at most).
pub const REQUEST_QUEUE: usize = 64;

/// Watching host: the local parameter-request service → zenoh, reads and changes on their own
/// keys ([`Route::ParamGet`], [`Route::ParamSet`]).
pub struct RequestsOut {
    open: OpenService<ParamRequest>,
    subscriber: Option<Subscribed<ParamRequest>>,
    get: zenoh::pubsub::Publisher<'static>,
    set: zenoh::pubsub::Publisher<'static>,
    last_try: Option<Instant>,
    stats: [RouteStats; 2],
}

impl RequestsOut {
    pub fn new(session: &zenoh::Session, instance: &str, open: OpenService<ParamRequest>) -> Result<Self, RouteError> {
        let publisher = |route: Route| {
            session
                .declare_publisher(key::<ParamRequest>(instance, route))
                .congestion_control(CongestionControl::Drop)
                .express(true)
                .wait()
                .map_err(|e| RouteError::Zenoh { route, reason: e.to_string() })
        };
        Ok(Self {
            open,
            subscriber: None,
            get: publisher(Route::ParamGet)?,
            set: publisher(Route::ParamSet)?,
            last_try: None,
            stats: Default::default(),
        })
    }
}

impl Pump for RequestsOut {
    fn pump(&mut self, node: &Node<Ipc>) -> Result<usize, RouteError> {
        let route = Route::ParamSet;
        subscribe(&mut self.subscriber, &mut self.last_try, &self.open, node, route)?;
        let Some((_, sub)) = &self.subscriber else { return Ok(0) };
        let mut n = 0;
        while let Some(sample) = sub.receive().map_err(|e| RouteError::Port { route, what: "receive", reason: e.to_string() })? {
            n += 1;
            let (publisher, stats) = match Route::of_request_op(sample.payload().op) {
                Some(Route::ParamGet) => (&self.get, &mut self.stats[0]),
                Some(_) => (&self.set, &mut self.stats[1]),
                None => {
                    self.stats[1].wrong_op += 1;
                    continue;
                }
            };
            match publisher.put(bytes_of::<ParamRequest>(sample.payload())).wait() {
                Ok(()) => stats.carried += 1,
                Err(_) => stats.put_errors += 1,
            }
        }
        Ok(n)
    }

    fn stats(&self) -> Vec<(Route, RouteStats)> {
        vec![(Route::ParamGet, self.stats[0]), (Route::ParamSet, self.stats[1])]
    }
}

/// Daemon's host: zenoh → the daemon's parameter-request service. A request is delivered only if
/// its op belongs on the key it came on, with `via` set here to `remote <zenoh id of the peer>`:
/// the transport's peer as zenoh identified it at the link's handshake (with mutual TLS, the
/// peer whose certificate the link checked), never what the request says about itself.
pub struct RequestsIn {
    session: zenoh::Session,
    open: OpenService<ParamRequest>,
    publisher: Option<Publishing<ParamRequest>>,
    get: zenoh::pubsub::Subscriber<RingChannelHandler<Sample>>,
    set: zenoh::pubsub::Subscriber<RingChannelHandler<Sample>>,
    stats: [RouteStats; 2],
}

impl RequestsIn {
    pub fn new(session: &zenoh::Session, instance: &str, open: OpenService<ParamRequest>) -> Result<Self, RouteError> {
        let subscriber = |route: Route| {
            session
                .declare_subscriber(key::<ParamRequest>(instance, route))
                .with(RingChannel::new(REQUEST_QUEUE))
                .wait()
                .map_err(|e| RouteError::Zenoh { route, reason: e.to_string() })
        };
        Ok(Self {
            session: session.clone(),
            open,
            publisher: None,
            get: subscriber(Route::ParamGet)?,
            set: subscriber(Route::ParamSet)?,
            stats: Default::default(),
        })
    }

    /// `remote <zid>` of the peer the requests come from (one of them, named all, if several
    /// are connected).
    fn via(&self) -> String {
        let peers: Vec<String> = self.session.info().peers_zid().wait().map(|z| z.to_string()).collect();
        match peers.as_slice() {
            [] => "remote (no zenoh peer connected any more)".into(),
            [one] => format!("remote {one}"),
            many => format!("remote one of {}", many.join(" ")),
        }
    }
}

/// Whether a request of `op` may arrive on `route`'s key.
pub fn belongs(route: Route, op: u32) -> bool {
    Route::of_request_op(op) == Some(route)
}

impl Pump for RequestsIn {
    fn pump(&mut self, node: &Node<Ipc>) -> Result<usize, RouteError> {
        let mut n = 0;
        for (i, route) in [(0, Route::ParamGet), (1, Route::ParamSet)] {
            loop {
                let subscriber = if i == 0 { &self.get } else { &self.set };
                let Some(sample) = subscriber.try_recv().map_err(|e| RouteError::Zenoh { route, reason: e.to_string() })? else { break };
                n += 1;
                if self.publisher.is_none() {
                    self.prepare(node)?;
                }
                let Some((_, publisher)) = &self.publisher else {
                    self.stats[i].no_service += 1;
                    continue;
                };
                let bytes = sample.payload().to_bytes();
                let mut loan = publisher.loan_uninit().map_err(|e| RouteError::Port { route, what: "loan", reason: e.to_string() })?;
                if fill(loan.payload_mut(), &bytes).is_err() {
                    self.stats[i].wrong_size += 1;
                    continue;
                }
                // SAFETY: `fill` wrote all of the payload's bytes, and every bit pattern is a valid
                // bus message (see `wire::fill`).
                let mut loan = unsafe { loan.assume_init() };
                if !belongs(route, loan.payload().op) {
                    self.stats[i].wrong_op += 1;
                    continue;
                }
                let via = self.via();
                let request = loan.payload_mut();
                request.via = [0; VIA_BYTES];
                request.via_len = put_text(&mut request.via, &via).0;
                loan.send().map_err(|e| RouteError::Port { route, what: "send", reason: e.to_string() })?;
                self.stats[i].carried += 1;
            }
        }
        Ok(n)
    }

    fn stats(&self) -> Vec<(Route, RouteStats)> {
        vec![(Route::ParamGet, self.stats[0]), (Route::ParamSet, self.stats[1])]
    }

    fn prepare(&mut self, node: &Node<Ipc>) -> Result<(), RouteError> {
        publish(&mut self.publisher, &self.open, node, Route::ParamSet)
    }
}
