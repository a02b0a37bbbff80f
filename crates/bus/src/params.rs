//! Live tuning on the bus (DESIGN §11): a parameter request (client → daemon) and its reply
//! (daemon → the client that asked, by request id and pid). Layouts and their services only.
//!
//! The text is the request's parameter set (`KEY=VALUE` lines, or a `[controller]`/`[model]`
//! TOML file) or the reply's message, UTF-8, `len` bytes used. The daemon's non-real-time side
//! answers; the loop never sees a request.

use crate::names::ServiceNames;
use crate::ports::{BusError, Ipc};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe;

/// Bytes of a request's or reply's text.
pub const PARAM_TEXT_BYTES: usize = 16 * 1024;

/// Values of [`ParamRequest::op`].
pub struct ParamOp;

impl ParamOp {
    /// The live parameter set, its generation and history.
    pub const GET: u32 = 1;
    /// `KEY=VALUE` lines, all or none.
    pub const SET: u32 = 2;
    /// A parameter-set file's text; its path in the first line, `# file: PATH`.
    pub const APPLY: u32 = 3;
    /// Acknowledge a fault held by `daemon.on_recovery = "hold"`. The loop alone decides: it is
    /// accepted only while the loop awaits a clear and its I/O is healthy, and refused with the
    /// reason otherwise (never remembered for later). No text.
    pub const CLEAR_FAULT: u32 = 4;
}

/// Values of [`ParamReply::status`].
pub struct ParamStatus;

impl ParamStatus {
    /// Done: applied at `applied_at_tick` of the run in progress (or shown, for GET).
    pub const APPLIED: u32 = 0;
    /// Refused: the text says which key and why.
    pub const REFUSED: u32 = 1;
    /// Accepted with no run in progress (or the run ended first): the next runs use it.
    pub const FOR_NEXT_RUN: u32 = 2;
    /// Applied (or kept for the next runs), but the parameter file could not be written: the set
    /// will not survive a restart. The text says why.
    pub const APPLIED_NOT_PERSISTED: u32 = 3;
}

/// Bytes of a request's `via` field.
pub const VIA_BYTES: usize = 128;

/// No tick: "as soon as possible" (request) or "not applied to a run" (reply).
pub const NO_TICK: u64 = u64::MAX;

/// Client → daemon.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("galfenol::bus::ParamRequest::v2")]
pub struct ParamRequest {
    pub protocol_version: u32,
    /// [`ParamOp`].
    pub op: u32,
    /// Chosen by the client; echoed in the reply.
    pub request_id: u64,
    /// The client's pid, as it says: replies are addressed by it. The daemon never attributes a
    /// change to it (it asks the kernel who published the request).
    pub client_pid: u32,
    /// The client's uid, as it says (kept for the layout; the daemon does not trust it).
    pub client_uid: u32,
    /// Fade of the switch in ms (NaN: the daemon's default).
    pub fade_ms: f64,
    /// Take effect at this tick (release index) of the run in progress ([`NO_TICK`]: at once).
    pub at_tick: u64,
    pub len: u32,
    /// Bytes used in `via`.
    pub via_len: u32,
    /// On whose behalf a forwarding process of the deployment asks (UTF-8): `foxglove
    /// 192.0.2.7:51234` (the WebSocket peer), `remote <zenoh id>` (the bridge); empty for a local
    /// client asking for itself. The daemon logs it beside the publisher it identified.
    pub via: [u8; VIA_BYTES],
    pub text: [u8; PARAM_TEXT_BYTES],
}

impl ParamRequest {
    /// Request `request_id` of this process (`op`, with `text` and `via` cut to their fields), at
    /// once and with the daemon's default fade: the one place a client builds a request. Boxed:
    /// the text field is 16 KiB.
    pub fn boxed(op: u32, request_id: u64, text: &str, via: &str) -> Box<Self> {
        let mut r = Box::new(Self {
            protocol_version: crate::PROTOCOL_VERSION,
            op,
            request_id,
            client_pid: std::process::id(),
            client_uid: 0,
            fade_ms: f64::NAN,
            at_tick: NO_TICK,
            len: 0,
            via_len: 0,
            via: [0; VIA_BYTES],
            text: [0; PARAM_TEXT_BYTES],
        });
        r.len = put_text(&mut r.text, text).0;
        r.via_len = put_text(&mut r.via, via).0;
        r
    }
}

/// Daemon → clients (each keeps the replies to its own requests).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("galfenol::bus::ParamReply::v1")]
pub struct ParamReply {
    pub protocol_version: u32,
    /// [`ParamStatus`].
    pub status: u32,
    pub request_id: u64,
    pub client_pid: u32,
    /// The message did not fit and was cut.
    pub truncated: u32,
    /// The parameter generation in effect after the request.
    pub generation: u64,
    /// The tick the change took effect at ([`NO_TICK`]: none).
    pub applied_at_tick: u64,
    pub len: u32,
    pub _reserved: u32,
    pub text: [u8; PARAM_TEXT_BYTES],
}

/// Put `text` into a fixed text field; returns (bytes used, whether it was cut). A cut never
/// splits a UTF-8 character.
pub fn put_text<const N: usize>(field: &mut [u8; N], text: &str) -> (u32, bool) {
    let mut n = text.len().min(N);
    while !text.is_char_boundary(n) {
        n -= 1;
    }
    field[..n].copy_from_slice(&text.as_bytes()[..n]);
    (n as u32, n < text.len())
}

/// The text of a field, checked: `len` within the field and valid UTF-8, else why not.
pub fn get_text<const N: usize>(field: &[u8; N], len: u32) -> Result<&str, String> {
    let bytes = field.get(..len as usize).ok_or_else(|| format!("length {len} is beyond the {N}-byte field"))?;
    std::str::from_utf8(bytes).map_err(|e| format!("not UTF-8 at byte {}", e.valid_up_to()))
}

/// Most clients that may tune at once.
pub const MAX_TUNING_CLIENTS: usize = 4;

/// The request and reply services.
pub type ParamServices = (publish_subscribe::PortFactory<Ipc, ParamRequest, ()>, publish_subscribe::PortFactory<Ipc, ParamReply, ()>);

/// The two services of live tuning (either side opens or creates them).
pub fn param_services(node: &Node<Ipc>, names: &ServiceNames) -> Result<ParamServices, BusError> {
    let err = |name: &ServiceName, e: &dyn std::fmt::Display| BusError::Service { service: name.to_string(), reason: e.to_string() };
    let request = node
        .service_builder(&names.params_request())
        .publish_subscribe::<ParamRequest>()
        .max_publishers(MAX_TUNING_CLIENTS)
        .max_subscribers(2)
        .subscriber_max_buffer_size(16)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| err(&names.params_request(), &e))?;
    let reply = node
        .service_builder(&names.params_reply())
        .publish_subscribe::<ParamReply>()
        .max_publishers(1)
        .max_subscribers(MAX_TUNING_CLIENTS + 1)
        .subscriber_max_buffer_size(16)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| err(&names.params_reply(), &e))?;
    Ok((request, reply))
}

/// A client's side: open only. `Ok(None)` when no daemon created them (none is running).
pub fn param_services_existing(node: &Node<Ipc>, names: &ServiceNames) -> Result<Option<ParamServices>, BusError> {
    use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
    let err = |name: ServiceName, e: &dyn std::fmt::Display| BusError::Service { service: name.to_string(), reason: e.to_string() };
    let request = match node.service_builder(&names.params_request()).publish_subscribe::<ParamRequest>().open() {
        Ok(f) => f,
        Err(PublishSubscribeOpenError::DoesNotExist) => return Ok(None),
        Err(e) => return Err(err(names.params_request(), &e)),
    };
    let reply = match node.service_builder(&names.params_reply()).publish_subscribe::<ParamReply>().open() {
        Ok(f) => f,
        Err(PublishSubscribeOpenError::DoesNotExist) => return Ok(None),
        Err(e) => return Err(err(names.params_reply(), &e)),
    };
    Ok(Some((request, reply)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn texts_are_bounded_and_checked() {
        let mut field = [0u8; PARAM_TEXT_BYTES];
        assert_eq!(put_text(&mut field, "a=1"), (3, false));
        assert_eq!(get_text(&field, 3).unwrap(), "a=1");
        let long = "é".repeat(PARAM_TEXT_BYTES);
        let (n, cut) = put_text(&mut field, &long);
        assert!(cut && get_text(&field, n).is_ok(), "a cut keeps whole characters");
        assert!(get_text(&field, PARAM_TEXT_BYTES as u32 + 1).unwrap_err().contains("beyond"));
        field[0] = 0xff;
        assert!(get_text(&field, 1).unwrap_err().contains("not UTF-8"));
    }
}
