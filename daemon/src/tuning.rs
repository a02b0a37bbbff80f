//! The tuning thread (DESIGN §11): answers parameter requests from the bus, off the real-time
//! thread. A request is checked (size, UTF-8, rate, fault), validated by the configuration's own
//! validator (all keys or none), turned into a complete new law for the run in progress, offered
//! to the loop through the law slot, and answered with the generation and the tick it took
//! effect at. The next runs get the new parameters through a queue the main thread reads between
//! runs.
//!
//! It may allocate, log and wait; the loop never waits for it.

use crate::law_slot::{LawChange, TunerSlot};
use crate::telemetry::RtShared;
use galfenol_bus::ServiceNames;
use galfenol_bus::params::{NO_TICK, ParamOp, ParamReply, ParamRequest, ParamStatus, get_text, param_services, put_text};
use galfenol_bus::ports::Ipc;
use galfenol_control::ControllerKind;
use galfenol_control::{ControlLaw, ControlLawParams};
use galfenol_settings::Config;
use galfenol_settings::live::{LiveConfig, Refusal};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Requests handled per second at most; the rest are refused (and counted).
pub const MAX_REQUESTS_PER_S: u32 = 200;

/// What the tuning thread starts from.
pub struct TuningSetup {
    pub names: ServiceNames,
    /// The configuration in effect (its text, with the command line's controller applied and the
    /// parameter file's set on top), and its generation.
    pub live: LiveConfig,
    pub generation: u64,
    /// Where each accepted set is written (`daemon.parameter_file`), if anywhere.
    pub parameter_file: Option<std::path::PathBuf>,
    /// Default fade of a switch, ms.
    pub default_fade_ms: f64,
    /// Where a new law's learning update goes (the helper thread), before the law is offered.
    pub engines: crate::learning_helper::EngineSender,
}

/// One applied parameter set.
#[derive(Debug, Clone)]
pub struct Generation {
    pub generation: u64,
    pub unix_ms: u64,
    pub client_uid: u32,
    pub client_pid: u32,
    /// `key: old → new`.
    pub changes: Vec<String>,
    /// The tick of the run it took effect at, once known.
    pub applied_at_tick: Option<u64>,
}

/// Counts of what came in.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TuningCounters {
    pub requests: u64,
    pub refused: u64,
    /// Malformed: another protocol, a length beyond the field, not UTF-8, an unknown op.
    pub malformed: u64,
    pub rate_limited: u64,
}

fn unix_ms() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64)
}

struct Ports {
    _node: iceoryx2::prelude::Node<Ipc>,
    requests: Subscriber<Ipc, ParamRequest, ()>,
    replies: Publisher<Ipc, ParamReply, ()>,
}

fn open(names: &ServiceNames) -> Result<Ports, String> {
    let node = galfenol_bus::ports::node("galfenold-tuning").map_err(|e| e.to_string())?;
    let (request, reply) = param_services(&node, names).map_err(|e| e.to_string())?;
    let requests = request.subscriber_builder().create().map_err(|e| format!("{}: {e}", names.params_request()))?;
    let replies = reply.publisher_builder().create().map_err(|e| format!("{}: {e}", names.params_reply()))?;
    Ok(Ports { _node: node, requests, replies })
}

/// A request waiting for the loop to take its law.
struct Waiting {
    request_id: u64,
    client_pid: u32,
    generation: u64,
}

/// The tuning state machine (separate from the ports, so that it can be tested without a bus).
pub struct Tuner {
    live: LiveConfig,
    generation: u64,
    history: Vec<Generation>,
    default_fade_ms: f64,
    waiting: Option<Waiting>,
    pub counters: TuningCounters,
    window_start: Instant,
    in_window: u32,
    /// Where a new law's learning update goes (None: it stays inline, as in tests without a loop).
    engines: Option<crate::learning_helper::EngineSender>,
}

/// What a request produced: a reply now, or a law for the loop (the reply when it is taken).
pub enum Outcome {
    Reply {
        status: u32,
        text: String,
    },
    Offer {
        change: Box<LawChange>,
        params: ControlLawParams,
    },
    /// Accepted; no run in progress: the next runs use `params`.
    NextRun {
        params: ControlLawParams,
        text: String,
    },
}

impl Tuner {
    pub fn new(live: LiveConfig, generation: u64, default_fade_ms: f64) -> Self {
        Self {
            live,
            generation,
            history: Vec::new(),
            default_fade_ms,
            waiting: None,
            counters: TuningCounters::default(),
            window_start: Instant::now(),
            in_window: 0,
            engines: None,
        }
    }

    /// New laws' learning updates go to `engines` (the helper thread).
    pub fn with_engines(mut self, engines: crate::learning_helper::EngineSender) -> Self {
        self.engines = Some(engines);
        self
    }

    pub fn generation(&self) -> u64 {
        self.generation
    }

    pub fn live(&self) -> &LiveConfig {
        &self.live
    }

    /// The live set as TOML, with the generation and its history as comments (what `params` shows).
    /// It always fits one reply: the TOML is whole, and only the newest generations that fit are
    /// listed (the daemon's log has every one).
    pub fn describe(&self) -> String {
        let toml = self.live.live_toml();
        let header = format!("# parameter generation {}\n", self.generation);
        // Room for the history, keeping space for the "earlier generations" line.
        let mut room = galfenol_bus::params::PARAM_TEXT_BYTES.saturating_sub(header.len() + toml.len() + 96);
        let mut lines = Vec::new();
        for g in self.history.iter().rev() {
            let line = format!(
                "# generation {} at unix ms {} by uid {} pid {}{}: {}\n",
                g.generation,
                g.unix_ms,
                g.client_uid,
                g.client_pid,
                g.applied_at_tick.map_or(String::new(), |t| format!(", tick {t}")),
                g.changes.join("; ")
            );
            if line.len() > room {
                break;
            }
            room -= line.len();
            lines.push(line);
        }
        let hidden = self.history.len() - lines.len();
        let mut out = header;
        if hidden > 0 {
            out += &format!("# ({hidden} earlier generation(s) not listed: the daemon's log has each)\n");
        }
        lines.iter().rev().for_each(|l| out += l);
        out + &toml
    }

    /// Handle one request. `current_run`: the run in progress (None: between runs); `in_fault`:
    /// the loop is in fault; `config`'s scenarios give the run's reference.
    pub fn handle(&mut self, r: &ParamRequest, current_run: Option<u32>, in_fault: bool, config: &Config) -> Outcome {
        self.counters.requests += 1;
        let refuse = |this: &mut Self, text: String| {
            this.counters.refused += 1;
            Outcome::Reply { status: ParamStatus::REFUSED, text }
        };
        if r.protocol_version != galfenol_bus::PROTOCOL_VERSION {
            self.counters.malformed += 1;
            return refuse(self, format!("protocol {} is not the daemon's {}", r.protocol_version, galfenol_bus::PROTOCOL_VERSION));
        }
        if self.window_start.elapsed() >= Duration::from_secs(1) {
            self.window_start = Instant::now();
            self.in_window = 0;
        }
        self.in_window += 1;
        if self.in_window > MAX_REQUESTS_PER_S {
            self.counters.rate_limited += 1;
            return refuse(self, format!("more than {MAX_REQUESTS_PER_S} requests in a second: try again"));
        }
        let text = match get_text(&r.text, r.len) {
            Ok(t) => t,
            Err(why) => {
                self.counters.malformed += 1;
                return refuse(self, format!("malformed request: {why}"));
            }
        };
        let new = match r.op {
            ParamOp::GET => return Outcome::Reply { status: ParamStatus::APPLIED, text: self.describe() },
            _ if self.waiting.is_some() => return refuse(self, "busy: the previous parameter set is still being applied".into()),
            _ if in_fault => {
                return refuse(
                    self,
                    "in fault: parameters change only while the controller runs (clear the fault first, or wait for the recovery)".into(),
                );
            }
            ParamOp::SET => self.live.set(&text.lines().map(str::trim).filter(|l| !l.is_empty()).map(str::to_owned).collect::<Vec<_>>()),
            ParamOp::APPLY => {
                let (path, body) = match text.split_once('\n') {
                    Some((first, body)) if first.starts_with("# file: ") => (first.trim_start_matches("# file: ").to_owned(), body),
                    _ => ("parameter set".to_owned(), text),
                };
                self.live.apply(std::path::Path::new(&path), body)
            }
            other => {
                self.counters.malformed += 1;
                return refuse(self, format!("unknown operation {other}"));
            }
        };
        let new = match new {
            Ok(n) => n,
            Err(refusals) => return refuse(self, refusals.iter().map(Refusal::to_string).collect::<Vec<_>>().join("\n")),
        };
        let changes = self.live.diff(&new);
        if changes.is_empty() {
            return Outcome::Reply { status: ParamStatus::APPLIED, text: "nothing changes: the set equals the one in effect".into() };
        }
        let params = new.config.controller;
        if params.kind == ControllerKind::Excite && self.live.config.controller.kind != ControllerKind::Excite {
            return refuse(
                self,
                "controller.kind: \"excite\" plays an open-loop excitation; it starts as a run of its own (galfenold --controller excite, or galfenol identify --ipc), never switched into a running loop".into(),
            );
        }
        // The check before anything moves, for the runs to come: a set that would make a
        // scenario need more than the limit (a lower limit, another model) is refused.
        let old = self.live.config.controller;
        if params.model != old.model || params.command_limit_v != old.command_limit_v || params.sample_period_s != old.sample_period_s {
            use galfenol_settings::reference_check::check_scenario;
            for scenario in &config.scenarios {
                let Some(why) = check_scenario(&params, scenario).ok().and_then(|c| c.refusal()) else { continue };
                // Only what this set causes: a scenario that was already refused does not run.
                if check_scenario(&old, scenario).ok().and_then(|c| c.refusal()).is_none() {
                    return refuse(self, format!("with this set, {why}"));
                }
            }
        }
        let fade_ms = if r.fade_ms.is_finite() && r.fade_ms >= 0.0 { r.fade_ms } else { self.default_fade_ms };
        let fade_ticks = (fade_ms * 1e-3 / params.sample_period_s).round() as u64;
        let law = match current_run.and_then(|run| config.scenarios.get(run as usize).map(|s| (run, s))) {
            Some((run, scenario)) => match ControlLaw::new(scenario.law_params(params), scenario.reference.clone()) {
                Ok(mut law) => {
                    if let Some(e) = &self.engines {
                        e.adopt(&mut law);
                    }
                    Some((run, law))
                }
                Err(e) => return refuse(self, format!("the new law cannot be built: {e}")),
            },
            None => None,
        };
        self.generation += 1;
        tracing::info!(
            generation = self.generation,
            uid = r.client_uid,
            pid = r.client_pid,
            "parameter set accepted: {}",
            changes.join("; ")
        );
        self.history.push(Generation {
            generation: self.generation,
            unix_ms: unix_ms(),
            client_uid: r.client_uid,
            client_pid: r.client_pid,
            changes: changes.clone(),
            applied_at_tick: None,
        });
        self.live = new;
        match law {
            Some((run_id, law)) => {
                self.waiting = Some(Waiting { request_id: r.request_id, client_pid: r.client_pid, generation: self.generation });
                let at_tick = if r.at_tick == NO_TICK { None } else { Some(r.at_tick) };
                Outcome::Offer {
                    change: Box::new(LawChange { run_id, generation: self.generation, fade_ticks, law, applied_at: None, at_tick }),
                    params,
                }
            }
            None => Outcome::NextRun {
                params,
                text: format!("generation {}: no run in progress; the next runs use it:\n{}", self.generation, changes.join("\n")),
            },
        }
    }

    /// The loop handed a change back: the reply for its request.
    pub fn taken(&mut self, back: &LawChange) -> Option<(u64, u32, ParamReply)> {
        let waiting = self.waiting.take()?;
        let applied = back.applied_at;
        if let Some(g) = self.history.iter_mut().find(|g| g.generation == waiting.generation) {
            g.applied_at_tick = applied;
        }
        let (status, text) = match applied {
            Some(tick) => (ParamStatus::APPLIED, format!("generation {} took effect at tick {tick}", waiting.generation)),
            None => (ParamStatus::FOR_NEXT_RUN, format!("generation {}: the run ended first; the next runs use it", waiting.generation)),
        };
        let mut reply = blank_reply(waiting.request_id, waiting.client_pid);
        reply.status = status;
        reply.generation = waiting.generation;
        reply.applied_at_tick = applied.unwrap_or(NO_TICK);
        let (len, cut) = put_text(&mut reply.text, &text);
        (reply.len, reply.truncated) = (len, u32::from(cut));
        Some((waiting.request_id, waiting.client_pid, reply))
    }
}

fn blank_reply(request_id: u64, client_pid: u32) -> ParamReply {
    ParamReply {
        protocol_version: galfenol_bus::PROTOCOL_VERSION,
        status: 0,
        request_id,
        client_pid,
        truncated: 0,
        generation: 0,
        applied_at_tick: NO_TICK,
        len: 0,
        _reserved: 0,
        text: [0; galfenol_bus::params::PARAM_TEXT_BYTES],
    }
}

/// Rewrite an accepted set's reply: applied (or kept for the next runs), but the parameter file
/// could not be written (`reason`): "applied, not persisted: <reason>", then what it said.
fn mark_not_persisted(reply: &mut ParamReply, reason: &str) {
    let said = get_text(&reply.text, reply.len).unwrap_or("").to_owned();
    reply.status = ParamStatus::APPLIED_NOT_PERSISTED;
    let (len, cut) = put_text(&mut reply.text, &format!("applied, not persisted: {reason}\n{said}"));
    (reply.len, reply.truncated) = (len, u32::from(cut));
}

/// Tell the status snapshots which controller the live set runs, and what changed last.
fn note_controller(rt: &RtShared, params: ControlLawParams, tuner: &Tuner) {
    let index = galfenol_control::ControllerKind::ALL.iter().position(|k| *k == params.kind).map_or(0, |i| i as u32 + 1);
    rt.live_controller.store(index, Ordering::Relaxed);
    if let (Some(g), Ok(mut last)) = (tuner.history.last(), rt.last_change.lock()) {
        *last = format!("generation {}: {}", g.generation, g.changes.join("; "));
    }
}

/// Run the tuning thread until `done`. `next_runs` gets each accepted parameter set for the runs
/// that start later.
pub fn run(
    setup: TuningSetup,
    config: Config,
    rt: Arc<RtShared>,
    mut slot: TunerSlot,
    mut next_runs: rtrb::Producer<(u64, ControlLawParams)>,
    done: Arc<AtomicBool>,
) {
    let ports = match open(&setup.names) {
        Ok(p) => p,
        Err(e) => {
            tracing::error!("live tuning is not available: {e}");
            return;
        }
    };
    let mut tuner = Tuner::new(setup.live, setup.generation, setup.default_fade_ms).with_engines(setup.engines);
    // Save the accepted set; on failure the reason, for the reply ("applied, not persisted").
    let persist = |tuner: &Tuner| -> Option<String> {
        let path = setup.parameter_file.as_ref()?;
        let e = crate::parameter_file::save(path, tuner.generation(), tuner.live()).err()?;
        tracing::error!("{e}: generation {} is live but will not survive a restart", tuner.generation());
        Some(e.to_string())
    };
    // The request whose set was applied but not saved, and why: its reply (sent when the loop
    // hands the change back) says so.
    let mut not_persisted: Option<(u64, String)> = None;
    let send = |reply: Box<ParamReply>| {
        if let Err(e) = ports.replies.send_copy(*reply) {
            tracing::warn!("sending a parameter reply: {e}");
        }
    };
    while !done.load(Ordering::Acquire) {
        if let Some(back) = slot.collect() {
            if let Some((request_id, _, mut reply)) = tuner.taken(&back) {
                if let Some((_, reason)) = not_persisted.take_if(|(id, _)| *id == request_id) {
                    mark_not_persisted(&mut reply, &reason);
                }
                send(Box::new(reply));
            }
            drop(back); // the old law, freed here
        }
        loop {
            let request = match ports.requests.receive() {
                Ok(Some(s)) => Box::new(*s),
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!("reading parameter requests: {e}");
                    break;
                }
            };
            let run = rt.current_run.load(Ordering::Acquire);
            let current_run = u32::try_from(run).ok();
            let outcome = tuner.handle(&request, current_run, rt.in_fault.load(Ordering::Relaxed), &config);
            let answer = |status: u32, text: &str, generation: u64| {
                let mut reply = Box::new(blank_reply(request.request_id, request.client_pid));
                reply.generation = generation;
                reply.status = status;
                let (len, cut) = put_text(&mut reply.text, text);
                (reply.len, reply.truncated) = (len, u32::from(cut));
                send(reply);
            };
            // An accepted set: the status snapshots, the parameter file and the next runs learn it.
            let accepted = |tuner: &Tuner, params: ControlLawParams, next_runs: &mut rtrb::Producer<(u64, ControlLawParams)>| {
                note_controller(&rt, params, tuner);
                let unsaved = persist(tuner);
                let _ = next_runs.push((tuner.generation(), params));
                unsaved
            };
            match outcome {
                Outcome::Reply { status, text } => {
                    if status == ParamStatus::REFUSED {
                        tracing::warn!(uid = request.client_uid, pid = request.client_pid, "parameter request refused: {text}");
                    }
                    answer(status, &text, tuner.generation());
                }
                Outcome::NextRun { params, text } => match accepted(&tuner, params, &mut next_runs) {
                    None => answer(ParamStatus::FOR_NEXT_RUN, &text, tuner.generation()),
                    Some(reason) => {
                        answer(ParamStatus::APPLIED_NOT_PERSISTED, &format!("applied, not persisted: {reason}\n{text}"), tuner.generation())
                    }
                },
                Outcome::Offer { change, params } => {
                    not_persisted = accepted(&tuner, params, &mut next_runs).map(|reason| (request.request_id, reason));
                    if let Err((e, _)) = slot.offer(change) {
                        // Not expected: `handle` refuses while a change is in flight.
                        tracing::error!("offering the new law: {e}");
                    }
                }
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use galfenol_bus::params::PARAM_TEXT_BYTES;

    fn lab() -> (LiveConfig, Config) {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/default.toml");
        let text = std::fs::read_to_string(&path).unwrap();
        let config = galfenol_settings::parse(&path, &text).unwrap();
        (LiveConfig::new(text, config.clone()), config)
    }

    fn request(op: u32, text: &[u8]) -> Box<ParamRequest> {
        let mut r = Box::new(ParamRequest {
            protocol_version: galfenol_bus::PROTOCOL_VERSION,
            op,
            request_id: 1,
            client_pid: 2,
            client_uid: 3,
            fade_ms: f64::NAN,
            at_tick: NO_TICK,
            len: text.len() as u32,
            via_len: 0,
            via: [0; galfenol_bus::params::VIA_BYTES],
            text: [0; PARAM_TEXT_BYTES],
        });
        r.text[..text.len()].copy_from_slice(text);
        r
    }

    fn refused(o: &Outcome) -> Option<&str> {
        match o {
            Outcome::Reply { status, text } if *status == ParamStatus::REFUSED => Some(text),
            _ => None,
        }
    }

    #[test]
    fn garbage_is_refused_with_a_reason_and_counted_and_changes_nothing() {
        let (live, config) = lab();
        let mut t = Tuner::new(live, 0, 20.0);
        let mut bad_len = request(ParamOp::SET, b"controller.kind=hob");
        bad_len.len = PARAM_TEXT_BYTES as u32 + 1;
        assert!(refused(&t.handle(&bad_len, Some(0), false, &config)).unwrap().contains("beyond"));
        assert!(refused(&t.handle(&request(ParamOp::SET, &[0xff, 0xfe, b'=']), Some(0), false, &config)).unwrap().contains("not UTF-8"));
        assert!(refused(&t.handle(&request(99, b""), Some(0), false, &config)).unwrap().contains("unknown operation"));
        let mut old = request(ParamOp::SET, b"controller.kind=hob");
        old.protocol_version -= 1;
        assert!(refused(&t.handle(&old, Some(0), false, &config)).unwrap().contains("protocol"));
        // Truncated: a key without its value is the file's own error.
        assert!(refused(&t.handle(&request(ParamOp::SET, b"controller.dob.bandwidth_hz="), Some(0), false, &config)).is_some());
        assert!(
            refused(&t.handle(&request(ParamOp::SET, b"controller.dob.bandwidth_hz=true"), Some(0), false, &config))
                .unwrap()
                .contains("bandwidth_hz")
        );
        assert!(
            refused(&t.handle(&request(ParamOp::SET, b"controller.kind=hob"), Some(0), true, &config)).unwrap().starts_with("in fault")
        );
        assert_eq!(t.generation(), 0, "nothing applied");
        assert_eq!(t.counters.malformed, 4);
        assert_eq!(t.counters.refused, 7);
    }

    #[test]
    fn an_accepted_set_becomes_a_law_for_the_run_and_one_at_a_time() {
        let (live, config) = lab();
        let mut t = Tuner::new(live, 0, 20.0);
        let Outcome::Offer { change, params } = t.handle(&request(ParamOp::SET, b"controller.kind=hob\n"), Some(0), false, &config) else {
            panic!("an offer")
        };
        assert_eq!((change.run_id, change.generation, change.fade_ticks), (0, 1, 200));
        assert_eq!(params.kind, galfenol_control::ControllerKind::Hob);
        assert!(refused(&t.handle(&request(ParamOp::SET, b"controller.kind=pid"), Some(0), false, &config)).unwrap().starts_with("busy"));
        let mut back = change;
        back.applied_at = Some(42);
        let (_, _, reply) = t.taken(&back).unwrap();
        assert_eq!((reply.status, reply.generation, reply.applied_at_tick), (ParamStatus::APPLIED, 1, 42));
        // Between runs: for the next runs.
        assert!(matches!(t.handle(&request(ParamOp::SET, b"controller.kind=pid"), None, false, &config), Outcome::NextRun { .. }));
        assert_eq!(t.generation(), 2);
        assert!(t.describe().contains("# generation 1 at unix ms") && t.describe().contains("tick 42"));
    }

    #[test]
    fn a_long_history_still_fits_one_reply_with_the_whole_set() {
        let (live, config) = lab();
        let mut t = Tuner::new(live, 0, 20.0);
        for i in 0..400 {
            let set = format!("controller.dob.bandwidth_hz={}", 300 + i);
            assert!(matches!(t.handle(&request(ParamOp::SET, set.as_bytes()), None, false, &config), Outcome::NextRun { .. }));
            t.window_start = Instant::now() - Duration::from_secs(2);
        }
        let d = t.describe();
        assert!(d.len() <= PARAM_TEXT_BYTES, "{} bytes", d.len());
        assert!(d.starts_with("# parameter generation 400\n# ("), "{d}");
        assert!(d.contains("earlier generation(s) not listed") && d.contains("# generation 400 at unix ms"));
        assert!(d.trim_end().ends_with(&t.live().live_toml().trim_end().to_owned()) && d.contains("bandwidth_hz = 699"));
    }
}
