//! The daemon's side of the I/O contract: publish actuation, take sensor samples.
//!
//! Ports are created on the loop thread (iceoryx2 ports are not Send). Taking a sample never
//! blocks in real-time mode; waiting (lockstep only) is bounded by a deadline. Sending costs one
//! iceoryx2 loan (one small heap allocation, DESIGN §8) and, unless the I/O process is clocked
//! (`SampleFlags::CLOCKED`), one event notification (a syscall).

use crate::intake::Arrivals;
use galfenol_bus::ports::{BusError, ControllerPorts, Ipc, transfer_error};
use galfenol_bus::{Actuation, SensorSample, ServiceNames};
use galfenol_rt::clock::monotonic_ns;
use galfenol_settings::WaitMode;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::prelude::Node;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// The daemon's ports, opened as io-check opens them (`ControllerPorts`), and the sample-event
/// listener if the wait mode needs one.
pub struct DaemonIo {
    names: ServiceNames,
    ports: ControllerPorts,
    listener: Option<Listener<Ipc>>,
    /// Test-only: hold every actuation this long before publishing it (an injected actuation
    /// delay, `galfenold --test-actuation-delay-us`); 0 in operation.
    delay_ns: u64,
}

/// Which sample ends a wait.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Accept {
    /// Only the expected sequence (the ARM handshake: sample 0 of a new pass).
    Exactly,
    /// The expected sequence or one claiming to be ahead of it (lockstep ticks).
    OrAhead,
}

/// Why waiting for a sample failed.
#[derive(Debug, thiserror::Error)]
pub enum WaitError {
    #[error(
        "no sample {sequence} of run {run_id} within {timeout_ms} ms: is the I/O process (galfenol-plant-sim) running on this instance?"
    )]
    Timeout { run_id: u32, sequence: u64, timeout_ms: u64 },
    /// SIGINT/SIGTERM arrived while waiting.
    #[error("stopped by a signal while waiting for a sample")]
    Stopped,
    #[error(transparent)]
    Bus(#[from] BusError),
}

impl DaemonIo {
    /// Create the ports on `node`. `wait` chooses whether a sensor-event listener is created
    /// (needed only to sleep while waiting in lockstep).
    pub fn new(node: &Node<Ipc>, names: &ServiceNames, wait: WaitMode) -> Result<Self, BusError> {
        const ROLE: &str = "daemon (galfenold)";
        let (ports, listener) = match wait {
            WaitMode::Event => {
                let (ports, listener) = ControllerPorts::open_listening(node, names, ROLE)?;
                (ports, Some(listener))
            }
            // The daemon's `sample_wait` is validated to event or spin; a clock has nothing to wait on here.
            WaitMode::Spin | WaitMode::Clock => (ControllerPorts::open(node, names, ROLE)?, None),
        };
        Ok(Self { names: names.clone(), ports, listener, delay_ns: 0 })
    }

    /// Test-only: delay every actuation by `delay_ns` (busy-waited, so that the delay is exact;
    /// never set in operation).
    pub fn with_actuation_delay_ns(mut self, delay_ns: u64) -> Self {
        self.delay_ns = delay_ns;
        self
    }

    /// Publish one actuation, stamped with its publish time, and, with `notify`, wake an I/O
    /// process that waits by event.
    #[inline]
    pub fn send(&self, mut actuation: Actuation, notify: bool) -> Result<(), BusError> {
        if self.delay_ns > 0 {
            let until = monotonic_ns() + self.delay_ns;
            while monotonic_ns() < until {
                std::hint::spin_loop();
            }
        }
        actuation.published_ns = monotonic_ns();
        let loan = self.ports.publisher.loan_uninit().map_err(|e| transfer_error(&self.names.actuation(), "loan a sample", e))?;
        loan.write_payload(actuation).send().map_err(|e| transfer_error(&self.names.actuation(), "send", e))?;
        if notify {
            self.ports.notifier.notify().map_err(|e| transfer_error(&self.names.actuation_event(), "notify", e))?;
        }
        Ok(())
    }

    /// Drain every queued sample without blocking into `arrivals` (which sorts them).
    #[inline]
    pub fn drain(&self, arrivals: &mut Arrivals) -> Result<(), BusError> {
        while let Some(sample) = self.ports.subscriber.receive().map_err(|e| transfer_error(&self.names.sensor(), "receive", e))? {
            let s: SensorSample = *sample;
            drop(sample);
            arrivals.sort(s);
        }
        Ok(())
    }

    /// Wait until the sample `expect` expects arrives (with `Accept::OrAhead`, or one claiming a
    /// later sequence, which validation then rejects), at most `timeout_ns` (`expect` is empty,
    /// built with the validator's last accepted sequence): sleeping on the
    /// event (lockstep, `WaitMode::Event`), spinning (`WaitMode::Spin`), or, with `poll`, sleeping
    /// 50 µs between looks (the real-time ARM handshake: a SCHED_FIFO thread must not spin on a CPU
    /// it may share with the I/O process). Returns what arrived, its candidate set.
    #[inline]
    pub fn wait_for(
        &self,
        expect: Arrivals,
        accept: Accept,
        timeout_ns: u64,
        poll: bool,
        stop: &AtomicBool,
    ) -> Result<Arrivals, WaitError> {
        let deadline = monotonic_ns() + timeout_ns;
        let (run_id, sequence) = expect.expected();
        let mut all = expect;
        loop {
            let mut arrivals = expect;
            self.drain(&mut arrivals)?;
            if accept == Accept::Exactly {
                arrivals.discard_ahead();
            }
            all.merge(arrivals);
            if all.candidate.is_some() {
                return Ok(all);
            }
            let now = monotonic_ns();
            if stop.load(Ordering::Relaxed) {
                return Err(WaitError::Stopped);
            }
            if now >= deadline {
                return Err(WaitError::Timeout { run_id, sequence, timeout_ms: timeout_ns / 1_000_000 });
            }
            match &self.listener {
                _ if poll => galfenol_rt::clock::sleep_until_ns(now + 50_000),
                Some(l) => match l.timed_wait(|_| {}, Duration::from_nanos((deadline - now).min(50_000_000))) {
                    // A signal ends the wait early; the caller checks its stop flag per tick.
                    Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                    Err(e) => return Err(transfer_error(&self.names.sensor_event(), "wait", e).into()),
                },
                None => std::hint::spin_loop(),
            }
        }
    }
}
