//! `galfenol clear-fault`: send the operator's "clear fault" request to a daemon and report what
//! the daemon's status says afterwards. Exit 0: not (or no longer) in fault; 1: still in fault
//! (e.g. its I/O process is still absent: the clear is remembered and takes effect when it returns).

use crate::cli::ClearFaultArgs;
use crate::exit::BadInput;
use crate::telemetry::Client;
use anyhow::Context;
use galfenol_bus::ServiceNames;
use galfenol_bus::control::{ControlKind, ControlRequest};
use galfenol_bus::telemetry::{FaultCause, StatusFlags};
use std::process::ExitCode;
use std::time::{Duration, Instant};

pub fn run(args: ClearFaultArgs) -> anyhow::Result<ExitCode> {
    if !(args.wait_s.is_finite() && args.wait_s >= 0.0) {
        return Err(BadInput(format!("--wait-s: must be a non-negative number of seconds, got {}", args.wait_s)).into());
    }
    let names = ServiceNames::new(&args.instance).map_err(|e| BadInput(format!("--instance: {e}")))?;
    let not_running = || BadInput(format!("no daemon is running on instance \"{}\"", args.instance));
    let mut client = Client::attach(&args.instance, "galfenol-clear-fault")?.ok_or_else(not_running)?;
    let node = galfenol_bus::ports::node("galfenol-clear-fault-request")?;
    let service = galfenol_bus::ports::control_service_existing(&node, &names)?.ok_or_else(not_running)?;
    let publisher = service.publisher_builder().create().map_err(|e| anyhow::anyhow!("publishing on {}: {e}", names.control()))?;
    let issued_unix_ms = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64);
    publisher
        .send_copy(ControlRequest { protocol_version: galfenol_bus::PROTOCOL_VERSION, kind: ControlKind::CLEAR_FAULT, issued_unix_ms })
        .map_err(|e| anyhow::anyhow!("sending the request: {e}"))
        .context("clear-fault")?;
    println!("clear-fault sent to instance \"{}\"", args.instance);

    // The daemon resumes once its I/O has been healthy for `daemon.recovery_ticks`.
    let deadline = Instant::now() + Duration::from_secs_f64(args.wait_s);
    let mut last: Option<(u32, u32)> = None;
    loop {
        client.poll(|s, _| last = Some((s.flags, s.fault_cause)), |_, _| {})?;
        if let Some((flags, _)) = last
            && flags & StatusFlags::FAULT == 0
        {
            println!("the daemon is not in fault");
            return Ok(ExitCode::SUCCESS);
        }
        if Instant::now() >= deadline {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    match last {
        None => println!("no status from the daemon within {} s", args.wait_s),
        Some((_, cause)) => println!(
            "still in fault ({}): the clear is remembered and takes effect once the I/O has been healthy for daemon.recovery_ticks",
            FaultCause::from_code(cause as u8).map_or("unknown cause", FaultCause::name)
        ),
    }
    Ok(ExitCode::FAILURE)
}
