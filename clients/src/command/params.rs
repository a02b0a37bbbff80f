//! Live tuning from the command line (DESIGN §11): `galfenol params` (show, save, diff), `set
//! KEY=VALUE…`, `apply FILE.toml` and `switch CONTROLLER`, each one request to the daemon's
//! tuning thread and its reply. A refusal prints the daemon's reasons (the key and why, in the
//! configuration file's words) and exits 2; a set applied but not saved to the daemon's
//! parameter file prints "applied, not persisted: <reason>" and exits [`NOT_PERSISTED_EXIT`].

use crate::cli::{ApplyArgs, ChangeArgs, ParamsArgs, SetArgs, SwitchArgs, TuneArgs};
use crate::exit::BadInput;
use anyhow::Context;
use galfenol_bus::ServiceNames;
use galfenol_bus::params::{NO_TICK, PARAM_TEXT_BYTES, ParamOp, ParamReply, ParamRequest, ParamStatus, get_text, param_services_existing};
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// Send one request and wait for its reply.
pub fn request(tune: &TuneArgs, change: &ChangeArgs, op: u32, text: &str) -> anyhow::Result<(ParamReply, String)> {
    request_via(tune, change, op, text, "")
}

/// [`request`] on behalf of `via` (a forwarding process's client: `foxglove 192.0.2.7:51234`).
pub fn request_via(tune: &TuneArgs, change: &ChangeArgs, op: u32, text: &str, via: &str) -> anyhow::Result<(ParamReply, String)> {
    if !(tune.wait_s.is_finite() && tune.wait_s > 0.0) {
        return Err(BadInput(format!("--wait-s: must be a positive number of seconds, got {}", tune.wait_s)).into());
    }
    if let Some(ms) = change.fade_ms
        && !(ms.is_finite() && ms >= 0.0)
    {
        return Err(BadInput(format!("--fade-ms: must be a number of ms >= 0, got {ms}")).into());
    }
    if text.len() > PARAM_TEXT_BYTES {
        return Err(BadInput(format!("the parameter set is {} bytes; a request holds at most {PARAM_TEXT_BYTES}", text.len())).into());
    }
    let names = ServiceNames::new(&tune.daemon.instance).context("--instance")?;
    let node = galfenol_bus::ports::node("galfenol-tune")?;
    let not_running = || BadInput(format!("no daemon is running on instance \"{}\" (it has no tuning services)", tune.daemon.instance));
    let (requests, replies) = param_services_existing(&node, &names)?.ok_or_else(not_running)?;
    let publisher = requests.publisher_builder().create().map_err(|e| anyhow::anyhow!("publishing on {}: {e}", names.params_request()))?;
    let subscriber = replies.subscriber_builder().create().map_err(|e| anyhow::anyhow!("subscribing to {}: {e}", names.params_reply()))?;
    let pid = std::process::id();
    let request_id = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64);
    let mut r = ParamRequest::boxed(op, request_id, text, via);
    r.client_uid = galfenol_rt::system::euid();
    r.fade_ms = change.fade_ms.unwrap_or(f64::NAN);
    r.at_tick = change.at_tick.unwrap_or(NO_TICK);
    publisher.send_copy(*r).map_err(|e| anyhow::anyhow!("sending the request: {e}"))?;
    let deadline = Instant::now() + Duration::from_secs_f64(tune.wait_s);
    while Instant::now() < deadline {
        while let Some(reply) = subscriber.receive().map_err(|e| anyhow::anyhow!("receiving the reply: {e}"))? {
            if reply.protocol_version == galfenol_bus::PROTOCOL_VERSION && reply.request_id == request_id && reply.client_pid == pid {
                let reply: ParamReply = *reply;
                let text =
                    get_text(&reply.text, reply.len).map_err(|e| anyhow::anyhow!("the daemon's reply is malformed: {e}"))?.to_owned();
                return Ok((reply, text));
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    anyhow::bail!("no reply from the daemon on instance \"{}\" within {} s", tune.daemon.instance, tune.wait_s)
}

/// Exit status of `set`, `apply` and `switch` when the set is applied but the daemon could not
/// write its parameter file: it will not survive a restart.
pub const NOT_PERSISTED_EXIT: u8 = 3;

/// Print a reply; refused → exit 2; applied but not persisted → exit [`NOT_PERSISTED_EXIT`].
fn report(reply: &ParamReply, text: &str) -> anyhow::Result<ExitCode> {
    match reply.status {
        ParamStatus::REFUSED => Err(BadInput(format!("refused by the daemon:\n{text}")).into()),
        ParamStatus::APPLIED_NOT_PERSISTED => {
            match reply.applied_at_tick {
                NO_TICK => eprintln!("galfenol: generation {}: {text}", reply.generation),
                tick => eprintln!("galfenol: generation {} at tick {tick}: {text}", reply.generation),
            }
            eprintln!("galfenol: the set is live but will NOT survive a restart of the daemon");
            Ok(ExitCode::from(NOT_PERSISTED_EXIT))
        }
        ParamStatus::FOR_NEXT_RUN => {
            println!("accepted as generation {}, for the next runs: {text}", reply.generation);
            Ok(ExitCode::SUCCESS)
        }
        _ => {
            match reply.applied_at_tick {
                NO_TICK => println!("{text}"),
                tick => println!("applied: generation {} at tick {tick}", reply.generation),
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

pub fn params(args: ParamsArgs) -> anyhow::Result<ExitCode> {
    let (reply, text) = request(&args.tune, &ChangeArgs { fade_ms: None, at_tick: None }, ParamOp::GET, "")?;
    if reply.status == ParamStatus::REFUSED {
        return report(&reply, &text);
    }
    match (&args.save, &args.diff) {
        (Some(path), _) => {
            std::fs::write(path, &text).map_err(|e| BadInput(format!("--save: cannot write {}: {e}", path.display())))?;
            println!("saved generation {} to {}", reply.generation, path.display());
        }
        (None, Some(path)) => {
            let file = std::fs::read_to_string(path).map_err(|e| BadInput(format!("--diff: cannot read {}: {e}", path.display())))?;
            let changes = galfenol_settings::live::diff_texts(&text, &file);
            if changes.is_empty() {
                println!("{} holds the live parameter set (generation {})", path.display(), reply.generation);
            } else {
                println!("live (generation {}) → {}:", reply.generation, path.display());
                for c in changes {
                    println!("  {c}");
                }
            }
        }
        (None, None) => print!("{text}"),
    }
    Ok(ExitCode::SUCCESS)
}

pub fn set(args: SetArgs) -> anyhow::Result<ExitCode> {
    if args.assignments.is_empty() {
        return Err(BadInput("give at least one KEY=VALUE".into()).into());
    }
    let (reply, text) = request(&args.tune, &args.change, ParamOp::SET, &args.assignments.join("\n"))?;
    report(&reply, &text)
}

pub fn apply(args: ApplyArgs) -> anyhow::Result<ExitCode> {
    let body = std::fs::read_to_string(&args.file).map_err(|e| BadInput(format!("cannot read {}: {e}", args.file.display())))?;
    let (reply, text) = request(&args.tune, &args.change, ParamOp::APPLY, &format!("# file: {}\n{body}", args.file.display()))?;
    report(&reply, &text)
}

pub fn switch(args: SwitchArgs) -> anyhow::Result<ExitCode> {
    use galfenol_control::ControllerKind;
    if let Err(e) = ControllerKind::parse_among(&args.controller, &ControllerKind::ALL) {
        return Err(BadInput(e.to_string()).into());
    }
    let (reply, text) = request(&args.tune, &args.change, ParamOp::SET, &format!("controller.kind=\"{}\"", args.controller))?;
    report(&reply, &text)
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_diff_names_each_changed_key() {
        let live = "[controller]\nkind = \"hobdob\"\n[controller.dob]\nbandwidth_hz = 600.0\n";
        let file = "[controller]\nkind = \"hob\"\n[controller.dob]\nbandwidth_hz = 600.0\ndamping = 0.7\n";
        assert_eq!(
            galfenol_settings::live::diff_texts(live, file),
            vec!["controller.dob.damping: (unset) → 0.7", "controller.kind: \"hobdob\" → \"hob\""]
        );
    }
}
