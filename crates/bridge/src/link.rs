//! The zenoh session of a bridge: peer mode, the endpoints it listens on and connects to, and
//! nothing announced on the network unless a zenoh configuration file asks for it (multicast
//! scouting off). A file (`--zenoh-config`, zenoh's own JSON5 format) adds TLS and access control.
//!
//! It opens the session; it never sends or receives.

use std::path::PathBuf;
use zenoh::Wait;

/// How to reach the other host.
#[derive(Debug, Clone, Default)]
pub struct LinkConfig {
    /// Endpoints to listen on (`tcp/127.0.0.1:7447`, `tls/0.0.0.0:7447`).
    pub listen: Vec<String>,
    /// Endpoints of the other side to connect to.
    pub connect: Vec<String>,
    /// A zenoh configuration file (JSON5), read first; `listen` and `connect` replace its endpoints.
    pub file: Option<PathBuf>,
}

/// Why the link could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("--zenoh-config {path}: {reason}")]
    File { path: String, reason: String },
    #[error("{flag} {value}: {reason}")]
    Endpoint { flag: &'static str, value: String, reason: String },
    #[error("give --listen or --connect (or a --zenoh-config with endpoints): a bridge needs a way to reach the other side")]
    NoEndpoint,
    #[error("cannot open the zenoh session: {0}")]
    Open(String),
}

impl LinkConfig {
    /// The zenoh configuration (checked: every endpoint parses).
    pub fn zenoh_config(&self) -> Result<zenoh::Config, LinkError> {
        let mut config = match &self.file {
            Some(path) => {
                zenoh::Config::from_file(path).map_err(|e| LinkError::File { path: path.display().to_string(), reason: e.to_string() })?
            }
            None => {
                let mut c = zenoh::Config::default();
                for (key, value) in [
                    ("mode", r#""peer""#),
                    ("scouting/multicast/enabled", "false"),
                    ("adminspace/enabled", "false"),
                    // A host stall of a few ms must not drop batches: the data queue at zenoh's
                    // largest (16 batches, not 2) and 50 ms, not 1, before a put drops (gapless
                    // up to 1 000-2 000 batches/s before, 10 000 after, on a stalling VM). The
                    // wait is the bridge's own thread's; the daemon never waits on it.
                    ("transport/link/tx/queue/size/data", "16"),
                    ("transport/link/tx/queue/congestion_control/drop/wait_before_drop", "50000"),
                ] {
                    c.insert_json5(key, value).map_err(|e| LinkError::Open(format!("{key}: {e}")))?;
                }
                c
            }
        };
        for (flag, key, endpoints) in [("--listen", "listen/endpoints", &self.listen), ("--connect", "connect/endpoints", &self.connect)] {
            if endpoints.is_empty() && self.file.is_some() {
                continue;
            }
            for e in endpoints {
                let parsed = zenoh::config::EndPoint::try_from(e.clone()).map_err(|why| LinkError::Endpoint {
                    flag,
                    value: e.clone(),
                    reason: format!("{why} (expected e.g. tcp/127.0.0.1:7447)"),
                })?;
                // zenoh checks the address only when it dials, and retries a connect endpoint
                // forever: a port that can never work would wait silently.
                check_address(&parsed, flag == "--listen").map_err(|reason| LinkError::Endpoint {
                    flag,
                    value: e.clone(),
                    reason: reason.to_owned(),
                })?;
            }
            let json = format!("[{}]", endpoints.iter().map(|e| format!("{e:?}")).collect::<Vec<_>>().join(","));
            config.insert_json5(key, &json).map_err(|why| LinkError::Endpoint {
                flag,
                value: endpoints.join(","),
                reason: why.to_string(),
            })?;
        }
        if self.listen.is_empty() && self.connect.is_empty() && self.file.is_none() {
            return Err(LinkError::NoEndpoint);
        }
        Ok(config)
    }

    /// Open the session.
    pub fn open(&self) -> Result<zenoh::Session, LinkError> {
        zenoh::open(self.zenoh_config()?).wait().map_err(|e| LinkError::Open(e.to_string()))
    }
}

/// Whether `config` may carry operator requests (parameter sets, clear-fault): either every
/// endpoint it listens on or connects to is on loopback (127.0.0.0/8, ::1), or every endpoint is
/// TLS with client certificates required (mutual TLS: `enable_mtls`, a root CA, this side's
/// certificate and key) and zenoh's access control is on with `default_permission: "deny"`. In
/// both cases multicast scouting must be off (it would connect peers found on the network).
/// `Err`: what is missing, for the message naming `--allow-operator-requests`.
pub fn operator_requests_allowed(config: &zenoh::Config) -> Result<(), String> {
    let json = |key: &str| config.get_json(key).ok().filter(|v| v != "null");
    let mode = json("mode").map_or("peer".to_owned(), |m| m.trim_matches('"').to_owned());
    let endpoints = |key: &str| -> Vec<String> { json(key).map(|v| endpoint_strings(&v, &mode)).unwrap_or_default() };
    let (listen, connect) = (endpoints("listen/endpoints"), endpoints("connect/endpoints"));
    if json("scouting/multicast/enabled").as_deref() != Some("false") {
        return Err(
            "zenoh's multicast scouting is on (it would connect peers found on the network): set scouting.multicast.enabled to false"
                .into(),
        );
    }
    let all: Vec<&String> = listen.iter().chain(&connect).collect();
    if all.is_empty() {
        return Err("the link has no endpoint".into());
    }
    let hosts: Vec<(String, Option<std::net::IpAddr>)> = all.iter().map(|e| (e.to_string(), endpoint_ip(e))).collect();
    if hosts.iter().all(|(_, ip)| ip.is_some_and(|ip| ip.is_loopback())) {
        return Ok(());
    }
    let mut missing = Vec::new();
    let not_loopback: Vec<&str> = hosts.iter().filter(|(_, ip)| !ip.is_some_and(|ip| ip.is_loopback())).map(|(e, _)| e.as_str()).collect();
    let plain: Vec<&str> = all.iter().filter(|e| !e.starts_with("tls/")).map(|e| e.as_str()).collect();
    if !plain.is_empty() {
        missing.push(format!("every endpoint tls/ ({} {} not)", plain.join(", "), if plain.len() == 1 { "is" } else { "are" }));
    }
    let set = |key: &str| json(key).is_some() || json(&format!("{key}_base64")).is_some();
    if json("transport/link/tls/enable_mtls").as_deref() != Some("true") {
        missing.push("transport.link.tls.enable_mtls = true (client certificates required)".into());
    }
    if !set("transport/link/tls/root_ca_certificate") {
        missing.push("transport.link.tls.root_ca_certificate set".into());
    }
    for (side, list) in [("listen", &listen), ("connect", &connect)] {
        let has_pair = set(&format!("transport/link/tls/{side}_certificate")) && set(&format!("transport/link/tls/{side}_private_key"));
        if !list.is_empty() && !has_pair {
            missing.push(format!("transport.link.tls.{side}_certificate and {side}_private_key set"));
        }
    }
    if json("access_control/enabled").as_deref() != Some("true") {
        missing.push("access_control.enabled = true".into());
    }
    if json("access_control/default_permission").as_deref() != Some("\"deny\"") {
        missing.push("access_control.default_permission = \"deny\"".into());
    }
    if missing.is_empty() {
        return Ok(());
    }
    Err(format!(
        "the link is not loopback-only ({}) and not mutual TLS with access control; it needs {}",
        not_loopback.join(", "),
        missing.join("; ")
    ))
}

/// The endpoint strings of a `listen/endpoints` or `connect/endpoints` value: a list, or one
/// list per mode (zenoh's default listens on `tcp/[::]:0` in peer mode).
fn endpoint_strings(json: &str, mode: &str) -> Vec<String> {
    let value: serde_json::Value = serde_json::from_str(json).unwrap_or(serde_json::Value::Null);
    let list = match &value {
        serde_json::Value::Object(by_mode) => by_mode.get(mode).cloned().unwrap_or(serde_json::Value::Null),
        other => other.clone(),
    };
    list.as_array().map(|a| a.iter().filter_map(|e| e.as_str().map(str::to_owned)).collect()).unwrap_or_default()
}

/// The IP address of an endpoint (`tcp/127.0.0.1:7447#iface=lo` → 127.0.0.1); `None` for a name.
fn endpoint_ip(endpoint: &str) -> Option<std::net::IpAddr> {
    let parsed = zenoh::config::EndPoint::try_from(endpoint.to_owned()).ok()?;
    let address = parsed.address();
    let (host, _) = address.as_str().rsplit_once(':')?;
    host.trim_start_matches('[').trim_end_matches(']').parse().ok()
}

/// The transports the bridge's zenoh is built with.
const PROTOCOLS: [&str; 2] = ["tcp", "tls"];

/// A protocol the bridge speaks, and an address `HOST:PORT` with a host and a port (0, any free
/// port, only to listen on).
fn check_address(endpoint: &zenoh::config::EndPoint, listen: bool) -> Result<(), &'static str> {
    if !PROTOCOLS.contains(&endpoint.protocol().as_str()) {
        return Err("the bridge speaks tcp and tls only (expected e.g. tcp/127.0.0.1:7447)");
    }
    let address = endpoint.address();
    let (host, port) = address.as_str().rsplit_once(':').ok_or("no port (expected HOST:PORT, e.g. tcp/127.0.0.1:7447)")?;
    if host.trim_start_matches('[').trim_end_matches(']').is_empty() {
        return Err("no host (expected HOST:PORT, e.g. tcp/127.0.0.1:7447)");
    }
    match port.parse::<u16>() {
        Ok(0) if !listen => Err("port 0 can only be listened on"),
        Ok(_) => Ok(()),
        Err(_) => Err("the port is not a number from 1 to 65535"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_are_checked_and_a_link_needs_one() {
        assert!(matches!(LinkConfig::default().zenoh_config(), Err(LinkError::NoEndpoint)));
        let ok = LinkConfig { listen: vec!["tcp/127.0.0.1:7447".into()], ..Default::default() };
        let config = ok.zenoh_config().unwrap();
        // zenoh's defaults are 2 batches and 1 ms: a stall of a few ms dropped batches.
        assert_eq!(config.get_json("transport/link/tx/queue/size/data").unwrap(), "16");
        assert_eq!(config.get_json("transport/link/tx/queue/congestion_control/drop/wait_before_drop").unwrap(), "50000");
        let bad = LinkConfig { connect: vec!["127.0.0.1:7447".into()], ..Default::default() };
        let e = bad.zenoh_config().unwrap_err().to_string();
        assert!(e.starts_with("--connect 127.0.0.1:7447:"), "{e}");
    }

    #[test]
    fn an_address_that_can_never_work_is_refused_by_flag() {
        let connect = |e: &str| LinkConfig { connect: vec![e.into()], ..Default::default() }.zenoh_config().map(|_| ());
        let listen = |e: &str| LinkConfig { listen: vec![e.into()], ..Default::default() }.zenoh_config().map(|_| ());
        for ok in ["tcp/127.0.0.1:7447", "tls/localhost:7447", "tcp/[::1]:7447", "tcp/10.0.0.2:7447#iface=eth0"] {
            assert!(connect(ok).is_ok(), "{ok}");
        }
        assert!(listen("tcp/0.0.0.0:0").is_ok());
        for (bad, why) in [
            ("tcp/127.0.0.1:notaport", "not a number"),
            ("tcp/127.0.0.1:99999", "not a number"),
            ("tcp/127.0.0.1:0", "port 0"),
            ("tcp/:7447", "no host"),
            ("tcp/127.0.0.1", "no port"),
            ("udp/127.0.0.1:7447", "tcp and tls only"),
            ("quic/127.0.0.1:7447", "tcp and tls only"),
        ] {
            let e = connect(bad).unwrap_err().to_string();
            assert!(e.starts_with(&format!("--connect {bad}: ")) && e.contains(why), "{bad}: {e}");
        }
        let e = listen("tcp/127.0.0.1:x").unwrap_err().to_string();
        assert!(e.starts_with("--listen tcp/127.0.0.1:x: "), "{e}");
    }

    fn file(dir: &std::path::Path, text: &str) -> LinkConfig {
        let path = dir.join("z.json5");
        std::fs::write(&path, text).unwrap();
        LinkConfig { file: Some(path), ..Default::default() }
    }

    #[test]
    fn operator_requests_are_allowed_on_loopback_only_links() {
        let allowed = |listen: &[&str], connect: &[&str]| {
            let link = LinkConfig {
                listen: listen.iter().map(|s| s.to_string()).collect(),
                connect: connect.iter().map(|s| s.to_string()).collect(),
                ..Default::default()
            };
            operator_requests_allowed(&link.zenoh_config().unwrap())
        };
        for (listen, connect) in [
            (&["tcp/127.0.0.1:7447"][..], &[][..]),
            (&[], &["tcp/127.0.0.1:7447"]),
            (&["tcp/[::1]:7447"], &["tcp/127.5.6.7:7447#iface=lo"]),
        ] {
            assert_eq!(allowed(listen, connect), Ok(()), "{listen:?} {connect:?}");
        }
        for (listen, connect) in [
            (&["tcp/0.0.0.0:7447"][..], &[][..]),
            (&[], &["tcp/192.0.2.1:7447"]),
            (&["tcp/127.0.0.1:7447"], &["tcp/192.0.2.1:7447"]),
            (&["tcp/[::]:7447"], &[]),
            (&[], &["tcp/localhost:7447"]),
            (&[], &["tls/192.0.2.1:7447"]),
        ] {
            let e = allowed(listen, connect).unwrap_err();
            assert!(e.contains("not loopback-only") && e.contains("enable_mtls") && e.contains("access_control"), "{e}");
        }
        assert!(allowed(&[], &["tcp/192.0.2.1:7447"]).unwrap_err().contains("every endpoint tls/ (tcp/192.0.2.1:7447 is not)"));
    }

    #[test]
    fn operator_requests_off_loopback_need_mutual_tls_and_access_control() {
        let dir = tempfile::tempdir().unwrap();
        let tls = r#"transport: { link: { tls: { root_ca_certificate: "ca.pem", listen_certificate: "c.pem", listen_private_key: "k.pem", enable_mtls: true } } },"#;
        let acl = r#"access_control: { enabled: true, default_permission: "deny", rules: [], subjects: [], policies: [] },"#;
        let check = |text: String| operator_requests_allowed(&file(dir.path(), &text).zenoh_config().unwrap());
        let base = r#"mode: "peer", scouting: { multicast: { enabled: false } }, listen: { endpoints: ["tls/0.0.0.0:7447"] },"#;
        assert_eq!(check(format!("{{ {base} {tls} {acl} }}")), Ok(()));
        // Each piece missing is named.
        let e = check(format!("{{ {base} {acl} }}")).unwrap_err();
        assert!(e.contains("enable_mtls") && e.contains("root_ca_certificate") && e.contains("listen_certificate"), "{e}");
        let e = check(format!("{{ {base} {tls} }}")).unwrap_err();
        assert!(e.contains("access_control.enabled") && !e.contains("enable_mtls"), "{e}");
        let allow_all = acl.replace("\"deny\"", "\"allow\"");
        assert!(check(format!("{{ {base} {tls} {allow_all} }}")).unwrap_err().contains("default_permission"));
        let no_mtls = tls.replace("enable_mtls: true", "enable_mtls: false");
        assert!(check(format!("{{ {base} {no_mtls} {acl} }}")).unwrap_err().contains("enable_mtls"));
        // A plain tcp endpoint beside the tls one would bypass the certificates.
        let mixed = base.replace(r#"["tls/0.0.0.0:7447"]"#, r#"["tls/0.0.0.0:7447", "tcp/0.0.0.0:7448"]"#);
        assert!(check(format!("{{ {mixed} {tls} {acl} }}")).unwrap_err().contains("tcp/0.0.0.0:7448"));
        // Multicast scouting (on by default in zenoh) finds and connects peers: refused even on loopback.
        let scouting = r#"{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:7447"] } }"#;
        assert!(check(scouting.into()).unwrap_err().contains("multicast"));
        // No listen endpoint in a file: zenoh's peer default, tcp/[::]:0, is not loopback.
        let default_listen =
            r#"{ mode: "peer", scouting: { multicast: { enabled: false } }, connect: { endpoints: ["tcp/127.0.0.1:7447"] } }"#;
        assert!(check(default_listen.into()).unwrap_err().contains("tcp/[::]:0"));
    }

    #[test]
    fn a_broken_zenoh_file_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("z.json5");
        std::fs::write(&path, "{ mode: \"peer\", listen: { endpoints: [ }").unwrap();
        let e = LinkConfig { file: Some(path.clone()), ..Default::default() }.zenoh_config().unwrap_err().to_string();
        assert!(e.contains(&path.display().to_string()), "{e}");
    }
}
