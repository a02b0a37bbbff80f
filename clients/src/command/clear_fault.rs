//! `galfenol clear-fault`: the operator's "clear fault" request, sent on the daemon's parameter
//! service, and the loop's answer. A fault latches: the clear is accepted only while the daemon
//! awaits one (`daemon.on_recovery = "hold"`, or a following-error or clamp fault) and its I/O is
//! healthy; otherwise it is refused with the reason (e.g. "I/O lost since tick …"), and nothing is
//! remembered for later. Exit 0: cleared (the run resumes); 2: refused or not running.

use super::params::request;
use crate::cli::ClearFaultArgs;
use crate::exit::BadInput;
use galfenol_bus::params::{ParamOp, ParamStatus};
use std::process::ExitCode;

pub fn run(args: ClearFaultArgs) -> anyhow::Result<ExitCode> {
    let (reply, text) = request(&args.tune, &crate::cli::ChangeArgs { fade_ms: None, at_tick: None }, ParamOp::CLEAR_FAULT, "")?;
    if reply.status == ParamStatus::REFUSED {
        return Err(BadInput(format!("refused by the daemon: {text}")).into());
    }
    println!("{text}");
    Ok(ExitCode::SUCCESS)
}
