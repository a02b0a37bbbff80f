//! The I/O watcher: a non-real-time thread that holds a pidfd on the I/O process the loop talks to
//! and raises a flag the moment that process exits, so that the loop faults within a tick of a
//! SIGKILL instead of waiting for `daemon.max_consecutive_misses` missing samples.
//!
//! The loop only stores and loads atomics here; it never waits for this thread.

use crate::helpers::{HelperPlacement, SMALL_STACK_BYTES, spawn_helper};
use galfenol_rt::process::{ProcessHandle, WatchError};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::time::Duration;

/// What the loop and the watcher share.
#[derive(Debug, Default)]
pub struct IoWatch {
    /// The I/O process the loop currently hears from (0: none known).
    pub watched_pid: AtomicU32,
    /// The last watched PID seen to exit (0: none).
    pub exited_pid: AtomicU32,
}

impl IoWatch {
    /// Loop side: the samples come from `pid` (0: unknown). Cheap when unchanged.
    #[inline]
    pub fn hear_from(&self, pid: u32) {
        if self.watched_pid.load(Ordering::Relaxed) != pid {
            self.watched_pid.store(pid, Ordering::Release);
        }
    }

    /// Loop side: has the process we hear from exited?
    #[inline]
    pub fn exited(&self, pid: u32) -> bool {
        pid != 0 && self.exited_pid.load(Ordering::Acquire) == pid
    }
}

/// Woken within microseconds by the exit; nice −10 keeps batch load on the helper CPU from delaying it.
pub const NICE: i32 = -10;

/// Spawn the watcher (placed with nice [`NICE`]); it ends when `done` is set.
pub fn spawn(watch: Arc<IoWatch>, done: Arc<AtomicBool>, placement: &HelperPlacement) -> std::io::Result<std::thread::JoinHandle<()>> {
    spawn_helper("io-watch", placement, SMALL_STACK_BYTES, move || {
        let mut handle: Option<ProcessHandle> = None;
        let mut unwatchable = 0u32;
        while !done.load(Ordering::Relaxed) {
            let pid = watch.watched_pid.load(Ordering::Acquire);
            if handle.as_ref().map(ProcessHandle::pid) != Some(pid) {
                handle = None;
                if pid != 0 && pid != unwatchable && watch.exited_pid.load(Ordering::Relaxed) != pid {
                    match ProcessHandle::open(pid) {
                        Ok(h) => {
                            tracing::info!(pid, "watching the I/O process");
                            handle = Some(h);
                        }
                        Err(WatchError::Gone(_)) => {
                            // Either already dead, or in another PID namespace: missing samples will tell.
                            tracing::warn!(pid, "cannot watch the I/O process (not visible from here); relying on missing samples");
                            unwatchable = pid;
                        }
                        Err(e) => {
                            tracing::warn!("cannot watch the I/O process: {e}; relying on missing samples");
                            unwatchable = pid;
                        }
                    }
                }
            }
            match &handle {
                Some(h) => match h.wait_exit(Duration::from_millis(20)) {
                    Ok(true) => {
                        watch.exited_pid.store(h.pid(), Ordering::Release);
                        tracing::error!(pid = h.pid(), "the I/O process exited");
                        handle = None;
                    }
                    Ok(false) => {}
                    Err(e) => {
                        tracing::warn!("watching the I/O process: {e}");
                        handle = None;
                        std::thread::sleep(Duration::from_millis(20));
                    }
                },
                None => std::thread::sleep(Duration::from_millis(5)),
            }
        }
    })
}
