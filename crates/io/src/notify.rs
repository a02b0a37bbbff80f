//! systemd integration of an I/O process, from a helper thread (never the serving thread):
//! READY=1 once the loop serves, WATCHDOG=1 only while the loop's heartbeat advances (loop
//! health, not thread liveness: a stopped, stalled or wedged loop stops the pings and systemd
//! restarts the process), STOPPING=1 when serving ends. It also says what the device's output
//! is doing: a STATUS= line and one log line whenever a run ends or the safe state is applied
//! (`systemctl status` and `journalctl -u` show it). Without NOTIFY_SOCKET it only logs.
//!
//! The serving thread touches [`Health`] with relaxed atomic stores only (no lock, no
//! allocation, no syscall). Spawn the thread before the real-time set-up, so that it inherits
//! neither the serving thread's CPU nor its policy; it puts itself on the normal scheduler in any
//! case (a service started with CPUSchedulingPolicy=fifo).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// Stack of the supervisor thread: a loop around one syscall and a log line.
const STACK_BYTES: usize = 128 * 1024;
/// How often the supervisor looks when systemd asks for no watchdog.
const LOOK_EVERY: Duration = Duration::from_millis(100);

/// Shared by the serving loop (writer) and the supervisor (reader).
#[derive(Debug, Default)]
pub struct Health {
    /// Bumped once per pass of the serving loop.
    heartbeat: AtomicU64,
    /// Runs ended by the daemon (END_OF_RUN, which puts the output at the safe state).
    runs_ended: AtomicU64,
    /// Times the actuation timeout applied the safe state (the daemon went silent).
    safe_state_timeouts: AtomicU64,
    /// The output the device was last told to hold, V (`f64::to_bits`).
    output_v_bits: AtomicU64,
    /// The last output was the safe state.
    output_safe: AtomicBool,
    /// Serving has ended (normally or by an error).
    done: AtomicBool,
}

impl Health {
    /// One pass of the serving loop.
    pub fn beat(&self) {
        self.heartbeat.fetch_add(1, Ordering::Relaxed);
    }

    pub fn heartbeat(&self) -> u64 {
        self.heartbeat.load(Ordering::Relaxed)
    }

    /// The device was told to output `command_v` (a command of a run).
    pub fn output(&self, command_v: f64) {
        self.output_v_bits.store(command_v.to_bits(), Ordering::Relaxed);
        self.output_safe.store(false, Ordering::Relaxed);
    }

    /// The device was told to output the safe state (0 V).
    pub fn safe_state(&self) {
        self.output_v_bits.store(0f64.to_bits(), Ordering::Relaxed);
        self.output_safe.store(true, Ordering::Relaxed);
    }

    /// The contract's counts: runs ended by END_OF_RUN, safe states applied by the timeout.
    pub fn set_counts(&self, runs_ended: u64, safe_state_timeouts: u64) {
        self.runs_ended.store(runs_ended, Ordering::Relaxed);
        self.safe_state_timeouts.store(safe_state_timeouts, Ordering::Relaxed);
    }

    /// Serving has ended: the pings stop for good.
    pub fn end(&self) {
        self.done.store(true, Ordering::Release);
    }

    /// What the output is doing, for STATUS= and the log.
    pub fn status(&self) -> Status {
        Status {
            runs_ended: self.runs_ended.load(Ordering::Relaxed),
            safe_state_timeouts: self.safe_state_timeouts.load(Ordering::Relaxed),
            output_v: f64::from_bits(self.output_v_bits.load(Ordering::Relaxed)),
            output_safe: self.output_safe.load(Ordering::Relaxed),
        }
    }
}

/// A snapshot of [`Health`]'s output side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Status {
    pub runs_ended: u64,
    pub safe_state_timeouts: u64,
    pub output_v: f64,
    pub output_safe: bool,
}

impl std::fmt::Display for Status {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let output = if self.output_safe { "the safe state (0 V)".to_owned() } else { format!("{:+.3} V", self.output_v) };
        write!(f, "serving; output: {output}; runs ended: {}; safe-state timeouts: {}", self.runs_ended, self.safe_state_timeouts)
    }
}

/// The supervisor thread and the health it watches.
pub struct Supervisor {
    pub health: Arc<Health>,
    handle: Option<JoinHandle<()>>,
}

impl Supervisor {
    /// Spawn the supervisor thread (before the serving thread is pinned and raised).
    pub fn spawn() -> std::io::Result<Self> {
        let health = Arc::new(Health::default());
        let h = Arc::clone(&health);
        let handle = std::thread::Builder::new().name("io-supervisor".into()).stack_size(STACK_BYTES).spawn(move || {
            if let Err(e) = galfenol_rt::setup::set_normal() {
                tracing::warn!(thread = "io-supervisor", step = "normal scheduler", "{e}");
            }
            supervise(&h, sd_notify::watchdog_enabled())
        })?;
        Ok(Self { health, handle: Some(handle) })
    }

    /// Serving has ended: wait for the thread (it sends STOPPING=1).
    pub fn stop(mut self) {
        self.health.end();
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

fn notify(state: &[sd_notify::NotifyState]) {
    if let Err(e) = sd_notify::notify(state) {
        tracing::warn!("sd_notify: {e}");
    }
}

/// What the supervisor does when it looks: the pure part of [`supervise`].
#[derive(Debug, Default, PartialEq)]
struct Looked {
    /// READY=1 now (the loop made its first pass).
    ready: bool,
    /// WATCHDOG=1 now (the loop made a pass since the last look).
    ping: bool,
}

/// The decision at one look, from the heartbeat then and at the last look.
#[derive(Debug, Default)]
struct Watch {
    ready: bool,
    last_beat: u64,
}

impl Watch {
    fn look(&mut self, beat: u64) -> Looked {
        let moved = beat != self.last_beat;
        self.last_beat = beat;
        let ready = !self.ready && beat > 0;
        self.ready |= ready;
        // The first look after READY pings too: the loop is serving.
        Looked { ready, ping: self.ready && moved }
    }
}

fn supervise(health: &Health, watchdog: Option<Duration>) {
    // Look every 100 ms (or at half the watchdog period, if shorter); ping only if the loop
    // made a pass since the last look.
    let every = watchdog.map_or(LOOK_EVERY, |w| (w / 2).clamp(Duration::from_millis(1), LOOK_EVERY));
    let mut watch = Watch::default();
    let mut reported = health.status();
    loop {
        let mut slept = Duration::ZERO;
        while slept < every && !health.done.load(Ordering::Acquire) {
            let step = Duration::from_millis(5).min(every - slept);
            std::thread::sleep(step);
            slept += step;
        }
        if health.done.load(Ordering::Acquire) {
            notify(&[sd_notify::NotifyState::Stopping]);
            return;
        }
        let looked = watch.look(health.heartbeat());
        let status = health.status();
        if looked.ready {
            tracing::info!("serving: READY=1 sent to the service manager (if any)");
            notify(&[sd_notify::NotifyState::Ready, sd_notify::NotifyState::Status(&status.to_string())]);
        } else if status != reported {
            notify(&[sd_notify::NotifyState::Status(&status.to_string())]);
        }
        if status.runs_ended != reported.runs_ended || status.safe_state_timeouts != reported.safe_state_timeouts {
            tracing::info!(
                runs_ended = status.runs_ended,
                safe_state_timeouts = status.safe_state_timeouts,
                output_v = status.output_v,
                safe_state = status.output_safe,
                "{}",
                if status.output_safe { "output at the safe state (0 V)" } else { "output follows the daemon's commands" }
            );
        }
        reported = status;
        if watchdog.is_some() && looked.ping {
            notify(&[sd_notify::NotifyState::Watchdog]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ready_after_the_first_pass_and_pings_only_while_the_loop_moves() {
        let mut w = Watch::default();
        assert_eq!(w.look(0), Looked { ready: false, ping: false }, "no pass yet: not ready, no ping");
        assert_eq!(w.look(3), Looked { ready: true, ping: true });
        assert_eq!(w.look(3), Looked { ready: false, ping: false }, "a stopped loop: no ping");
        assert_eq!(w.look(3), Looked { ready: false, ping: false });
        assert_eq!(w.look(4), Looked { ready: false, ping: true }, "it moves again");
    }

    #[test]
    fn the_status_says_what_the_output_does() {
        let h = Health::default();
        h.output(1.25);
        assert_eq!(h.status().to_string(), "serving; output: +1.250 V; runs ended: 0; safe-state timeouts: 0");
        h.safe_state();
        h.set_counts(1, 2);
        assert_eq!(h.status().to_string(), "serving; output: the safe state (0 V); runs ended: 1; safe-state timeouts: 2");
    }
}
