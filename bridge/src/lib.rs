//! `galfenol bridge`: an instance's services carried between hosts over zenoh, each service one
//! way, only the services named here. The exporting side runs on the daemon's host and is a
//! client there like `galfenol monitor`; the importing side runs on a watching host and creates
//! the instance's telemetry services there, with the daemon's own settings, so `galfenol monitor`
//! and `galfenol record` work there unchanged.
//!
//! Read-only by default: trace batches and status snapshots go out; operator requests (clear a
//! held fault, live tuning) come in only when both sides are started with
//! `--allow-operator-requests`. The I/O services (actuation, sensor) are never carried. Nothing
//! here makes the daemon wait: it publishes with safe overflow, and a slow link or a stopped
//! remote loses messages (visible as gaps in the sequence numbers), never the loop's time.

pub mod link;
pub mod routes;
pub mod wire;

mod bridge;
pub use bridge::{Bridge, BridgeError, Side, Stats};
