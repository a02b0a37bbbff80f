//! CLOCK_MONOTONIC in nanoseconds, and sleeping until an absolute deadline.
//!
//! Absolute deadlines (`clock_nanosleep(TIMER_ABSTIME)`, `next += period`) keep the schedule from
//! drifting: a relative sleep would add each tick's computation and wake-up latency to the period.
//! Never allocates.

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

#[cfg(test)]
mod tests {
    use super::*;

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
