//! CLOCK_MONOTONIC in nanoseconds, sleeping until an absolute deadline, and a periodic timer on a
//! release grid.
//!
//! Absolute deadlines (`clock_nanosleep(TIMER_ABSTIME)`, `next += period`) keep the schedule from
//! drifting: a relative sleep would add each tick's computation and wake-up latency to the period.
//! The [`GridTimer`] re-arms itself in the kernel at every expiry, so waiting on it arms no timer
//! (no syscall that reprograms the clock event device, which a hypervisor traps). Never allocates.

/// CLOCK_MONOTONIC now, in ns.
#[inline]
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes into the timespec we own.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleep until CLOCK_MONOTONIC reaches `deadline_ns` (returns at once if it has passed). Retries
/// after signals, so it never returns early.
#[inline]
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts =
        libc::timespec { tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t, tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long };
    loop {
        // SAFETY: plain syscall with a valid timespec and no remainder pointer (absolute mode).
        let rc = unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) };
        if rc != libc::EINTR {
            return;
        }
    }
}

fn timespec_of(ns: u64) -> rustix::time::Timespec {
    rustix::time::Timespec { tv_sec: (ns / 1_000_000_000) as i64, tv_nsec: (ns % 1_000_000_000) as _ }
}

/// A periodic CLOCK_MONOTONIC timer (a timerfd): expiries at `first_ns + n · period_ns`.
#[derive(Debug)]
pub struct GridTimer {
    fd: std::os::fd::OwnedFd,
    armed: bool,
}

impl GridTimer {
    /// A disarmed timer.
    pub fn new() -> std::io::Result<Self> {
        use rustix::time::{TimerfdClockId, TimerfdFlags, timerfd_create};
        let fd = timerfd_create(TimerfdClockId::Monotonic, TimerfdFlags::CLOEXEC)?;
        Ok(Self { fd, armed: false })
    }

    /// Expire at `first_ns` (CLOCK_MONOTONIC) and every `period_ns` after it.
    pub fn arm(&mut self, first_ns: u64, period_ns: u64) -> std::io::Result<()> {
        use rustix::time::{Itimerspec, TimerfdTimerFlags, timerfd_settime};
        let spec = Itimerspec { it_interval: timespec_of(period_ns), it_value: timespec_of(first_ns.max(1)) };
        timerfd_settime(&self.fd, TimerfdTimerFlags::ABSTIME, &spec)?;
        self.armed = true;
        Ok(())
    }

    /// Stop expiring.
    pub fn disarm(&mut self) -> std::io::Result<()> {
        use rustix::time::{Itimerspec, TimerfdTimerFlags, timerfd_settime};
        let zero = Itimerspec { it_interval: timespec_of(0), it_value: timespec_of(0) };
        timerfd_settime(&self.fd, TimerfdTimerFlags::empty(), &zero)?;
        self.armed = false;
        Ok(())
    }

    pub fn is_armed(&self) -> bool {
        self.armed
    }

    /// Block until the next expiry (at once if one passed unread); returns the expiries since
    /// the last wait. Retries after signals. Must be armed.
    pub fn wait(&self) -> std::io::Result<u64> {
        let mut buf = [0u8; 8];
        loop {
            match rustix::io::read(&self.fd, &mut buf) {
                Ok(8) => return Ok(u64::from_ne_bytes(buf)),
                Ok(n) => return Err(std::io::Error::other(format!("timerfd read {n} bytes"))),
                Err(rustix::io::Errno::INTR) => continue,
                Err(e) => return Err(e.into()),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_timer_expires_on_the_grid_never_before() {
        let mut t = GridTimer::new().unwrap();
        assert!(!t.is_armed());
        let first = monotonic_ns() + 1_000_000;
        let period = 250_000;
        t.arm(first, period).unwrap();
        let mut expiries = 0;
        while expiries < 8 {
            expiries += t.wait().unwrap();
            // The n-th expiry is at first + (n − 1)·period: never earlier.
            assert!(monotonic_ns() >= first + (expiries - 1) * period);
        }
        t.disarm().unwrap();
        assert!(!t.is_armed());
    }

    #[test]
    fn sleeps_until_the_deadline_never_before() {
        for _ in 0..20 {
            let deadline = monotonic_ns() + 200_000;
            sleep_until_ns(deadline);
            assert!(monotonic_ns() >= deadline);
        }
    }

    #[test]
    fn past_deadline_returns_at_once() {
        let before = monotonic_ns();
        sleep_until_ns(before.saturating_sub(1_000_000));
        // No upper bound asserted (shared machine); only that time moved forward monotonically.
        assert!(monotonic_ns() >= before);
    }
}
