//! `galfenol foxglove`: serve a running daemon's telemetry to Foxglove (the Foxglove WebSocket
//! protocol) and its live parameters as Foxglove parameters: reading them always, changing them
//! only with `--allow-tuning`, through the daemon's tuning service (the daemon validates; a refusal
//! reaches the Foxglove client as an error status, the values unchanged).
//!
//! This module is the wiring: a telemetry client feeding [`LiveView`], and the parameter calls
//! answered on this thread (the one owning the bus ports). It never affects the loop: it is a
//! telemetry client like `monitor`.

use crate::cli::{ChangeArgs, FoxgloveArgs, TuneArgs};
use crate::exit::BadInput;
use crate::telemetry::Client;
use galfenol_bus::params::{ParamOp, ParamStatus};
use galfenol_viewers::live_view::{LiveView, ParameterCall};
use galfenol_viewers::parameters::{assignments, select};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// No trace or status for this long: the daemon went away; attach again.
const SILENCE: Duration = Duration::from_secs(3);

pub fn run(args: FoxgloveArgs) -> anyhow::Result<()> {
    let (host, port) = parse_listen(&args.listen)?;
    if args.every == 0 {
        return Err(BadInput("--every: must be at least 1 (every n-th tick)".into()).into());
    }
    galfenol_bus::ServiceNames::new(&args.instance).map_err(|e| BadInput(format!("--instance: {e}")))?;
    let (mut view, calls) =
        LiveView::start(&host, port, &format!("galfenol {}", args.instance), args.every).map_err(|e| BadInput(format!("--listen: {e}")))?;
    println!(
        "galfenol foxglove: instance \"{}\" on ws://{host}:{} (parameters {}); in Foxglove: Open connection → Foxglove WebSocket",
        args.instance,
        view.port(),
        if args.allow_tuning { "read and write" } else { "read-only" }
    );
    let interrupted = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&interrupted))?;
    }
    let tune = TuneArgs { instance: args.instance.clone(), wait_s: 2.0 };
    let mut client: Option<Client> = None;
    let mut last_data = Instant::now();
    let mut last_attach = Instant::now() - Duration::from_secs(1);
    let mut told_absent = false;
    while !interrupted.load(Ordering::Relaxed) {
        if client.is_none() && last_attach.elapsed() >= Duration::from_millis(200) {
            last_attach = Instant::now();
            client = Client::attach(&args.instance, "galfenol-foxglove")?;
            if client.is_some() {
                view.daemon_present(true, &args.instance);
                told_absent = false;
                last_data = Instant::now();
            } else if !told_absent {
                view.daemon_present(false, &args.instance);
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
            answer(call, &tune, args.allow_tuning, &view);
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    view.stop();
    Ok(())
}

/// `HOST:PORT` of `--listen`.
fn parse_listen(listen: &str) -> anyhow::Result<(String, u16)> {
    let bad = |why: &str| BadInput(format!("--listen \"{listen}\": {why} (expected HOST:PORT, e.g. 127.0.0.1:8765)"));
    let (host, port) = listen.rsplit_once(':').ok_or_else(|| bad("no port"))?;
    let port: u16 = port.parse().map_err(|_| bad("the port is not a number from 0 to 65535"))?;
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.is_empty() {
        return Err(bad("no host").into());
    }
    Ok((host.to_owned(), port))
}

/// The live parameter set's text, or why not (no daemon, no reply).
fn live_text(tune: &TuneArgs) -> Result<String, String> {
    let (reply, text) =
        super::params::request(tune, &ChangeArgs { fade_ms: None, at_tick: None }, ParamOp::GET, "").map_err(|e| e.to_string())?;
    if reply.status == ParamStatus::REFUSED { Err(text) } else { Ok(text) }
}

/// Answer one client's parameter call through the daemon's tuning service.
fn answer(call: ParameterCall, tune: &TuneArgs, allow_tuning: bool, view: &LiveView) {
    match call {
        ParameterCall::Get { client, names, responder } => match live_text(tune) {
            Ok(text) => responder.respond(select(&text, &names)),
            Err(e) => {
                client.send_error(format!("parameters: {e}"));
                responder.respond(Vec::new());
            }
        },
        ParameterCall::Set { client, parameters, responder } => {
            let names: Vec<String> = parameters.iter().map(|p| p.name.clone()).collect();
            let unchanged = |why: String| {
                client.send_error(why);
                live_text(tune).map(|t| select(&t, &names)).unwrap_or_default()
            };
            let lines = match (allow_tuning, assignments(&parameters)) {
                (false, _) => {
                    return responder.respond(unchanged(
                        "parameters are read-only here: start `galfenol foxglove` with --allow-tuning to change them".into(),
                    ));
                }
                (true, Err(e)) => return responder.respond(unchanged(format!("refused: {e}"))),
                (true, Ok(lines)) => lines,
            };
            match super::params::request(tune, &ChangeArgs { fade_ms: None, at_tick: None }, ParamOp::SET, &lines.join("\n")) {
                Ok((reply, text)) if reply.status == ParamStatus::REFUSED => {
                    responder.respond(unchanged(format!("refused by the daemon: {text}")))
                }
                Ok(_) => {
                    let now = live_text(tune).map(|t| select(&t, &names)).unwrap_or_default();
                    view.publish_parameters(now.clone());
                    responder.respond(now);
                }
                Err(e) => responder.respond(unchanged(format!("parameters: {e}"))),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn listen_addresses_are_checked() {
        assert_eq!(parse_listen("127.0.0.1:8765").unwrap(), ("127.0.0.1".into(), 8765));
        assert_eq!(parse_listen("[::1]:0").unwrap(), ("::1".into(), 0));
        for bad in ["8765", "127.0.0.1:http", ":8765", "127.0.0.1:70000"] {
            assert!(parse_listen(bad).is_err(), "{bad}");
        }
    }
}
