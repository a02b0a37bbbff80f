//! Operator requests, client → daemon (today: clear a held fault). Layouts only.
//!
//! The daemon's non-real-time side reads them; the loop only sees an atomic count.

use iceoryx2::prelude::*;

/// Values of [`ControlRequest::kind`].
pub struct ControlKind;

impl ControlKind {
    /// Acknowledge a fault held by `daemon.on_recovery = "hold"`: resume once the I/O is healthy.
    pub const CLEAR_FAULT: u32 = 1;
}

/// Client → daemon: an operator request. Anyone who can open the instance's shared memory (its
/// owner: the segments are owner-only) can send one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("galfenol::bus::ControlRequest::v1")]
pub struct ControlRequest {
    pub protocol_version: u32,
    /// [`ControlKind`].
    pub kind: u32,
    /// Unix time of the request, ms (for the daemon's log).
    pub issued_unix_ms: u64,
}
