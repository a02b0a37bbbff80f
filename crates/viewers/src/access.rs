//! Who may open the live view: the rules a WebSocket upgrade request must pass before anything
//! is sent to it (DESIGN §11, docs/remote.md "Who may do what", docs/foxglove.md "Who may connect"), and the connection token.
//!
//! - **Origin**: a browser names the page that opened the connection; one not listed with
//!   `--allow-origin` (exact match) is refused, so a web page open on the host cannot reach the
//!   view. A request with no Origin (a program, not a browser) is judged by the token alone.
//! - **Token**: every connection must carry the view's token (URL query `?token=…`, the
//!   subprotocol `galfenol-token.<token>`, or `Authorization: Bearer <token>`) unless the view
//!   was started without one (`--no-token`, loopback only). Compared in constant time.
//! - **Subprotocol**: the Foxglove WebSocket protocol v1 (`foxglove.sdk.v1`, or its older name
//!   `foxglove.websocket.v1`).
//!
//! Pure: it never reads a socket or a file; the token comes from [`new_token`] (the OS RNG).

use std::io::Read;

/// The subprotocols of the Foxglove WebSocket protocol v1 the view speaks, preferred first.
pub const SUBPROTOCOLS: [&str; 2] = ["foxglove.sdk.v1", "foxglove.websocket.v1"];

/// Prefix of a subprotocol that carries the token (for clients that cannot set a URL or header).
pub const TOKEN_SUBPROTOCOL_PREFIX: &str = "galfenol-token.";

/// Who may connect.
#[derive(Debug, Clone, Default)]
pub struct Access {
    /// The token every connection must show (`None`: no token asked, `--no-token`).
    pub token: Option<String>,
    /// Browser Origins let in (exact match, e.g. `https://app.foxglove.dev`).
    pub allowed_origins: Vec<String>,
}

/// What an upgrade request shows (from its request line and headers).
#[derive(Debug, Clone, Default)]
pub struct Upgrade<'a> {
    /// The request target's query (after `?`), if any.
    pub query: Option<&'a str>,
    /// The `Origin` header, if any.
    pub origin: Option<&'a str>,
    /// Every subprotocol offered (`Sec-WebSocket-Protocol`, comma-separated, all headers).
    pub subprotocols: Vec<&'a str>,
    /// The `Authorization` header, if any.
    pub authorization: Option<&'a str>,
}

/// Why a connection was refused (the HTTP status it gets, and the reason logged).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    #[error("Origin {0:?} is not allowed (start the view with --allow-origin {0} to let that page in)")]
    Origin(String),
    #[error("no token (the URL the view printed at start carries it: ?token=…)")]
    NoToken,
    #[error("wrong token")]
    WrongToken,
    #[error("no Foxglove WebSocket subprotocol offered (expected foxglove.sdk.v1)")]
    Subprotocol,
}

impl Refusal {
    /// The HTTP status of the refusal.
    pub fn http_status(&self) -> u16 {
        match self {
            Self::Origin(_) => 403,
            Self::NoToken | Self::WrongToken => 401,
            Self::Subprotocol => 400,
        }
    }
}

/// The subprotocol to answer with, or why the request is refused.
pub fn admit(access: &Access, up: &Upgrade) -> Result<&'static str, Refusal> {
    if let Some(origin) = up.origin
        && !access.allowed_origins.iter().any(|o| o == origin)
    {
        return Err(Refusal::Origin(origin.to_owned()));
    }
    if let Some(expected) = &access.token {
        let shown = shown_tokens(up);
        if shown.is_empty() {
            return Err(Refusal::NoToken);
        }
        // Every token shown must be the right one (a wrong one is never outvoted by a right one).
        if !shown.iter().all(|t| same(t.as_bytes(), expected.as_bytes())) {
            return Err(Refusal::WrongToken);
        }
    }
    SUBPROTOCOLS.into_iter().find(|p| up.subprotocols.iter().any(|o| o.trim() == *p)).ok_or(Refusal::Subprotocol)
}

/// Every token the request carries, wherever it is.
fn shown_tokens<'a>(up: &Upgrade<'a>) -> Vec<&'a str> {
    let mut shown = Vec::new();
    if let Some(query) = up.query {
        for pair in query.split('&') {
            if let Some(v) = pair.strip_prefix("token=") {
                shown.push(v);
            }
        }
    }
    for p in &up.subprotocols {
        if let Some(t) = p.trim().strip_prefix(TOKEN_SUBPROTOCOL_PREFIX) {
            shown.push(t);
        }
    }
    if let Some(t) = up.authorization.and_then(|a| a.trim().strip_prefix("Bearer ")) {
        shown.push(t.trim());
    }
    shown
}

/// Equal, in time that depends on the lengths only.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Bytes of randomness in a token (printed as hex: 64 characters).
pub const TOKEN_BYTES: usize = 32;

/// A new token from the OS RNG (`/dev/urandom`), hex.
pub fn new_token() -> std::io::Result<String> {
    let mut bytes = [0u8; TOKEN_BYTES];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut bytes)?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// Whether `host` (an IP address or `localhost`) is on the loopback interface only.
pub fn is_loopback_host(host: &str) -> bool {
    let host = host.trim_start_matches('[').trim_end_matches(']');
    host.eq_ignore_ascii_case("localhost") || host.parse::<std::net::IpAddr>().is_ok_and(|ip| ip.is_loopback())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn access() -> Access {
        Access { token: Some("abc123".into()), allowed_origins: vec!["https://app.foxglove.dev".into()] }
    }

    fn up<'a>(query: Option<&'a str>, origin: Option<&'a str>) -> Upgrade<'a> {
        Upgrade { query, origin, subprotocols: vec!["foxglove.sdk.v1"], authorization: None }
    }

    #[test]
    fn a_program_with_the_token_is_let_in_wherever_it_carries_it() {
        assert_eq!(admit(&access(), &up(Some("token=abc123"), None)), Ok("foxglove.sdk.v1"));
        assert_eq!(admit(&access(), &up(Some("x=1&token=abc123"), None)), Ok("foxglove.sdk.v1"));
        let by_protocol = Upgrade { subprotocols: vec!["foxglove.websocket.v1", " galfenol-token.abc123"], ..Default::default() };
        assert_eq!(admit(&access(), &by_protocol), Ok("foxglove.websocket.v1"));
        let by_header = Upgrade { authorization: Some("Bearer abc123"), ..up(None, None) };
        assert_eq!(admit(&access(), &by_header), Ok("foxglove.sdk.v1"));
    }

    #[test]
    fn no_token_or_a_wrong_one_is_refused() {
        assert_eq!(admit(&access(), &up(None, None)), Err(Refusal::NoToken));
        assert_eq!(admit(&access(), &up(Some("token="), None)), Err(Refusal::WrongToken));
        assert_eq!(admit(&access(), &up(Some("token=abc12"), None)), Err(Refusal::WrongToken));
        assert_eq!(admit(&access(), &up(Some("token=abc1234"), None)), Err(Refusal::WrongToken));
        // A right token beside a wrong one does not let the wrong one through.
        let both = Upgrade { authorization: Some("Bearer nope"), ..up(Some("token=abc123"), None) };
        assert_eq!(admit(&access(), &both), Err(Refusal::WrongToken));
        assert_eq!(Refusal::NoToken.http_status(), 401);
    }

    #[test]
    fn a_browser_page_not_listed_is_refused_even_with_the_token() {
        let e = admit(&access(), &up(Some("token=abc123"), Some("https://evil.example"))).unwrap_err();
        assert_eq!(e, Refusal::Origin("https://evil.example".into()));
        assert_eq!(e.http_status(), 403);
        assert!(e.to_string().contains("--allow-origin https://evil.example"), "{e}");
        // Exact match: a prefix or another scheme is another origin.
        for other in ["https://app.foxglove.dev.evil.example", "http://app.foxglove.dev", "null"] {
            assert!(admit(&access(), &up(Some("token=abc123"), Some(other))).is_err(), "{other}");
        }
        assert!(admit(&access(), &up(Some("token=abc123"), Some("https://app.foxglove.dev"))).is_ok());
        // The listed page still needs the token.
        assert_eq!(admit(&access(), &up(None, Some("https://app.foxglove.dev"))), Err(Refusal::NoToken));
    }

    #[test]
    fn without_a_token_only_the_origin_and_the_protocol_are_checked() {
        let open = Access { token: None, allowed_origins: vec![] };
        assert!(admit(&open, &up(None, None)).is_ok());
        assert!(matches!(admit(&open, &up(None, Some("https://evil.example"))), Err(Refusal::Origin(_))));
        let no_protocol = Upgrade { subprotocols: vec!["foxglove.sdk.v1.1"], ..Default::default() };
        assert_eq!(admit(&open, &no_protocol), Err(Refusal::Subprotocol));
    }

    #[test]
    fn tokens_are_random_and_loopback_is_recognised() {
        let (a, b) = (new_token().unwrap(), new_token().unwrap());
        assert_eq!(a.len(), 2 * TOKEN_BYTES);
        assert!(a.bytes().all(|c| c.is_ascii_hexdigit()));
        assert_ne!(a, b);
        for lo in ["127.0.0.1", "127.1.2.3", "::1", "[::1]", "localhost"] {
            assert!(is_loopback_host(lo), "{lo}");
        }
        for not in ["0.0.0.0", "::", "192.0.2.1", "lab-pc", "128.0.0.1"] {
            assert!(!is_loopback_host(not), "{not}");
        }
    }
}
