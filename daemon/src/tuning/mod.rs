//! The tuning thread (DESIGN §11): answers parameter requests from the bus, off the real-time
//! thread, with the pure [`Tuner`] ([`tuner`]); offers each new law to the loop through the law
//! slot and answers with the generation and the tick it took effect at; saves each accepted set;
//! posts clear-fault requests to the loop and words its answer. The next runs get the new
//! parameters through a queue the main thread reads between runs.
//!
//! It may allocate, log and wait; the loop never waits for it.

mod tuner;

pub use tuner::{Budgets, Generation, MAX_HISTORY, MAX_REQUESTS_PER_S, Outcome, Requester, Tuner, TuningCounters, clear_reply};

use crate::law_slot::TunerSlot;
use crate::telemetry::RtShared;
use galfenol_bus::ServiceNames;
use galfenol_bus::params::{ParamReply, ParamRequest, ParamStatus, get_text, param_services};
use galfenol_bus::ports::{BusError, Ipc, port_error};
use galfenol_control::ControlLawParams;
use galfenol_settings::Config;
use galfenol_settings::live::LiveConfig;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use tuner::reply;

/// How long a clear-fault request waits for the loop's answer.
pub const CLEAR_ANSWER_WAIT: Duration = Duration::from_millis(500);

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
    pub engines: crate::feed::LawHelpers,
}

struct Ports {
    _node: iceoryx2::prelude::Node<Ipc>,
    requests: Subscriber<Ipc, ParamRequest, ()>,
    replies: Publisher<Ipc, ParamReply, ()>,
}

fn open(names: &ServiceNames) -> Result<Ports, BusError> {
    let node = galfenol_bus::ports::node("galfenold-tuning")?;
    let (request, reply) = param_services(&node, names)?;
    let requests = request.subscriber_builder().create().map_err(|e| port_error(&names.params_request(), e))?;
    let replies = reply.publisher_builder().create().map_err(|e| port_error(&names.params_reply(), e))?;
    Ok(Ports { _node: node, requests, replies })
}

/// A clear-fault request waiting for the loop's answer.
struct PendingClear {
    request_id: u64,
    client_pid: u32,
    seq: u64,
    deadline: Instant,
    who: String,
}

/// Rewrite an accepted set's reply: applied (or kept for the next runs), but the parameter file
/// could not be written (`reason`): "applied, not persisted: <reason>", then what it said.
fn mark_not_persisted(reply: &mut ParamReply, reason: &str) {
    let said = get_text(&reply.text, reply.len).unwrap_or("").to_owned();
    *reply = ParamReply {
        applied_at_tick: reply.applied_at_tick,
        ..tuner::reply(
            reply.request_id,
            reply.client_pid,
            ParamStatus::APPLIED_NOT_PERSISTED,
            reply.generation,
            &format!("applied, not persisted: {reason}\n{said}"),
        )
    };
}

/// Tell the status snapshots what changed last (the controller running they take from the loop's
/// records).
fn note_change(rt: &RtShared, tuner: &Tuner) {
    if let (Some(g), Ok(mut last)) = (tuner.newest(), rt.last_change.lock()) {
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
    let retire = setup.engines.clone();
    let mut tuner = Tuner::new(setup.live, setup.generation, setup.default_fade_ms).with_engines(setup.engines);
    let mut clear: Option<PendingClear> = None;
    // Save the accepted set; on failure the reason, for the reply ("applied, not persisted").
    let persist = |tuner: &Tuner| -> Option<String> {
        let path = setup.parameter_file.as_ref()?;
        let e = crate::parameter_file::save(path, tuner.generation(), tuner.live()).err()?;
        tracing::error!("{e}: generation {} is live but will not survive a restart", tuner.generation());
        Some(e.to_string())
    };
    let send = |reply: Box<ParamReply>| {
        if let Err(e) = ports.replies.send_copy(*reply) {
            tracing::warn!("sending a parameter reply: {e}");
        }
    };
    // A set the loop settled: once live, the status snapshots, the parameter file and the next
    // runs learn it; its reply (if its client has not had one) says whether it was saved.
    let settle = |settled: tuner::Settled, tuner: &Tuner, next_runs: &mut rtrb::Producer<(u64, ControlLawParams)>| {
        let unsaved = settled.committed.and_then(|params| {
            note_change(&rt, tuner);
            let _ = next_runs.push((tuner.generation(), params));
            persist(tuner)
        });
        if let Some(mut reply) = settled.reply {
            if let Some(reason) = unsaved {
                mark_not_persisted(&mut reply, &reason);
            }
            send(Box::new(reply));
        }
    };
    while !done.load(Ordering::Acquire) {
        if let Some((generation, cause)) = slot.held() {
            settle(tuner.held(generation, cause), &tuner, &mut next_runs);
        }
        if let Some(back) = slot.collect() {
            settle(tuner.taken(&back), &tuner, &mut next_runs);
            // The old law (or the new one, unused), freed here with its learning engine.
            retire.retire(&back.law);
            drop(back);
        }
        loop {
            let (request, from) = match ports.requests.receive() {
                Ok(Some(s)) => {
                    use iceoryx2::prelude::PayloadHeader;
                    let node = s.header().node_id();
                    let pid = node.pid::<Ipc>().ok().and_then(|p| u32::try_from(p.value()).ok());
                    let request = Box::new(*s);
                    let from = Requester::identify(node.value(), pid, &request);
                    (request, from)
                }
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!("reading parameter requests: {e}");
                    break;
                }
            };
            let run = rt.current_run.load(Ordering::Acquire);
            let current_run = u32::try_from(run).ok();
            let outcome = tuner.handle(&request, &from, current_run, &config);
            let answer = |status: u32, text: &str, generation: u64| {
                send(Box::new(reply(request.request_id, request.client_pid, status, generation, text)));
            };
            match outcome {
                Outcome::Reply { status, text } => {
                    if status == ParamStatus::REFUSED {
                        tracing::warn!(by = from.who, "parameter request refused: {text}");
                    }
                    answer(status, &text, tuner.generation());
                }
                Outcome::NextRun(settled) => settle(*settled, &tuner, &mut next_runs),
                Outcome::Offer { change } => {
                    if let Err((e, _)) = slot.offer(change) {
                        // Not expected: `handle` refuses while a change is in flight.
                        tracing::error!("offering the new law: {e}");
                    }
                }
                Outcome::Clear if clear.is_some() => {
                    answer(ParamStatus::REFUSED, "busy: the previous clear-fault is still being answered", tuner.generation());
                }
                Outcome::Clear => {
                    tracing::warn!(by = from.who, "operator clear-fault request");
                    clear = Some(PendingClear {
                        request_id: request.request_id,
                        client_pid: request.client_pid,
                        seq: rt.clear.post(),
                        deadline: Instant::now() + CLEAR_ANSWER_WAIT,
                        who: from.who.clone(),
                    });
                }
            }
        }
        if let Some(pending) = &clear {
            let answered = rt.clear.answer_to(pending.seq);
            if answered.is_some() || Instant::now() >= pending.deadline {
                let in_run = rt.current_run.load(Ordering::Acquire) >= 0;
                let (status, text) = clear_reply(answered, in_run, &config);
                let level_refused = status == ParamStatus::REFUSED;
                if level_refused {
                    tracing::warn!(by = pending.who, "clear-fault refused: {text}");
                } else {
                    tracing::warn!(by = pending.who, "clear-fault accepted: {text}");
                }
                send(Box::new(reply(pending.request_id, pending.client_pid, status, tuner.generation(), &text)));
                clear = None;
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}
