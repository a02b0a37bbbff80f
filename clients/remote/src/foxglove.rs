//! `galfenol foxglove`: serve a running daemon's telemetry to Foxglove (the Foxglove WebSocket
//! protocol) and, only with `--allow-tuning`, its live parameters as Foxglove parameters, changed
//! through the daemon's tuning service (the daemon validates; a refusal reaches the Foxglove
//! client as an error status, the values unchanged).
//!
//! Who may connect is checked at each WebSocket handshake (`galfenol_viewers::access`): the
//! token written at start to a file only this user can read, browser Origins only from
//! `--allow-origin`. Before anything starts, a set-up that would let another host tune in clear
//! (`--allow-tuning` on a non-loopback address without TLS) or connect without a token
//! (`--no-token` off loopback) is refused naming the flag.
//!
//! This module is the wiring: a telemetry client feeding [`LiveView`], and the parameter calls
//! answered on this thread (the one owning the bus ports). Reads are answered from a copy of the
//! live parameters refreshed at most once per [`READ_REFRESH`] (and after each set), so clients'
//! reads never become more than one daemon request per second. It never affects the loop: it is
//! a telemetry client like `monitor`.

use galfenol_bus::params::{ParamOp, ParamStatus};
use galfenol_cli::cli::{ChangeArgs, FoxgloveArgs, TuneArgs};
use galfenol_cli::exit::BadInput;
use galfenol_cli::telemetry::Client;
use galfenol_viewers::access::{Access, is_loopback_host, new_token};
use galfenol_viewers::live_view::{ClientRef, LiveView, ParameterCall, TlsFiles, ViewOptions};
use galfenol_viewers::parameters::{assignments, not_live, select};
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// No trace or status for this long: the daemon went away; attach again.
const SILENCE: Duration = Duration::from_secs(3);
/// Clients' reads are answered from a copy at most this old.
pub const READ_REFRESH: Duration = Duration::from_secs(1);

/// What the flags allow, checked before anything starts.
#[derive(Debug, PartialEq, Eq)]
struct Plan {
    host: String,
    port: u16,
    token: bool,
    tls: bool,
}

/// The listen address and what may be served on it, or which flag is refused and why.
fn plan(args: &FoxgloveArgs) -> Result<Plan, BadInput> {
    let (host, port) = parse_listen(&args.listen)?;
    if args.every == 0 {
        return Err(BadInput("--every: must be at least 1 (every n-th tick)".into()));
    }
    let loopback = is_loopback_host(&host);
    let tls = args.tls_cert.is_some() && args.tls_key.is_some();
    if args.no_token && !loopback {
        return Err(BadInput(format!(
            "--no-token: only on loopback; --listen {} is reachable from other hosts, and every connection there must carry the token",
            args.listen
        )));
    }
    if args.allow_tuning && !loopback && !tls {
        return Err(BadInput(format!(
            "--allow-tuning: on a non-loopback address (--listen {}) only with --tls-cert and --tls-key: without TLS the token and \
             every parameter set would cross the network in clear (or serve on 127.0.0.1 and reach it through an SSH tunnel)",
            args.listen
        )));
    }
    for origin in &args.allow_origin {
        let ok = origin.split_once("://").is_some_and(|(scheme, rest)| {
            !scheme.is_empty() && !rest.is_empty() && !rest.contains('/') && !rest.contains(char::is_whitespace)
        });
        if !ok {
            return Err(BadInput(format!(
                "--allow-origin \"{origin}\": expected an Origin as a browser sends it, SCHEME://HOST[:PORT] with no path (e.g. https://app.foxglove.dev)"
            )));
        }
    }
    Ok(Plan { host, port, token: !args.no_token, tls })
}

pub fn run(args: FoxgloveArgs) -> anyhow::Result<()> {
    let plan = plan(&args)?;
    galfenol_bus::ServiceNames::new(&args.daemon.instance).map_err(|e| BadInput(format!("--instance: {e}")))?;
    let token =
        if plan.token { Some(new_token().map_err(|e| anyhow::anyhow!("cannot draw a token from /dev/urandom: {e}"))?) } else { None };
    let tls = match (&args.tls_cert, &args.tls_key) {
        (Some(cert), Some(key)) => Some(TlsFiles { cert: cert.clone(), key: key.clone() }),
        _ => None,
    };
    let options = ViewOptions {
        host: plan.host.clone(),
        port: plan.port,
        name: format!("galfenol {}", args.daemon.instance),
        every: args.every,
        access: Access { token: token.clone(), allowed_origins: args.allow_origin.clone() },
        tuning: args.allow_tuning,
        tls,
    };
    let (mut view, calls) = LiveView::start(&options).map_err(|e| BadInput(e.to_string()))?;
    let token_file = match &token {
        Some(t) => Some(write_token_file(&args.daemon.instance, view.port(), t)?),
        None => {
            eprintln!(
                "galfenol foxglove: WARNING --no-token: any process of any user on this host that can reach 127.0.0.1:{} may connect",
                view.port()
            );
            None
        }
    };
    let host = if plan.host.contains(':') { format!("[{}]", plan.host) } else { plan.host.clone() };
    let url = format!(
        "{}://{host}:{}/{}",
        if plan.tls { "wss" } else { "ws" },
        view.port(),
        token.as_ref().map_or(String::new(), |t| format!("?token={t}"))
    );
    println!(
        "galfenol foxglove: instance \"{}\" on {url} (parameters {}{}); in Foxglove: Open connection → Foxglove WebSocket → that URL",
        args.daemon.instance,
        if args.allow_tuning { "read and write" } else { "not served" },
        token_file.as_ref().map_or(String::new(), |p| format!("; token in {}", p.display())),
    );
    let interrupted = galfenol_edge::stop_on_signals()?;
    let tune = TuneArgs { daemon: args.daemon.clone(), wait_s: 2.0 };
    let mut cache = LiveCache::default();
    let mut client: Option<Client> = None;
    let mut last_data = Instant::now();
    let mut last_attach = Instant::now() - Duration::from_secs(1);
    let mut told_absent = false;
    while !interrupted.load(Ordering::Relaxed) {
        if client.is_none() && last_attach.elapsed() >= Duration::from_millis(200) {
            last_attach = Instant::now();
            client = Client::attach(&args.daemon.instance, "galfenol-foxglove")?;
            if client.is_some() {
                view.daemon_present(true, &args.daemon.instance);
                told_absent = false;
                last_data = Instant::now();
            } else if !told_absent {
                view.daemon_present(false, &args.daemon.instance);
                told_absent = true;
            }
        }
        if let Some(c) = client.as_mut() {
            let got = std::cell::Cell::new(false);
            let now = galfenol_viewers::channels::now_unix_ns();
            let shared = std::cell::RefCell::new(&mut view);
            c.poll(
                |s, _| {
                    got.set(true);
                    shared.borrow_mut().snapshot(s);
                },
                |b, _| {
                    got.set(true);
                    shared.borrow_mut().batch(b, now);
                },
            )?;
            if got.get() {
                last_data = Instant::now();
            } else if last_data.elapsed() > SILENCE {
                client = None;
            }
        }
        while let Ok(call) = calls.try_recv() {
            answer(call, &tune, &mut cache, &view);
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let stats = view.stats();
    view.stop();
    if let Some(p) = token_file {
        let _ = std::fs::remove_file(p);
    }
    eprintln!(
        "galfenol foxglove: stopped; {} connection(s) refused, {} message(s) dropped for slow clients, {} parameter request(s) refused as busy",
        stats.refused_connections, stats.dropped_messages, stats.busy_requests
    );
    Ok(())
}

/// The token file beside iceoryx2's files of this deployment.
fn write_token_file(instance: &str, port: u16, token: &str) -> anyhow::Result<PathBuf> {
    let root = galfenol_bus::ports::iceoryx_config()?.global.root_path().to_string();
    let path = galfenol_viewers::token_file::token_path(std::path::Path::new(&root), instance, port);
    galfenol_viewers::token_file::write_token(&path, token)
        .map_err(|e| anyhow::anyhow!("cannot write the token file {}: {e}", path.display()))?;
    Ok(path)
}

/// `HOST:PORT` of `--listen`.
fn parse_listen(listen: &str) -> Result<(String, u16), BadInput> {
    let bad = |why: &str| BadInput(format!("--listen \"{listen}\": {why} (expected HOST:PORT, e.g. 127.0.0.1:8765)"));
    let (host, port) = listen.rsplit_once(':').ok_or_else(|| bad("no port"))?;
    let port: u16 = port.parse().map_err(|_| bad("the port is not a number from 0 to 65535"))?;
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.is_empty() {
        return Err(bad("no host"));
    }
    Ok((host.to_owned(), port))
}

/// The live parameter set's text as last read, and when.
#[derive(Default)]
struct LiveCache {
    text: Option<(String, Instant)>,
}

impl LiveCache {
    /// The text, read from the daemon only if the copy is older than [`READ_REFRESH`].
    fn get(&mut self, tune: &TuneArgs) -> Result<String, String> {
        if let Some((text, at)) = &self.text
            && at.elapsed() < READ_REFRESH
        {
            return Ok(text.clone());
        }
        let text = live_text(tune)?;
        self.text = Some((text.clone(), Instant::now()));
        Ok(text)
    }

    /// After a set: the next read asks the daemon.
    fn invalidate(&mut self) {
        self.text = None;
    }
}

/// The live parameter set's text, or why not (no daemon, no reply).
fn live_text(tune: &TuneArgs) -> Result<String, String> {
    let (reply, text) = galfenol_cli::command::params::request(tune, &ChangeArgs { fade_ms: None, at_tick: None }, ParamOp::GET, "")
        .map_err(|e| e.to_string())?;
    if reply.status == ParamStatus::REFUSED { Err(text) } else { Ok(text) }
}

/// Answer one client's parameter call through the daemon's tuning service (the view queues calls
/// only when tuning is allowed).
fn answer(call: ParameterCall, tune: &TuneArgs, cache: &mut LiveCache, view: &LiveView) {
    match call {
        ParameterCall::Get { client, names, id } => match cache.get(tune) {
            Ok(text) => client.respond(select(&text, &names), id),
            Err(e) => {
                client.send_error(format!("parameters: {e}"));
                client.respond(Vec::new(), id);
            }
        },
        ParameterCall::Set { client, parameters, id } => {
            let names: Vec<String> = parameters.iter().map(|p| p.name.clone()).collect();
            let unchanged = |cache: &mut LiveCache, client: &ClientRef, why: String| {
                client.send_error(why);
                client.respond(cache.get(tune).map(|t| select(&t, &names)).unwrap_or_default(), id.clone());
            };
            if let Some(why) = not_live(&parameters) {
                return unchanged(cache, &client, format!("refused: {why}"));
            }
            let lines = match assignments(&parameters) {
                Ok(lines) => lines,
                Err(e) => return unchanged(cache, &client, format!("refused: {e}")),
            };
            let via = format!("foxglove {}", client.peer());
            match galfenol_cli::command::params::request_via(
                tune,
                &ChangeArgs { fade_ms: None, at_tick: None },
                ParamOp::SET,
                &lines.join("\n"),
                &via,
            ) {
                Ok((reply, text)) if reply.status == ParamStatus::REFUSED => {
                    unchanged(cache, &client, format!("refused by the daemon: {text}"))
                }
                Ok((reply, text)) => {
                    if reply.status == ParamStatus::APPLIED_NOT_PERSISTED {
                        client.send_warning(format!("applied, not persisted: {text}"));
                    }
                    cache.invalidate();
                    let now = cache.get(tune).map(|t| select(&t, &names)).unwrap_or_default();
                    view.publish_parameters(now.clone());
                    client.respond(now, id);
                }
                Err(e) => unchanged(cache, &client, format!("parameters: {e}")),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(listen: &str, extra: &[&str]) -> FoxgloveArgs {
        use clap::Parser;
        let mut argv = vec!["galfenol", "foxglove", "--listen", listen];
        argv.extend_from_slice(extra);
        match galfenol_cli::cli::Cli::try_parse_from(argv).unwrap().command {
            galfenol_cli::cli::Command::Foxglove(a) => a,
            _ => unreachable!(),
        }
    }

    #[test]
    fn listen_addresses_are_checked() {
        assert_eq!(parse_listen("127.0.0.1:8765").unwrap(), ("127.0.0.1".into(), 8765));
        assert_eq!(parse_listen("[::1]:0").unwrap(), ("::1".into(), 0));
        for bad in ["8765", "127.0.0.1:http", ":8765", "127.0.0.1:70000"] {
            assert!(parse_listen(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn tuning_off_loopback_needs_tls_and_a_token_is_dropped_only_on_loopback() {
        let ok = plan(&args("127.0.0.1:0", &["--allow-tuning", "--no-token"])).unwrap();
        assert_eq!(ok, Plan { host: "127.0.0.1".into(), port: 0, token: false, tls: false });
        assert!(plan(&args("[::1]:0", &["--allow-tuning"])).unwrap().token);
        let e = plan(&args("0.0.0.0:8765", &["--allow-tuning"])).unwrap_err().0;
        assert!(e.starts_with("--allow-tuning:") && e.contains("--tls-cert"), "{e}");
        let e = plan(&args("192.0.2.1:8765", &["--no-token"])).unwrap_err().0;
        assert!(e.starts_with("--no-token:"), "{e}");
        // Read-only off loopback is allowed (with the token), and tuning there with TLS.
        assert!(plan(&args("0.0.0.0:8765", &[])).unwrap().token);
        let tls = plan(&args("0.0.0.0:8765", &["--allow-tuning", "--tls-cert", "c.pem", "--tls-key", "k.pem"])).unwrap();
        assert!(tls.tls && tls.token);
    }

    #[test]
    fn origins_must_be_what_a_browser_sends() {
        assert!(
            plan(&args("127.0.0.1:0", &["--allow-origin", "https://app.foxglove.dev", "--allow-origin", "http://localhost:8080"])).is_ok()
        );
        for bad in ["app.foxglove.dev", "https://app.foxglove.dev/", "https://", "://x"] {
            let e = plan(&args("127.0.0.1:0", &["--allow-origin", bad])).unwrap_err().0;
            assert!(e.starts_with(&format!("--allow-origin \"{bad}\"")), "{e}");
        }
    }
}
