//! The stack's telemetry for viewers outside it: the channels and their JSON schemas
//! ([`channels`]), MCAP recordings ([`mcap_file`]), a Foxglove WebSocket live view
//! ([`live_view`]) with its admission rules ([`access`]) and token file ([`token_file`]), and the
//! live parameters as Foxglove parameters ([`parameters`]). The live view and the parameters
//! need the `live-view` feature (the Foxglove server, tokio, rustls).
//!
//! Nothing here runs in the daemon: these are clients' parts, fed by a telemetry subscriber.

pub mod access;
pub mod channels;
#[cfg(feature = "live-view")]
pub mod live_view;
pub mod mcap_file;
#[cfg(feature = "live-view")]
pub mod parameters;
pub mod token_file;
