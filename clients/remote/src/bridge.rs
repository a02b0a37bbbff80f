//! `galfenol bridge export|import`: one side of a zenoh bridge of an instance (the logic is
//! `galfenol-bridge`). Export on the daemon's host, import on the watching host; then `galfenol
//! monitor` and `galfenol record` work on the watching host as they do locally.
//!
//! `--allow-operator-requests` is refused (exit 2, naming it) before anything starts unless the
//! link is loopback-only or mutual TLS with access control.
//!
//! The bridge keeps off the loop's CPU (`--avoid-cpu`, the default layout's CPU 1) before zenoh
//! starts its threads, so they inherit that. It never makes the daemon wait.

use galfenol_bridge::link::{LinkConfig, LinkError};
use galfenol_bridge::{Bridge, BridgeError, Side, Stats};
use galfenol_cli::cli::{BridgeArgs, BridgeSide};
use galfenol_cli::exit::BadInput;
use std::time::Duration;

pub fn run(args: BridgeArgs) -> anyhow::Result<()> {
    let side = match args.side {
        BridgeSide::Export => Side::Export,
        BridgeSide::Import => Side::Import,
    };
    galfenol_bus::ServiceNames::new(&args.link.daemon.instance).map_err(|e| BadInput(format!("--instance: {e}")))?;
    if let Some(path) = &args.link.zenoh_config
        && !path.is_file()
    {
        return Err(BadInput(format!("--zenoh-config {}: no such file", path.display())).into());
    }
    let link = LinkConfig { listen: args.link.listen.clone(), connect: args.link.connect.clone(), file: args.link.zenoh_config.clone() };
    // Checked before anything starts: a bad endpoint or file is bad input, and so are operator
    // requests over a link that is neither loopback-only nor mutual TLS with access control.
    let config = link.zenoh_config().map_err(|e| BadInput(e.to_string()))?;
    if args.link.allow_operator_requests {
        galfenol_bridge::link::operator_requests_allowed(&config)
            .map_err(|why| BadInput(BridgeError::OperatorRequests(why).to_string()))?;
    }
    let pinned = avoid_cpu(&args.link.avoid_cpu)?;
    let interrupted = galfenol_edge::stop_on_signals()?;
    let node = galfenol_bus::ports::node("galfenol-bridge")?;
    let mut bridge =
        Bridge::new(side, &args.link.daemon.instance, &link, args.link.allow_operator_requests, node).map_err(|e| match e {
            BridgeError::Link(LinkError::Open(reason)) => anyhow::anyhow!("cannot open the zenoh session: {reason}"),
            other => other.into(),
        })?;
    println!(
        "galfenol bridge: {} instance \"{}\" (listen {:?}, connect {:?}; zenoh id {}); carrying {}{}; {pinned}",
        match side {
            Side::Export => "exporting",
            Side::Import => "importing",
        },
        args.link.daemon.instance,
        args.link.listen,
        args.link.connect,
        bridge.zenoh_id(),
        routes(&bridge.stats()),
        if args.link.allow_operator_requests { "" } else { " (read-only: operator requests are not carried)" },
    );
    let every = args.report_s.filter(|s| s.is_finite() && *s > 0.0).map(Duration::from_secs_f64);
    bridge.serve(&interrupted, every, |stats| eprintln!("galfenol bridge: {}", summary(stats)))?;
    println!("galfenol bridge: stopped; {}", summary(&bridge.stats()));
    Ok(())
}

fn routes(stats: &Stats) -> String {
    stats.iter().map(|(r, _)| r.key_part()).collect::<Vec<_>>().join(", ")
}

fn summary(stats: &Stats) -> String {
    stats
        .iter()
        .map(|(r, s)| {
            let mut line = format!("{} {}", r.key_part(), s.carried);
            for (n, what) in [
                (s.wrong_size, "of the wrong size"),
                (s.no_service, "with no service here"),
                (s.put_errors, "refused by zenoh"),
                (s.wrong_op, "with an op that does not belong on this key"),
            ] {
                if n > 0 {
                    line += &format!(" ({n} {what})");
                }
            }
            line
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// Keep this process (and the threads it starts later) off CPU `spec` ("none": anywhere).
fn avoid_cpu(spec: &str) -> anyhow::Result<String> {
    if spec == "none" {
        return Ok("on any CPU".into());
    }
    let cpu: usize = spec.parse().map_err(|_| BadInput(format!("--avoid-cpu \"{spec}\": expected a CPU number or none")))?;
    let cpus = galfenol_rt::system::available_cpus();
    if !cpus.contains(&cpu) {
        return Ok(format!("CPU {cpu} is not available to this process: running on any CPU"));
    }
    let others: Vec<usize> = cpus.into_iter().filter(|&c| c != cpu).collect();
    if others.is_empty() {
        return Ok(format!("CPU {cpu} is the only one: sharing it"));
    }
    // SAFETY: a zeroed cpu_set_t is an empty set; CPU_SET and sched_setaffinity only read and
    // write that set.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &c in &others {
            libc::CPU_SET(c, &mut set);
        }
        if libc::sched_setaffinity(0, size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Ok(format!("could not keep off CPU {cpu} ({}): running on any CPU", std::io::Error::last_os_error()));
        }
    }
    Ok(format!("kept off CPU {cpu} (on {others:?})"))
}
