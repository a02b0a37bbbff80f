//! A bridge of one instance: its routes for one side of the link, and the loop's step.

use crate::link::{LinkConfig, LinkError, operator_requests_allowed};
use crate::routes::{Inbound, OpenService, Outbound, Pump, RequestsIn, RequestsOut, RouteError, RouteStats};
use crate::wire::Route;
use galfenol_bus::ServiceNames;
use galfenol_bus::params::{ParamReply, ParamRequest, param_services, param_services_existing};
use galfenol_bus::ports::{BusError, Ipc, TelemetryServices};
use galfenol_bus::telemetry::{StatusSnapshot, TraceBatch};
use iceoryx2::prelude::Node;

/// Which end of the link this is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// On the daemon's host: its telemetry goes out, requests (opt-in) come in.
    Export,
    /// On a watching host: the telemetry comes in and is served there; requests (opt-in) go out.
    Import,
}

/// Why a bridge could not start or stopped.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    #[error(transparent)]
    Link(#[from] LinkError),
    #[error(transparent)]
    Route(#[from] RouteError),
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("--instance: {0}")]
    Instance(String),
    /// Operator requests asked for on a link that is neither loopback-only nor mutual TLS with
    /// access control.
    #[error("--allow-operator-requests: refused: {0} (docs/remote.md, \"Operator requests across hosts\")")]
    OperatorRequests(String),
}

/// Counters of every route, in the order they were set up.
pub type Stats = Vec<(Route, RouteStats)>;

/// One side of a bridge.
pub struct Bridge {
    node: Node<Ipc>,
    session: zenoh::Session,
    pumps: Vec<Box<dyn Pump>>,
}

fn boxed<T: iceoryx2::prelude::ZeroCopySend + std::fmt::Debug + 'static>(
    f: impl Fn(&Node<Ipc>) -> Result<Option<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, ()>>, BusError> + 'static,
) -> OpenService<T> {
    Box::new(f)
}

impl Bridge {
    /// Set up `side` of the bridge of `instance` on `node` over `link`; with `operator_requests`,
    /// also the opt-in routes, and only on a link [`operator_requests_allowed`] accepts.
    pub fn new(side: Side, instance: &str, link: &LinkConfig, operator_requests: bool, node: Node<Ipc>) -> Result<Self, BridgeError> {
        let names = ServiceNames::new(instance).map_err(|e| BridgeError::Instance(e.to_string()))?;
        if operator_requests {
            operator_requests_allowed(&link.zenoh_config()?).map_err(BridgeError::OperatorRequests)?;
        }
        let session = link.open()?;
        let mut pumps: Vec<Box<dyn Pump>> = Vec::new();
        let n = names.clone();
        let trace: OpenService<TraceBatch> = match side {
            Side::Export => boxed(move |node| Ok(TelemetryServices::open_existing(node, &n)?.map(|s| s.trace))),
            Side::Import => boxed(move |node| Ok(Some(TelemetryServices::open_or_create(node, &n)?.trace))),
        };
        let n = names.clone();
        let status: OpenService<StatusSnapshot> = match side {
            Side::Export => boxed(move |node| Ok(TelemetryServices::open_existing(node, &n)?.map(|s| s.status))),
            Side::Import => boxed(move |node| Ok(Some(TelemetryServices::open_or_create(node, &n)?.status))),
        };
        match side {
            Side::Export => {
                pumps.push(Box::new(Outbound::new(&session, instance, Route::Trace, trace, true)?));
                pumps.push(Box::new(Outbound::new(&session, instance, Route::Status, status, true)?));
            }
            Side::Import => {
                pumps.push(Box::new(Inbound::new(&session, instance, Route::Trace, trace)?));
                pumps.push(Box::new(Inbound::new(&session, instance, Route::Status, status)?));
            }
        }
        if operator_requests {
            let n = names.clone();
            let request: OpenService<ParamRequest> = match side {
                Side::Export => boxed(move |node| Ok(param_services_existing(node, &n)?.map(|s| s.0))),
                Side::Import => boxed(move |node| Ok(Some(param_services(node, &n)?.0))),
            };
            let n = names.clone();
            let reply: OpenService<ParamReply> = match side {
                Side::Export => boxed(move |node| Ok(param_services_existing(node, &n)?.map(|s| s.1))),
                Side::Import => boxed(move |node| Ok(Some(param_services(node, &n)?.1))),
            };
            match side {
                Side::Export => {
                    pumps.push(Box::new(RequestsIn::new(&session, instance, request)?));
                    pumps.push(Box::new(Outbound::new(&session, instance, Route::ParamReply, reply, true)?));
                }
                Side::Import => {
                    // The request service exists on this side from the start, so a client here
                    // finds it (its requests wait in the bridge's subscriber).
                    pumps.push(Box::new(RequestsOut::new(&session, instance, request)?));
                    pumps.push(Box::new(Inbound::new(&session, instance, Route::ParamReply, reply)?));
                }
            }
        }
        if side == Side::Import {
            // The watching host serves its clients from the start (they attach before the first
            // message, so a recording there has the run's first tick); the same for requests.
            for p in &mut pumps {
                p.prepare(&node)?;
            }
        }
        Ok(Self { node, session, pumps })
    }

    /// Carry everything queued on every route; returns how many messages moved.
    pub fn step(&mut self) -> Result<usize, BridgeError> {
        let mut n = 0;
        for p in &mut self.pumps {
            n += p.pump(&self.node)?;
        }
        Ok(n)
    }

    /// Step until `stop` is set, resting 500 µs whenever nothing moved; `report` gets the
    /// counters every `every`.
    pub fn serve(
        &mut self,
        stop: &std::sync::atomic::AtomicBool,
        every: Option<std::time::Duration>,
        mut report: impl FnMut(&Stats),
    ) -> Result<(), BridgeError> {
        let mut last = std::time::Instant::now();
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            if self.step()? == 0 {
                std::thread::sleep(std::time::Duration::from_micros(500));
            }
            if let Some(every) = every
                && last.elapsed() >= every
            {
                report(&self.stats());
                last = std::time::Instant::now();
            }
        }
        Ok(())
    }

    /// What each route carried and refused.
    pub fn stats(&self) -> Stats {
        self.pumps.iter().flat_map(|p| p.stats()).collect()
    }

    /// This side's zenoh id (the other side's bridge stamps requests from here with it).
    pub fn zenoh_id(&self) -> String {
        self.session.zid().to_string()
    }
}
