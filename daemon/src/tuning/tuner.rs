//! The tuning state machine, without a bus: a request checked (protocol, rate per client, size,
//! UTF-8), validated by the configuration's own validator (all keys or none), turned into
//! a complete new law for the run in progress (or kept for the next runs), and the reply worded;
//! the history of accepted sets and who made them. Unit-tested here.
//!
//! It never touches a port, a file or the loop: the thread ([`super::run`]) does.

use super::CLEAR_ANSWER_WAIT;
use crate::law_slot::LawChange;
use crate::live::unix_ms;
use galfenol_bus::params::{NO_TICK, ParamOp, ParamReply, ParamRequest, ParamStatus, get_text, put_text};
use galfenol_bus::telemetry::FaultCause;
use galfenol_control::{ControlLaw, ControlLawParams, ControllerKind};
use galfenol_settings::Config;
use galfenol_settings::live::{LiveConfig, Refusal};
use std::time::{Duration, Instant};

/// Requests handled per second from one client (one publishing node) at most; the rest of its
/// requests are refused (and counted). Each client has its own budget, so a flood from one
/// never starves another (the transport gives each publisher its own queue, too).
pub const MAX_REQUESTS_PER_S: u32 = 50;

/// Generations kept for `params` (older ones are in the daemon's log).
pub const MAX_HISTORY: usize = 256;

/// Who sent a request, as the daemon identified it (never what the request says about itself).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Requester {
    /// Whose budget the request spends: the publishing process (its pid, or its node where the
    /// pid is unknown) and the forwarded client it asks for (`via`). A process that opens a new
    /// node per request still has one budget; each Foxglove peer or remote host behind a
    /// forwarding process has its own.
    pub node: u128,
    /// `uid 1000 pid 4242 (galfenol)`, with ` for foxglove 192.0.2.7:51234` when a forwarding
    /// process of the deployment asked on someone's behalf.
    pub who: String,
}

impl Requester {
    /// The requester of a request published by node `node` whose process is `pid` (from iceoryx2's
    /// node id of the sample), as the kernel reports it: the real uid and the command name from
    /// `/proc/<pid>/status` and `/proc/<pid>/comm`. The request's own `client_uid`/`client_pid`
    /// are ignored; its `via` (set by a forwarding process) is quoted, escaped.
    pub fn identify(node: u128, pid: Option<u32>, request: &ParamRequest) -> Self {
        let mut who = match pid {
            None => "an unidentified publisher".to_owned(),
            Some(pid) => {
                let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok();
                let uid = status.as_deref().and_then(|s| {
                    s.lines().find_map(|l| l.strip_prefix("Uid:")).and_then(|v| v.split_whitespace().next()).map(str::to_owned)
                });
                let comm = std::fs::read_to_string(format!("/proc/{pid}/comm")).map(|c| c.trim().escape_default().to_string());
                match (uid, comm) {
                    (Some(uid), Ok(comm)) => format!("uid {uid} pid {pid} ({comm})"),
                    _ => format!("pid {pid} (exited)"),
                }
            }
        };
        if let Ok(via) = get_text(&request.via, request.via_len)
            && !via.is_empty()
        {
            who += &format!(" for {}", via.escape_default());
        }
        let node = {
            use std::hash::{Hash, Hasher};
            let mut h = std::collections::hash_map::DefaultHasher::new();
            pid.map_or(node, u128::from).hash(&mut h);
            get_text(&request.via, request.via_len).unwrap_or("").hash(&mut h);
            u128::from(h.finish())
        };
        Self { node, who }
    }

    /// A requester for tests: node `node`, named `who`.
    pub fn named(node: u128, who: &str) -> Self {
        Self { node, who: who.to_owned() }
    }
}

/// Each client's request budget: at most [`MAX_REQUESTS_PER_S`] in a one-second window, per
/// [`Requester::node`] (publishing process and forwarded client); a bounded table (the least recently seen client is forgotten beyond it).
#[derive(Debug, Default)]
pub struct Budgets {
    clients: Vec<(u128, Instant, u32)>,
}

impl Budgets {
    const CLIENTS: usize = 4 * galfenol_bus::params::MAX_TUNING_CLIENTS;

    /// Whether `client` may have one more request at `now`.
    pub fn admit(&mut self, client: u128, now: Instant) -> bool {
        let at = match self.clients.iter().position(|(c, _, _)| *c == client) {
            Some(i) => i,
            None => {
                if self.clients.len() >= Self::CLIENTS {
                    let oldest = self.clients.iter().enumerate().min_by_key(|(_, (_, t, _))| *t).map_or(0, |(i, _)| i);
                    self.clients.swap_remove(oldest);
                }
                self.clients.push((client, now, 0));
                self.clients.len() - 1
            }
        };
        let (_, start, n) = &mut self.clients[at];
        if now.saturating_duration_since(*start) >= Duration::from_secs(1) {
            (*start, *n) = (now, 0);
        }
        *n += 1;
        *n <= MAX_REQUESTS_PER_S
    }
}

/// One applied parameter set.
#[derive(Debug, Clone)]
pub struct Generation {
    pub generation: u64,
    pub unix_ms: u64,
    /// Who applied it ([`Requester::who`]).
    pub by: String,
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

/// A request waiting for the loop to take its law.
struct Waiting {
    request_id: u64,
    client_pid: u32,
    generation: u64,
    /// Its client already had its reply (a set accepted during a latched fault).
    replied: bool,
    /// The set, until the loop takes it (or keeps it for a clear): only then does it become the
    /// live one. The loop may hand it back declined (it was in a fault that ends by itself), and
    /// then nothing changed.
    pending: Option<Pending>,
    /// The tick it was asked for (None: the next one the controller runs).
    at_tick: Option<u64>,
}

/// An accepted set not yet in effect.
struct Pending {
    live: LiveConfig,
    record: Generation,
    params: ControlLawParams,
}

/// What the loop's answer to an offered law settles.
#[derive(Debug, Default)]
pub struct Settled {
    /// The reply to send, if its client has not had one.
    pub reply: Option<ParamReply>,
    /// The set became the live one: save it, and the next runs use these parameters.
    pub committed: Option<ControlLawParams>,
}

/// The tuning state machine (separate from the ports, so that it can be tested without a bus).
pub struct Tuner {
    live: LiveConfig,
    generation: u64,
    history: std::collections::VecDeque<Generation>,
    /// Generations dropped from `history` (beyond [`MAX_HISTORY`]).
    forgotten: u64,
    default_fade_ms: f64,
    waiting: Option<Waiting>,
    pub counters: TuningCounters,
    budgets: Budgets,
    /// Where a new law's learning update goes (None: it stays inline, as in tests without a loop).
    engines: Option<crate::feed::LawHelpers>,
}

/// What a request produced: a reply now, or a law for the loop (the reply when it is taken).
pub enum Outcome {
    Reply {
        status: u32,
        text: String,
    },
    /// For the loop: the set becomes the live one when the loop takes the law (or keeps it for
    /// a clear), and the reply goes then ([`Tuner::taken`], [`Tuner::held`]).
    Offer {
        change: Box<LawChange>,
    },
    /// Accepted; no run in progress: the set is live and settled at once (its reply, and its
    /// parameters for the next runs), as a set the loop takes is settled later.
    NextRun(Box<Settled>),
    /// An operator's clear-fault: for the loop to answer.
    Clear,
}

impl Tuner {
    pub fn new(live: LiveConfig, generation: u64, default_fade_ms: f64) -> Self {
        Self {
            live,
            generation,
            history: std::collections::VecDeque::new(),
            forgotten: 0,
            default_fade_ms,
            waiting: None,
            counters: TuningCounters::default(),
            budgets: Budgets::default(),
            engines: None,
        }
    }

    /// New laws' learning updates and prediction copies go to `engines` (the helper threads).
    pub fn with_engines(mut self, engines: crate::feed::LawHelpers) -> Self {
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
                "# generation {} at unix ms {} by {}{}: {}\n",
                g.generation,
                g.unix_ms,
                g.by,
                g.applied_at_tick.map_or(String::new(), |t| format!(", tick {t}")),
                g.changes.join("; ")
            );
            if line.len() > room {
                break;
            }
            room -= line.len();
            lines.push(line);
        }
        let hidden = self.forgotten + (self.history.len() - lines.len()) as u64;
        let mut out = header;
        // A set the loop has not taken yet: not in effect, and shown so.
        if let Some(w) = &self.waiting
            && let Some(p) = &w.pending
        {
            let line = format!(
                "# generation {} pending: offered to the loop, not in effect yet{}: {}\n",
                w.generation,
                w.at_tick.map_or(String::new(), |t| format!(" (at tick {t})")),
                p.record.changes.join("; ")
            );
            if line.len() <= room {
                out += &line;
            }
        }
        if hidden > 0 {
            out += &format!("# ({hidden} earlier generation(s) not listed: the daemon's log has each)\n");
        }
        lines.iter().rev().for_each(|l| out += l);
        out + &toml
    }

    /// Handle one request from `from`. `current_run`: the run in progress (None: between runs);
    /// `config`'s scenarios give the run's reference. Whether the loop can take a law (it may be
    /// in fault) is the loop's to say: see [`Tuner::taken`].
    pub fn handle(&mut self, r: &ParamRequest, from: &Requester, current_run: Option<u32>, config: &Config) -> Outcome {
        self.handle_at(r, from, current_run, config, Instant::now())
    }

    /// [`Tuner::handle`] at time `now` (the budgets' clock).
    pub fn handle_at(&mut self, r: &ParamRequest, from: &Requester, current_run: Option<u32>, config: &Config, now: Instant) -> Outcome {
        self.counters.requests += 1;
        let refuse = |this: &mut Self, text: String| {
            this.counters.refused += 1;
            Outcome::Reply { status: ParamStatus::REFUSED, text }
        };
        if r.protocol_version != galfenol_bus::PROTOCOL_VERSION {
            self.counters.malformed += 1;
            return refuse(self, format!("protocol {} is not the daemon's {}", r.protocol_version, galfenol_bus::PROTOCOL_VERSION));
        }
        if !self.budgets.admit(from.node, now) {
            self.counters.rate_limited += 1;
            return refuse(self, format!("more than {MAX_REQUESTS_PER_S} requests in a second from this client: try again"));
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
            ParamOp::CLEAR_FAULT => return Outcome::Clear,
            _ if self.waiting.is_some() => return refuse(self, "busy: the previous parameter set is still being applied".into()),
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
        let scenario = current_run.and_then(|run| config.scenarios.get(run as usize).map(|s| (run, s)));
        // A tick the run never reaches would hold the law slot, and every later set, for good
        // (a `--forever` daemon repeats the run under the same id).
        if let Some((_, s)) = scenario
            && r.at_tick != NO_TICK
            && r.at_tick >= s.ticks
        {
            return refuse(
                self,
                format!("at tick {}: the run in progress ends at tick {} (scenario \"{}\")", r.at_tick, s.ticks - 1, s.name),
            );
        }
        let law = match scenario {
            Some((run, scenario)) => match ControlLaw::new(scenario.law_params(params), scenario.reference.clone()) {
                Ok(mut law) => {
                    if let Some(e) = &self.engines {
                        e.adopt(run, self.generation + 1, &mut law);
                    }
                    Some((run, law))
                }
                Err(e) => return refuse(self, format!("the new law cannot be built: {e}")),
            },
            None => None,
        };
        let record =
            Generation { generation: self.generation + 1, unix_ms: unix_ms(), by: from.who.clone(), changes, applied_at_tick: None };
        let pending = Pending { live: new, record, params };
        match law {
            Some((run_id, law)) => {
                let generation = self.generation + 1;
                self.waiting = Some(Waiting {
                    request_id: r.request_id,
                    client_pid: r.client_pid,
                    generation,
                    replied: false,
                    pending: Some(pending),
                    at_tick: (r.at_tick != NO_TICK).then_some(r.at_tick),
                });
                let at_tick = (r.at_tick != NO_TICK).then_some(r.at_tick);
                Outcome::Offer { change: Box::new(LawChange::new(run_id, generation, fade_ticks, law, at_tick)) }
            }
            None => {
                let text = format!(
                    "generation {}: no run in progress; the next runs use it:\n{}",
                    pending.record.generation,
                    pending.record.changes.join("\n")
                );
                let params = self.commit(pending);
                let reply = reply(r.request_id, r.client_pid, ParamStatus::FOR_NEXT_RUN, self.generation, &text);
                Outcome::NextRun(Box::new(Settled { reply: Some(reply), committed: Some(params) }))
            }
        }
    }

    /// Make a pending set the live one; its parameters, for the next runs.
    fn commit(&mut self, p: Pending) -> ControlLawParams {
        self.generation = p.record.generation;
        tracing::info!(generation = self.generation, by = p.record.by, "parameter set accepted: {}", p.record.changes.join("; "));
        if self.history.len() >= MAX_HISTORY {
            self.history.pop_front();
            self.forgotten += 1;
        }
        self.history.push_back(p.record);
        self.live = p.live;
        p.params
    }

    /// The loop handed a change back: applied (the set is live), unapplied because the run ended
    /// (the set is live for the next runs), or declined in a fault (nothing changed: the client
    /// hears why).
    pub fn taken(&mut self, back: &LawChange) -> Settled {
        let Some(mut waiting) = self.waiting.take() else { return Settled::default() };
        if let Some(cause) = back.declined
            && let Some(pending) = waiting.pending.take()
        {
            self.counters.refused += 1;
            let text = format!(
                "in fault ({}): parameters change only while the controller runs (wait for the recovery, or clear the fault first); nothing changed: {}",
                cause.name(),
                pending.record.changes.join("; ")
            );
            tracing::warn!(by = pending.record.by, "parameter set refused by the loop: {text}");
            return Settled {
                reply: Some(reply(waiting.request_id, waiting.client_pid, ParamStatus::REFUSED, self.generation, &text)),
                committed: None,
            };
        }
        let committed = waiting.pending.take().map(|p| self.commit(p));
        let applied = back.applied_at;
        if let Some(g) = self.history.iter_mut().find(|g| g.generation == waiting.generation) {
            g.applied_at_tick = applied;
        }
        if waiting.replied {
            return Settled { reply: None, committed };
        }
        let (status, text) = match applied {
            Some(tick) => (ParamStatus::APPLIED, format!("generation {} took effect at tick {tick}", waiting.generation)),
            None => (ParamStatus::FOR_NEXT_RUN, format!("generation {}: the run ended first; the next runs use it", waiting.generation)),
        };
        let mut reply = reply(waiting.request_id, waiting.client_pid, status, waiting.generation, &text);
        reply.applied_at_tick = applied.unwrap_or(NO_TICK);
        Settled { reply: Some(reply), committed }
    }

    /// The loop says it keeps the law of `generation` waiting for the clear of its latched fault
    /// (`cause`): the set is live now (the operator corrects the law before clearing), and its
    /// client hears so at once.
    pub fn held(&mut self, generation: u64, cause: FaultCause) -> Settled {
        let Some(waiting) = self.waiting.as_mut().filter(|w| w.generation == generation && !w.replied) else {
            return Settled::default();
        };
        waiting.replied = true;
        let (request_id, client_pid) = (waiting.request_id, waiting.client_pid);
        let Some(pending) = waiting.pending.take() else { return Settled::default() };
        let changes = pending.record.changes.join("\n");
        let committed = Some(self.commit(pending));
        let text = format!(
            "generation {generation} accepted: the loop is in fault ({}); the new law takes effect when the fault is cleared (galfenol clear-fault):\n{changes}",
            cause.name()
        );
        Settled { reply: Some(reply(request_id, client_pid, ParamStatus::APPLIED, generation, &text)), committed }
    }

    /// The newest accepted set, if any.
    pub fn newest(&self) -> Option<&Generation> {
        self.history.back()
    }
}

/// The reply to request `request_id` of `client_pid`: `status`, `generation` and `text` (cut to
/// the field, and flagged when cut). Every reply the daemon sends is built here.
pub fn reply(request_id: u64, client_pid: u32, status: u32, generation: u64, text: &str) -> ParamReply {
    let mut reply = ParamReply {
        protocol_version: galfenol_bus::PROTOCOL_VERSION,
        status,
        request_id,
        client_pid,
        truncated: 0,
        generation,
        applied_at_tick: NO_TICK,
        len: 0,
        _reserved: 0,
        text: [0; galfenol_bus::params::PARAM_TEXT_BYTES],
    };
    let (len, cut) = put_text(&mut reply.text, text);
    (reply.len, reply.truncated) = (len, u32::from(cut));
    reply
}

/// The reply to a clear-fault: the loop's answer in words (None: it did not answer in time;
/// `in_run`: a run was in progress).
pub fn clear_reply(answered: Option<crate::clear_request::Answered>, in_run: bool, config: &Config) -> (u32, String) {
    use crate::fault_state::ClearAnswer;
    let period_s = config.sample_period_s();
    let recovery_ticks = config.daemon.recovery_ticks;
    match answered {
        None if in_run => (ParamStatus::REFUSED, format!("the loop did not answer within {} ms", CLEAR_ANSWER_WAIT.as_millis())),
        None => (ParamStatus::REFUSED, "not in fault: no run in progress, nothing to clear".into()),
        Some(a) => match a.answer {
            ClearAnswer::Accepted => (
                ParamStatus::APPLIED,
                format!("cleared at tick {}: the run resumes (observers start afresh, the command limit ramps up from 0 V)", a.tick),
            ),
            ClearAnswer::NotInFault => (ParamStatus::REFUSED, "not in fault: nothing to clear".into()),
            ClearAnswer::ResumesByItself => (
                ParamStatus::REFUSED,
                "this fault ends by itself once the I/O is healthy (daemon.on_recovery = \"resume\"): nothing to clear".into(),
            ),
            ClearAnswer::IoUnhealthy { last_bad_tick } => {
                let ago = a.tick.saturating_sub(last_bad_tick);
                (
                    ParamStatus::REFUSED,
                    format!(
                        "I/O lost since tick {last_bad_tick} (the last missing or bad sample, {ago} ticks = {:.1} ms ago): a clear is accepted once {recovery_ticks} good samples came in a row (daemon.recovery_ticks); send it again then (it is not remembered)",
                        ago as f64 * period_s * 1e3
                    ),
                )
            }
        },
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

    fn me() -> Requester {
        Requester::named(7, "uid 0 pid 1 (test)")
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
        assert!(refused(&t.handle(&bad_len, &me(), Some(0), &config)).unwrap().contains("beyond"));
        assert!(refused(&t.handle(&request(ParamOp::SET, &[0xff, 0xfe, b'=']), &me(), Some(0), &config)).unwrap().contains("not UTF-8"));
        assert!(refused(&t.handle(&request(99, b""), &me(), Some(0), &config)).unwrap().contains("unknown operation"));
        let mut old = request(ParamOp::SET, b"controller.kind=hob");
        old.protocol_version -= 1;
        assert!(refused(&t.handle(&old, &me(), Some(0), &config)).unwrap().contains("protocol"));
        // Truncated: a key without its value is the file's own error.
        assert!(refused(&t.handle(&request(ParamOp::SET, b"controller.dob.bandwidth_hz="), &me(), Some(0), &config)).is_some());
        assert!(
            refused(&t.handle(&request(ParamOp::SET, b"controller.dob.bandwidth_hz=true"), &me(), Some(0), &config))
                .unwrap()
                .contains("bandwidth_hz")
        );
        assert_eq!(t.generation(), 0, "nothing applied");
        assert_eq!(t.counters.malformed, 4);
        assert_eq!(t.counters.refused, 6);
    }

    #[test]
    fn an_accepted_set_becomes_a_law_for_the_run_and_one_at_a_time() {
        let (live, config) = lab();
        let mut t = Tuner::new(live, 0, 20.0);
        let Outcome::Offer { change } = t.handle(&request(ParamOp::SET, b"controller.kind=hob\n"), &me(), Some(0), &config) else {
            panic!("an offer")
        };
        assert_eq!((change.run_id, change.generation, change.fade_ticks), (0, 1, 200));
        assert_eq!(change.law.params().kind, galfenol_control::ControllerKind::Hob);
        assert!(refused(&t.handle(&request(ParamOp::SET, b"controller.kind=pid"), &me(), Some(0), &config)).unwrap().starts_with("busy"));
        assert_eq!(t.generation(), 0, "live only once the loop takes it");
        let shown = t.describe();
        assert!(shown.starts_with("# parameter generation 0\n# generation 1 pending: offered to the loop"), "{shown}");
        assert!(shown.contains("kind = \"hobdob\""), "the set in effect: {shown}");
        let mut back = change;
        back.applied_at = Some(42);
        let settled = t.taken(&back);
        let reply = settled.reply.unwrap();
        assert_eq!((reply.status, reply.generation, reply.applied_at_tick), (ParamStatus::APPLIED, 1, 42));
        assert_eq!(settled.committed.map(|p| p.kind), Some(galfenol_control::ControllerKind::Hob));
        assert_eq!(t.generation(), 1);
        // Between runs: for the next runs.
        assert!(matches!(t.handle(&request(ParamOp::SET, b"controller.kind=pid"), &me(), None, &config), Outcome::NextRun(_)));
        assert_eq!(t.generation(), 2);
        assert!(t.describe().contains("# generation 1 at unix ms") && t.describe().contains("tick 42"));
    }

    #[test]
    fn the_loop_decides_in_fault_and_a_declined_set_changes_nothing() {
        let (live, config) = lab();
        let before = live.live_toml();
        let mut t = Tuner::new(live, 0, 20.0);
        // An I/O fault: the loop hands the law back declined; nothing changed, the client hears why.
        let Outcome::Offer { mut change } = t.handle(&request(ParamOp::SET, b"controller.kind=hob"), &me(), Some(0), &config) else {
            panic!("an offer")
        };
        change.declined = Some(FaultCause::IoLost);
        let settled = t.taken(&change);
        let reply = settled.reply.expect("a reply");
        let text = get_text(&reply.text, reply.len).unwrap();
        assert_eq!(reply.status, ParamStatus::REFUSED);
        assert!(text.starts_with("in fault (I/O process lost)") && text.contains("controller.kind"), "{text}");
        assert!(settled.committed.is_none());
        assert_eq!((t.generation(), t.live().live_toml(), t.history.len()), (0, before.clone(), 0), "rolled back");
        assert_eq!(t.counters.refused, 1);
        // A latched fault: the loop keeps the law for the clear; the set is live and answered now,
        // and the later hand-back (applied at the clear) sends nothing more.
        let Outcome::Offer { mut change } = t.handle(&request(ParamOp::SET, b"controller.kind=hob"), &me(), Some(0), &config) else {
            panic!("the slot is free again")
        };
        assert!(t.held(7, FaultCause::FollowingError).reply.is_none(), "another generation's notice");
        let settled = t.held(1, FaultCause::FollowingError);
        let reply = settled.reply.expect("answered at once");
        assert_eq!((reply.status, reply.generation), (ParamStatus::APPLIED, 1));
        assert!(get_text(&reply.text, reply.len).unwrap().contains("takes effect when the fault is cleared"));
        assert!(settled.committed.is_some() && t.generation() == 1 && t.live().live_toml() != before);
        assert!(t.held(1, FaultCause::FollowingError).reply.is_none(), "said once");
        change.applied_at = Some(900);
        let settled = t.taken(&change);
        assert!(settled.reply.is_none() && settled.committed.is_none());
        assert!(t.describe().contains("tick 900"));
    }

    #[test]
    fn a_set_for_a_tick_the_run_never_reaches_is_refused() {
        let (live, config) = lab();
        let mut t = Tuner::new(live, 0, 20.0);
        let ticks = config.scenarios[0].ticks;
        let mut late = request(ParamOp::SET, b"controller.kind=hob");
        late.at_tick = ticks;
        let why = refused(&t.handle(&late, &me(), Some(0), &config)).expect("refused").to_owned();
        assert!(why.contains(&format!("ends at tick {}", ticks - 1)), "{why}");
        assert_eq!(t.generation(), 0, "nothing applied");
        late.at_tick = ticks - 1;
        assert!(matches!(t.handle(&late, &me(), Some(0), &config), Outcome::Offer { .. }), "its last tick is fine");
    }

    #[test]
    fn a_long_history_still_fits_one_reply_with_the_whole_set() {
        let (live, config) = lab();
        let mut t = Tuner::new(live, 0, 20.0);
        let start = Instant::now();
        for i in 0..400 {
            let set = format!("controller.dob.bandwidth_hz={}", 300 + i);
            // One a second: within the client's budget.
            let at = start + Duration::from_secs(i);
            assert!(matches!(t.handle_at(&request(ParamOp::SET, set.as_bytes()), &me(), None, &config, at), Outcome::NextRun(_)));
        }
        assert_eq!(t.history.len(), MAX_HISTORY, "the history is bounded");
        assert_eq!(t.forgotten, 400 - MAX_HISTORY as u64);
        let d = t.describe();
        assert!(d.len() <= PARAM_TEXT_BYTES, "{} bytes", d.len());
        assert!(d.starts_with("# parameter generation 400\n# ("), "{d}");
        assert!(d.contains("earlier generation(s) not listed") && d.contains("# generation 400 at unix ms"));
        assert!(d.trim_end().ends_with(&t.live().live_toml().trim_end().to_owned()) && d.contains("bandwidth_hz = 699"));
    }

    #[test]
    fn each_client_has_its_own_budget() {
        let (live, config) = lab();
        let mut t = Tuner::new(live, 0, 20.0);
        let start = Instant::now();
        let (flood, other) = (Requester::named(1, "flood"), Requester::named(2, "other"));
        let get = request(ParamOp::GET, b"");
        for _ in 0..MAX_REQUESTS_PER_S {
            assert!(refused(&t.handle_at(&get, &flood, None, &config, start)).is_none());
        }
        let e = t.handle_at(&get, &flood, None, &config, start + Duration::from_millis(999));
        assert!(refused(&e).unwrap().contains("from this client"), "the 51st in the second is refused");
        assert_eq!(t.counters.rate_limited, 1);
        assert!(refused(&t.handle_at(&get, &other, None, &config, start)).is_none(), "another client is served");
        assert!(refused(&t.handle_at(&get, &flood, None, &config, start + Duration::from_secs(1))).is_none(), "a new second");
        // The table of clients is bounded: many one-off clients never grow it.
        for c in 100..10_000u128 {
            t.handle_at(&get, &Requester::named(c, "x"), None, &config, start);
        }
        assert!(t.budgets.clients.len() <= Budgets::CLIENTS);
    }

    #[test]
    fn a_set_is_attributed_to_the_identified_publisher_never_to_what_it_says() {
        let (live, config) = lab();
        let mut t = Tuner::new(live, 0, 20.0);
        let mut r = request(ParamOp::SET, b"controller.kind=hob");
        (r.client_uid, r.client_pid) = (4242, 4242);
        let via = "foxglove 192.0.2.7:51234\n# generation 9 by uid 0";
        let (len, _) = put_text(&mut r.via, via);
        r.via_len = len;
        let from = Requester::identify(5, Some(std::process::id()), &r);
        assert!(from.who.starts_with(&format!("uid {} pid {} (", galfenol_rt::system::euid(), std::process::id())), "{}", from.who);
        assert!(from.who.contains(" for foxglove 192.0.2.7:51234\\n# generation"), "escaped: {}", from.who);
        assert!(!from.who.contains("4242"));
        assert!(matches!(t.handle(&r, &from, None, &config), Outcome::NextRun(_)));
        let d = t.describe();
        let line = d.lines().find(|l| l.starts_with("# generation 1 ")).unwrap();
        assert!(line.contains(&format!("by {}", from.who)) && !d.contains("\n# generation 9"), "{d}");
        assert_eq!(Requester::identify(5, Some(u32::MAX - 1), &request(ParamOp::GET, b"")).who, format!("pid {} (exited)", u32::MAX - 1));
    }

    #[test]
    fn a_process_has_one_budget_whatever_its_nodes_and_each_forwarded_client_its_own() {
        let me = Some(std::process::id());
        let plain = request(ParamOp::GET, b"");
        assert_eq!(Requester::identify(1, me, &plain).node, Requester::identify(2, me, &plain).node, "a new node per request");
        let mut a = request(ParamOp::GET, b"");
        a.via_len = put_text(&mut a.via, "foxglove 192.0.2.7:51234").0;
        let mut b = request(ParamOp::GET, b"");
        b.via_len = put_text(&mut b.via, "foxglove 192.0.2.8:40000").0;
        let (ka, kb) = (Requester::identify(1, me, &a).node, Requester::identify(1, me, &b).node);
        assert!(ka != kb && ka != Requester::identify(1, me, &plain).node, "one budget per forwarded client");
        // Without a pid, the node is the client.
        assert_ne!(Requester::identify(1, None, &plain).node, Requester::identify(2, None, &plain).node);
        let mut budgets = Budgets::default();
        let now = Instant::now();
        let admitted =
            (0..3 * MAX_REQUESTS_PER_S).filter(|i| budgets.admit(Requester::identify(u128::from(*i), me, &plain).node, now)).count();
        assert_eq!(admitted, MAX_REQUESTS_PER_S as usize, "new nodes do not buy a new budget");
    }

    #[test]
    fn a_clear_goes_to_the_loop_and_its_answer_is_worded() {
        use crate::clear_request::Answered;
        use crate::fault_state::ClearAnswer;
        let (live, config) = lab();
        let mut t = Tuner::new(live, 0, 20.0);
        assert!(matches!(t.handle(&request(ParamOp::CLEAR_FAULT, b""), &me(), Some(0), &config), Outcome::Clear));
        let (status, text) =
            clear_reply(Some(Answered { answer: ClearAnswer::IoUnhealthy { last_bad_tick: 1000 }, tick: 1500 }), true, &config);
        assert_eq!(status, ParamStatus::REFUSED);
        assert!(
            text.starts_with("I/O lost since tick 1000") && text.contains("500 ticks = 50.0 ms ago") && text.contains("not remembered"),
            "{text}"
        );
        assert_eq!(clear_reply(Some(Answered { answer: ClearAnswer::Accepted, tick: 7 }), true, &config).0, ParamStatus::APPLIED);
        assert!(clear_reply(None, false, &config).1.contains("no run in progress"));
        assert!(clear_reply(None, true, &config).1.contains("did not answer"));
        assert!(clear_reply(Some(Answered { answer: ClearAnswer::ResumesByItself, tick: 7 }), true, &config).1.contains("ends by itself"));
    }
}
