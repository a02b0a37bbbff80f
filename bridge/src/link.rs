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

    #[test]
    fn a_broken_zenoh_file_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("z.json5");
        std::fs::write(&path, "{ mode: \"peer\", listen: { endpoints: [ }").unwrap();
        let e = LinkConfig { file: Some(path.clone()), ..Default::default() }.zenoh_config().unwrap_err().to_string();
        assert!(e.contains(&path.display().to_string()), "{e}");
    }
}
