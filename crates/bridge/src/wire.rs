//! What crosses the link: which services (routes), in which direction, under which zenoh key, and
//! a message's bytes. The key names the instance, the service, the payload's iceoryx2 type name
//! and its size, so two builds with different layouts never exchange a message.
//!
//! Pure: it never opens a port or a session.

use iceoryx2::prelude::ZeroCopySend;

/// The services a bridge can carry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Route {
    /// Daemon → watchers: trace batches.
    Trace,
    /// Daemon → watchers: status snapshots.
    Status,
    /// Watchers → daemon: parameter requests that only read (`ParamOp::GET`). Opt-in.
    ParamGet,
    /// Watchers → daemon: parameter requests that change something (`SET`, `APPLY`,
    /// `CLEAR_FAULT`). Opt-in. On its own key, so zenoh's access control can allow reads and
    /// deny these.
    ParamSet,
    /// Daemon → watchers: parameter replies. Opt-in.
    ParamReply,
}

impl Route {
    /// Carried without any opt-in.
    pub const TELEMETRY: [Route; 2] = [Route::Trace, Route::Status];
    /// Carried only with `--allow-operator-requests` on both sides.
    pub const OPERATOR: [Route; 3] = [Route::ParamGet, Route::ParamSet, Route::ParamReply];

    /// The local service's name under the instance (as [`galfenol_bus::ServiceNames`] builds it).
    pub fn service(self) -> &'static str {
        match self {
            Self::Trace => "telemetry/trace",
            Self::Status => "telemetry/status",
            Self::ParamGet | Self::ParamSet => "params/request",
            Self::ParamReply => "params/reply",
        }
    }

    /// The route's part of its zenoh key (what an access-control rule names).
    pub fn key_part(self) -> &'static str {
        match self {
            Self::ParamGet => "params/get",
            Self::ParamSet => "params/set",
            other => other.service(),
        }
    }

    /// From the daemon's host to the watching host.
    pub fn outward(self) -> bool {
        matches!(self, Self::Trace | Self::Status | Self::ParamReply)
    }

    /// The request route of a parameter request's op; `None`: an op the bridge does not carry.
    pub fn of_request_op(op: u32) -> Option<Route> {
        use galfenol_bus::params::ParamOp;
        match op {
            ParamOp::GET => Some(Self::ParamGet),
            ParamOp::SET | ParamOp::APPLY | ParamOp::CLEAR_FAULT => Some(Self::ParamSet),
            _ => None,
        }
    }
}

/// The zenoh key of `route` of `instance` for payload type `T`:
/// `galfenol/<instance>/<route's key part>/<type name>/<size>`.
pub fn key<T: ZeroCopySend>(instance: &str, route: Route) -> String {
    // SAFETY: `type_name` has no preconditions; it is `unsafe` in iceoryx2's trait only so that
    // implementing it is a promise about the layout.
    let type_name = unsafe { <T as ZeroCopySend>::type_name() }.replace("::", ".");
    format!("galfenol/{instance}/{}/{type_name}/{}", route.key_part(), size_of::<T>())
}

/// The bytes of a message as they cross the link.
pub fn bytes_of<T: ZeroCopySend + Copy>(message: &T) -> &[u8] {
    // SAFETY: the bus's message types are `repr(C)` plain old data (integers, floats, byte
    // arrays) without padding (their sizes are checked in galfenol-bus); any `T` is readable as
    // its `size_of::<T>()` bytes.
    unsafe { std::slice::from_raw_parts((message as *const T).cast::<u8>(), size_of::<T>()) }
}

/// Why received bytes were not delivered.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{got} bytes where a {want}-byte message was expected")]
pub struct WrongSize {
    pub got: usize,
    pub want: usize,
}

/// Copy received `bytes` into `slot` (a loaned sample), checking the size. Every bit pattern is a
/// valid bus message (integers, floats and byte arrays); the receiving client checks the
/// contents (protocol version, counts) as it does for local messages.
pub fn fill<T: ZeroCopySend + Copy>(slot: &mut std::mem::MaybeUninit<T>, bytes: &[u8]) -> Result<(), WrongSize> {
    if bytes.len() != size_of::<T>() {
        return Err(WrongSize { got: bytes.len(), want: size_of::<T>() });
    }
    // SAFETY: `slot` has room for exactly `size_of::<T>()` bytes, the source has that many, and
    // they do not overlap (one is ours, the other zenoh's buffer).
    unsafe { std::ptr::copy_nonoverlapping(bytes.as_ptr(), slot.as_mut_ptr().cast::<u8>(), bytes.len()) };
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use galfenol_bus::telemetry::{StatusSnapshot, TraceBatch};

    #[test]
    fn keys_name_the_instance_service_type_and_size() {
        let k = key::<TraceBatch>("lab-1", Route::Trace);
        assert_eq!(k, format!("galfenol/lab-1/telemetry/trace/galfenol.bus.TraceBatch.v3/{}", size_of::<TraceBatch>()));
        assert!(zenoh::key_expr::KeyExpr::try_from(k).is_ok(), "a valid zenoh key");
        assert_ne!(key::<StatusSnapshot>("a", Route::Status), key::<StatusSnapshot>("b", Route::Status));
    }

    #[test]
    fn the_io_services_are_not_routes() {
        for r in Route::TELEMETRY.into_iter().chain(Route::OPERATOR) {
            assert!(!r.service().starts_with("io/") && !r.service().starts_with("control/"), "{r:?}");
        }
        assert!(Route::TELEMETRY.iter().all(|r| r.outward()));
        assert!(!Route::ParamGet.outward() && !Route::ParamSet.outward() && Route::ParamReply.outward());
    }

    #[test]
    fn reads_and_changes_travel_on_their_own_keys() {
        use galfenol_bus::params::{ParamOp, ParamRequest};
        let (get, set) = (key::<ParamRequest>("lab", Route::ParamGet), key::<ParamRequest>("lab", Route::ParamSet));
        assert!(get.starts_with("galfenol/lab/params/get/") && set.starts_with("galfenol/lab/params/set/"), "{get} {set}");
        assert_eq!(Route::of_request_op(ParamOp::GET), Some(Route::ParamGet));
        for op in [ParamOp::SET, ParamOp::APPLY, ParamOp::CLEAR_FAULT] {
            assert_eq!(Route::of_request_op(op), Some(Route::ParamSet), "{op}");
        }
        assert_eq!(Route::of_request_op(0), None);
        assert_eq!(Route::of_request_op(99), None);
    }

    #[test]
    fn a_message_crosses_as_its_bytes_and_a_wrong_size_is_refused() {
        use galfenol_bus::params::{PARAM_TEXT_BYTES, ParamOp, ParamRequest, VIA_BYTES};
        let mut r = ParamRequest {
            protocol_version: 7,
            op: ParamOp::GET,
            request_id: 123,
            client_pid: 4,
            client_uid: 5,
            fade_ms: 2.5,
            at_tick: 6,
            len: 1,
            via_len: 0,
            via: [0; VIA_BYTES],
            text: [0; PARAM_TEXT_BYTES],
        };
        r.text[0] = b'x';
        let mut slot = std::mem::MaybeUninit::<ParamRequest>::uninit();
        fill(&mut slot, bytes_of(&r)).unwrap();
        // SAFETY: filled above.
        let back = unsafe { slot.assume_init() };
        assert_eq!((back.request_id, back.fade_ms, back.text[0]), (123, 2.5, b'x'));
        let mut slot = std::mem::MaybeUninit::<ParamRequest>::uninit();
        assert_eq!(fill(&mut slot, &[0; 3]), Err(WrongSize { got: 3, want: size_of::<ParamRequest>() }));
    }
}
