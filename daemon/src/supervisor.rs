//! systemd integration from a helper thread (never the loop thread): READY=1 once real-time set-up
//! and the bus are up, WATCHDOG=1 only while the loop's heartbeat advances (loop health, not thread
//! liveness), STOPPING=1 after the safe state was sent. Without NOTIFY_SOCKET it does nothing.

use crate::helpers::{HelperPlacement, SMALL_STACK_BYTES, spawn_helper};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// Shared with the loop: it bumps `heartbeat` once per tick (one relaxed atomic add, no lock).
#[derive(Debug, Default)]
pub struct Health {
    pub heartbeat: AtomicU64,
    ready: AtomicBool,
    stopping: AtomicBool,
}

pub struct Supervisor {
    pub health: Arc<Health>,
    handle: Option<JoinHandle<()>>,
}

impl Supervisor {
    /// Spawn the supervisor thread (before the loop thread is raised to SCHED_FIFO), placed on
    /// the helper CPUs.
    pub fn spawn(placement: &HelperPlacement) -> std::io::Result<Self> {
        let health = Arc::new(Health::default());
        let h = Arc::clone(&health);
        let handle = spawn_helper("supervisor", placement, SMALL_STACK_BYTES, move || supervise(&h))?;
        Ok(Self { health, handle: Some(handle) })
    }

    /// Real-time set-up and the bus are up: tell systemd.
    pub fn ready(&self) {
        self.health.ready.store(true, Ordering::Release);
    }

    /// The safe state has been sent: tell systemd we are stopping, and wait for the thread.
    pub fn stop(mut self) {
        self.health.stopping.store(true, Ordering::Release);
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

fn supervise(health: &Health) {
    while !health.ready.load(Ordering::Acquire) {
        if health.stopping.load(Ordering::Acquire) {
            notify(&[sd_notify::NotifyState::Stopping]);
            return;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    notify(&[sd_notify::NotifyState::Ready, sd_notify::NotifyState::Status("control loop running")]);
    let watchdog = sd_notify::watchdog_enabled();
    // Ping at half the watchdog period, and only if the loop ticked since the last ping.
    let every = watchdog.map_or(Duration::from_millis(100), |w| (w / 2).max(Duration::from_millis(1)));
    let mut last = health.heartbeat.load(Ordering::Relaxed);
    loop {
        let mut slept = Duration::ZERO;
        while slept < every && !health.stopping.load(Ordering::Acquire) {
            let step = Duration::from_millis(5).min(every - slept);
            std::thread::sleep(step);
            slept += step;
        }
        if health.stopping.load(Ordering::Acquire) {
            notify(&[sd_notify::NotifyState::Stopping]);
            return;
        }
        let beat = health.heartbeat.load(Ordering::Relaxed);
        if watchdog.is_some() && beat != last {
            notify(&[sd_notify::NotifyState::Watchdog]);
        }
        last = beat;
    }
}
