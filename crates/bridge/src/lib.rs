//! `galfenol bridge`: an instance's services carried between hosts over zenoh, each service one
//! way, only the services named here. The exporting side runs on the daemon's host and is a
//! client there like `galfenol monitor`; the importing side runs on a watching host and creates
//! the instance's telemetry services there, with the daemon's own settings, so `galfenol monitor`
//! and `galfenol record` work there unchanged.
//!
//! Read-only by default: trace batches and status snapshots go out; operator requests (parameter
//! reads, sets and clear-fault, all on the parameter service) come in only when both sides are
//! started with `--allow-operator-requests`, and only over a link that is loopback-only or mutual
//! TLS with zenoh's access control ([`link::operator_requests_allowed`]). Reads and changes cross
//! on separate keys; each request is attributed on arrival to the zenoh peer it came from. The
//! I/O services (actuation, sensor) and the control service are never carried. Nothing
//! here makes the daemon wait: it publishes with safe overflow, and a slow link or a stopped
//! remote loses messages (visible as gaps in the sequence numbers), never the loop's time.

pub mod link;
pub mod routes;
pub mod wire;

mod bridge;
pub use bridge::{Bridge, BridgeError, Side, Stats};
