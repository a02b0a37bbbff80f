//! Opening the I/O services with the one set of QoS every process must agree on (and the
//! controller's ports on them, one way for the daemon and io-check), and creating nodes with an
//! explicit iceoryx2 configuration (never a file found by accident).
//!
//! Ports of `ipc::Service` are neither Send nor Sync: create them on the thread that uses them.
//! This module never sends or receives.

use crate::messages::{Actuation, SensorSample};
use crate::names::ServiceNames;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};

/// The iceoryx2 service flavour used everywhere (inter-process, single-threaded ports).
pub type Ipc = ipc::Service;

/// Why a bus resource could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The iceoryx2 node could not be created (shared memory unavailable, permissions).
    #[error("cannot create the iceoryx2 node \"{node}\": {reason}")]
    Node { node: String, reason: String },
    /// A service could not be opened or created (typically another deployment with different
    /// settings or protocol version under the same instance name, or stale resources of another user).
    #[error("cannot open service {service}: {reason}")]
    Service { service: String, reason: String },
    /// A port could not be created.
    #[error("cannot create a port on {service}: {reason}")]
    Port { service: String, reason: String },
    /// A port failed while in use: a loan, send, receive, notification or wait.
    #[error("cannot {operation} on {service}: {reason}")]
    Transfer { service: String, operation: &'static str, reason: String },
    /// The only publisher slot is taken: another process already plays this role for the instance.
    #[error("another {role} is already running for instance \"{instance}\" ({service} accepts one publisher); stop it first")]
    AlreadyRunning { role: &'static str, instance: String, service: String },
}

/// Environment variable that moves iceoryx2's service and node files away from `/tmp/iceoryx2/`
/// (an absolute directory path). Every process of a deployment must see the same value.
pub const IPC_ROOT_ENV: &str = "GALFENOL_IPC_ROOT";

/// The built-in iceoryx2 configuration, with the root directory from [`IPC_ROOT_ENV`] if set.
pub fn iceoryx_config() -> Result<Config, BusError> {
    match std::env::var_os(IPC_ROOT_ENV) {
        None => Ok(Config::default()),
        Some(root) => {
            let text = root
                .to_str()
                .ok_or_else(|| BusError::Node { node: "(configuration)".into(), reason: format!("{IPC_ROOT_ENV}={root:?}: not UTF-8") })?;
            config_with_root(text).map_err(|e| match e {
                BusError::Node { node, reason } => BusError::Node { node, reason: format!("{IPC_ROOT_ENV}={reason}") },
                other => other,
            })
        }
    }
}

/// The built-in iceoryx2 configuration with its service and node files under `root` (an
/// absolute directory path), as [`IPC_ROOT_ENV`] sets it.
pub fn config_with_root(root: &str) -> Result<Config, BusError> {
    let bad = |why: &str| BusError::Node { node: "(configuration)".into(), reason: format!("{root:?}: {why}") };
    if !root.starts_with('/') {
        return Err(bad("must be an absolute directory path"));
    }
    let text = if root.ends_with('/') { root.to_owned() } else { format!("{root}/") };
    let path = iceoryx2::prelude::Path::new(text.as_bytes()).map_err(|e| bad(&format!("not a valid path ({e:?})")))?;
    let mut config = Config::default();
    config.global.set_root_path(&path);
    Ok(config)
}

/// Why iceoryx2's root directory may be unusable by this user (for error messages).
fn root_hint(config: &Config) -> String {
    use std::os::unix::fs::MetadataExt;
    let root = config.global.root_path().to_string();
    // SAFETY: geteuid has no preconditions.
    let euid = unsafe { libc::geteuid() };
    match std::fs::metadata(&root) {
        Ok(m) if euid != 0 && m.uid() != euid => format!(
            "; {root} belongs to uid {} and this process runs as uid {euid}: remove it (it holds only iceoryx2's bookkeeping), give it to this user, or set {IPC_ROOT_ENV} to a directory of this user's",
            m.uid()
        ),
        _ => String::new(),
    }
}

/// Create a node with the built-in iceoryx2 configuration and no iceoryx2 signal handling (the
/// processes handle SIGINT/SIGTERM themselves).
pub fn node(name: &str) -> Result<Node<Ipc>, BusError> {
    node_with(name, &iceoryx_config()?)
}

/// [`node`] with an explicit iceoryx2 configuration (two roots in one process: benchmarks of
/// what crosses between "hosts").
pub fn node_with(name: &str, config: &Config) -> Result<Node<Ipc>, BusError> {
    let err = |reason: String| BusError::Node { node: name.to_owned(), reason };
    let node_name = NodeName::new(name).map_err(|e| err(format!("{e:?}")))?;
    NodeBuilder::new()
        .name(&node_name)
        .config(config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| err(format!("{e}{}", root_hint(config))))
}

/// The I/O services of one instance.
pub struct IoServices {
    pub names: ServiceNames,
    pub actuation: publish_subscribe::PortFactory<Ipc, Actuation, ()>,
    pub sensor: publish_subscribe::PortFactory<Ipc, SensorSample, ()>,
    pub actuation_event: event::PortFactory<Ipc>,
    pub sensor_event: event::PortFactory<Ipc>,
}

/// Buffer of each subscriber: a reader that falls behind loses the oldest messages (never blocks
/// the writer), and sequence numbers reveal the loss. 128 periods (12.8 ms at 10 kHz) cover the
/// actuation timeout (10 ms): an I/O process that stalls for less than that still reads every
/// actuation, with its publish time, and integrates the true command history.
pub const IO_BUFFER: usize = 128;

impl IoServices {
    /// Open (or create) the I/O services of `names` on `node`.
    pub fn open(node: &Node<Ipc>, names: &ServiceNames) -> Result<Self, BusError> {
        fn pubsub<T: std::fmt::Debug + ZeroCopySend>(
            node: &Node<Ipc>,
            name: &ServiceName,
        ) -> Result<publish_subscribe::PortFactory<Ipc, T, ()>, BusError> {
            node.service_builder(name)
                .publish_subscribe::<T>()
                .max_publishers(1)
                .max_subscribers(8)
                .subscriber_max_buffer_size(IO_BUFFER)
                .history_size(0)
                .enable_safe_overflow(true)
                .open_or_create()
                .map_err(|e| BusError::Service { service: name.to_string(), reason: format!("{e}") })
        }
        fn events(node: &Node<Ipc>, name: &ServiceName) -> Result<event::PortFactory<Ipc>, BusError> {
            node.service_builder(name)
                .event()
                .max_notifiers(4)
                .max_listeners(4)
                .open_or_create()
                .map_err(|e| BusError::Service { service: name.to_string(), reason: format!("{e}") })
        }
        Ok(Self {
            actuation: pubsub(node, &names.actuation())?,
            sensor: pubsub(node, &names.sensor())?,
            actuation_event: events(node, &names.actuation_event())?,
            sensor_event: events(node, &names.sensor_event())?,
            names: names.clone(),
        })
    }

    /// Map a publisher-creation error, recognising "the single publisher slot is taken".
    pub fn publisher_error(&self, role: &'static str, service: &ServiceName, e: PublisherCreateError) -> BusError {
        match e {
            PublisherCreateError::ExceedsMaxSupportedPublishers => {
                BusError::AlreadyRunning { role, instance: self.names.instance().to_owned(), service: service.to_string() }
            }
            other => BusError::Port { service: service.to_string(), reason: format!("{other}") },
        }
    }
}

/// Loans the controller's actuation publisher may hold at once.
pub const CONTROLLER_MAX_LOANS: usize = 2;

/// The controller's ports on the I/O services of one instance (it publishes actuation, notifies
/// the actuation event, subscribes to samples), opened the one way both controllers open them:
/// the daemon (`daemon/src/io.rs`) and io-check, which plays its part. Its actuation publisher
/// takes the services' only publisher slot: a second controller on the instance is refused with
/// [`BusError::AlreadyRunning`] naming `role`.
///
/// Create them on the thread that uses them (ports are not Send).
pub struct ControllerPorts {
    pub publisher: Publisher<Ipc, Actuation, ()>,
    pub subscriber: Subscriber<Ipc, SensorSample, ()>,
    pub notifier: Notifier<Ipc>,
}

impl ControllerPorts {
    /// Open the services of `names` on `node` and create the ports; `role` names the controller
    /// in the error when another one holds the instance (e.g. "daemon (galfenold)").
    pub fn open(node: &Node<Ipc>, names: &ServiceNames, role: &'static str) -> Result<Self, BusError> {
        Self::create(&IoServices::open(node, names)?, role)
    }

    /// [`Self::open`], and a listener on the sample event (to sleep until a sample is published).
    pub fn open_listening(node: &Node<Ipc>, names: &ServiceNames, role: &'static str) -> Result<(Self, Listener<Ipc>), BusError> {
        let io = IoServices::open(node, names)?;
        let ports = Self::create(&io, role)?;
        let listener = io.sensor_event.listener_builder().create().map_err(|e| port_error(&names.sensor_event(), e))?;
        Ok((ports, listener))
    }

    fn create(io: &IoServices, role: &'static str) -> Result<Self, BusError> {
        let names = &io.names;
        let publisher = io
            .actuation
            .publisher_builder()
            .max_loaned_samples(CONTROLLER_MAX_LOANS)
            .create()
            .map_err(|e| io.publisher_error(role, &names.actuation(), e))?;
        let subscriber = io.sensor.subscriber_builder().create().map_err(|e| port_error(&names.sensor(), e))?;
        let notifier = io.actuation_event.notifier_builder().create().map_err(|e| port_error(&names.actuation_event(), e))?;
        Ok(Self { publisher, subscriber, notifier })
    }
}

/// A port-creation error with its service.
pub fn port_error(service: &ServiceName, e: impl std::fmt::Display) -> BusError {
    BusError::Port { service: service.to_string(), reason: e.to_string() }
}

/// An error of a port in use (`operation`: "loan a sample", "send", "receive", "notify", "wait")
/// with its service.
pub fn transfer_error(service: &ServiceName, operation: &'static str, e: impl std::fmt::Display) -> BusError {
    BusError::Transfer { service: service.to_string(), operation, reason: e.to_string() }
}

/// Sleep until `listener`'s event fires or `timeout_ns` passes (or a signal arrives), then
/// consume the event.
///
/// The listener's own `timed_wait` is a socket receive timeout, which the kernel rounds up to
/// whole jiffies (milliseconds): far too coarse for a tick. Its file descriptor is polled
/// instead, with a timeout in ns (an hrtimer).
pub fn wait_event(listener: &Listener<Ipc>, service: &ServiceName, timeout_ns: u64) -> Result<(), BusError> {
    use rustix::event::{PollFd, PollFlags, Timespec};
    use std::os::fd::BorrowedFd;
    // SAFETY: the descriptor belongs to the listener, which outlives this borrow (the listener
    // is borrowed for the whole call).
    let fd = unsafe { BorrowedFd::borrow_raw(listener.file_descriptor().native_handle()) };
    let timeout = Timespec { tv_sec: (timeout_ns / 1_000_000_000) as i64, tv_nsec: (timeout_ns % 1_000_000_000) as _ };
    match rustix::event::poll(&mut [PollFd::new(&fd, PollFlags::IN)], Some(&timeout)) {
        Ok(_) | Err(rustix::io::Errno::INTR) => {}
        Err(e) => return Err(transfer_error(service, "wait", e)),
    }
    // Consume after a timeout too: a notifier skips the wake-up while the listener's state says
    // "notified", so that state must never outlive a wait.
    listener.try_wait(|_| {}).map(|_| ()).map_err(|e| transfer_error(service, "wait", e))
}

/// Buffer of a trace subscriber, in batches: how long a client may stop reading without a gap
/// (1 s at 10 kHz). The trace service's shared memory is about
/// `MAX_CLIENTS × TRACE_BUFFER × size_of::<TraceBatch>()` (7 MB), locked in the daemon.
pub const TRACE_BUFFER: usize = 100;
/// Buffer of a status subscriber, in snapshots (1.6 s at 10 Hz).
pub const STATUS_BUFFER: usize = 16;
/// Most telemetry clients at once.
pub const MAX_CLIENTS: usize = 8;

/// The telemetry services of one instance.
pub struct TelemetryServices {
    pub trace: publish_subscribe::PortFactory<Ipc, crate::telemetry::TraceBatch, ()>,
    pub status: publish_subscribe::PortFactory<Ipc, crate::telemetry::StatusSnapshot, ()>,
}

impl TelemetryServices {
    /// The daemon's side: open or create.
    pub fn open_or_create(node: &Node<Ipc>, names: &ServiceNames) -> Result<Self, BusError> {
        let err = |name: &ServiceName, e: &dyn std::fmt::Display| BusError::Service { service: name.to_string(), reason: e.to_string() };
        Ok(Self {
            trace: node
                .service_builder(&names.trace())
                .publish_subscribe::<crate::telemetry::TraceBatch>()
                .max_publishers(1)
                .max_subscribers(MAX_CLIENTS)
                .subscriber_max_buffer_size(TRACE_BUFFER)
                .history_size(0)
                .enable_safe_overflow(true)
                .open_or_create()
                .map_err(|e| err(&names.trace(), &e))?,
            status: node
                .service_builder(&names.status())
                .publish_subscribe::<crate::telemetry::StatusSnapshot>()
                .max_publishers(1)
                .max_subscribers(MAX_CLIENTS)
                .subscriber_max_buffer_size(STATUS_BUFFER)
                .history_size(1)
                .enable_safe_overflow(true)
                .open_or_create()
                .map_err(|e| err(&names.status(), &e))?,
        })
    }

    /// A client's side: open only. `Ok(None)` when no daemon has created them (none is running).
    pub fn open_existing(node: &Node<Ipc>, names: &ServiceNames) -> Result<Option<Self>, BusError> {
        use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
        let trace = match node.service_builder(&names.trace()).publish_subscribe::<crate::telemetry::TraceBatch>().open() {
            Ok(t) => t,
            Err(PublishSubscribeOpenError::DoesNotExist) => return Ok(None),
            Err(e) => return Err(BusError::Service { service: names.trace().to_string(), reason: e.to_string() }),
        };
        let status = match node.service_builder(&names.status()).publish_subscribe::<crate::telemetry::StatusSnapshot>().open() {
            Ok(s) => s,
            Err(PublishSubscribeOpenError::DoesNotExist) => return Ok(None),
            Err(e) => return Err(BusError::Service { service: names.status().to_string(), reason: e.to_string() }),
        };
        Ok(Some(Self { trace, status }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn controller_ports_carry_both_ways_and_a_second_controller_is_refused_by_its_role() {
        let names = ServiceNames::new(&format!("bus-controller-ports-{}", std::process::id())).unwrap();
        let node = node("bus-controller-ports-test").unwrap();
        let (controller, listener) = ControllerPorts::open_listening(&node, &names, "daemon (first)").unwrap();
        match ControllerPorts::open(&node, &names, "daemon (second)") {
            Err(BusError::AlreadyRunning { role, instance, service }) => {
                assert_eq!((role, instance.as_str(), service), ("daemon (second)", names.instance(), names.actuation().to_string()));
            }
            Err(other) => panic!("a second controller: {other}"),
            Ok(_) => panic!("a second controller got the only actuation publisher"),
        }

        // The I/O side's ports on the same services.
        let io = IoServices::open(&node, &names).unwrap();
        let actuations = io.actuation.subscriber_builder().create().unwrap();
        let samples = io.sensor.publisher_builder().create().unwrap();
        let sample_event = io.sensor_event.notifier_builder().create().unwrap();
        let actuation_event = io.actuation_event.listener_builder().create().unwrap();

        let sent = Actuation::new(7, 3, 1_000, 0.25, 0);
        controller.publisher.loan_uninit().unwrap().write_payload(sent).send().unwrap();
        controller.notifier.notify().unwrap();
        assert_eq!(actuations.receive().unwrap().map(|a| *a), Some(sent));
        let mut woken = 0;
        actuation_event.try_wait(|_| woken += 1).unwrap();
        assert!(woken > 0, "the actuation event reached the I/O side");

        let sample = SensorSample::new(7, 4, 2_000, 1e-6);
        samples.loan_uninit().unwrap().write_payload(sample).send().unwrap();
        sample_event.notify().unwrap();
        // The listener wakes well before the 5 s timeout.
        let start = std::time::Instant::now();
        wait_event(&listener, &names.sensor_event(), 5_000_000_000).unwrap();
        assert!(start.elapsed() < std::time::Duration::from_secs(1), "{:?}", start.elapsed());
        // (Its NaN fields make a whole-struct comparison fail.)
        let got = controller.subscriber.receive().unwrap().map(|s| (s.run_id, s.sequence, s.sample_time_ns, s.displacement_m));
        assert_eq!(got, Some((7, 4, 2_000, 1e-6)));
    }
}
