//! The release schedule of the real-time loop: absolute release times on a fixed grid, and what
//! happens after an overrun (skip and re-phase, or catch up).
//!
//! Pure arithmetic on times passed in, so it is tested without a clock. Lateness is always counted
//! from the scheduled release, never from when computing started.

use galfenol_settings::OverrunPolicy;

/// Release times t_0 + n·T, advanced tick by tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Schedule {
    period_ns: u64,
    first_release_ns: u64,
    next_release_ns: u64,
    policy: OverrunPolicy,
}

/// What finishing a tick did to the schedule.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Advance {
    /// The tick finished after the next release (a deadline miss).
    pub overran: bool,
    /// Releases dropped by [`OverrunPolicy::Skip`].
    pub skipped: u64,
}

impl Schedule {
    pub fn new(first_release_ns: u64, period_ns: u64, policy: OverrunPolicy) -> Self {
        Self { period_ns, first_release_ns, next_release_ns: first_release_ns, policy }
    }

    /// The index of the release about to run on the grid: n of t_0 + n·T. It equals the tick
    /// count until a release is skipped; the I/O contract numbers samples and actuations by it,
    /// as a DAQ's sample clock counts periods whatever the controller does.
    #[inline]
    pub fn release_index(&self) -> u64 {
        (self.next_release_ns - self.first_release_ns) / self.period_ns
    }

    /// The release time of the tick about to run.
    #[inline]
    pub fn release_ns(&self) -> u64 {
        self.next_release_ns
    }

    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// The current tick finished at `done_ns`: move to the next release.
    #[inline]
    pub fn advance(&mut self, done_ns: u64) -> Advance {
        self.next_release_ns += self.period_ns;
        if done_ns <= self.next_release_ns {
            return Advance::default();
        }
        match self.policy {
            OverrunPolicy::CatchUp => Advance { overran: true, skipped: 0 },
            OverrunPolicy::Skip => {
                // Drop every release at or before `done_ns`; the next one is the first after it.
                let missed = (done_ns - self.next_release_ns) / self.period_ns + 1;
                self.next_release_ns += missed * self.period_ns;
                Advance { overran: true, skipped: missed }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn on_time_ticks_follow_the_grid() {
        let mut s = Schedule::new(1_000, 100, OverrunPolicy::Skip);
        for k in 0..10 {
            assert_eq!(s.release_ns(), 1_000 + 100 * k);
            assert_eq!(s.advance(s.release_ns() + 40), Advance::default());
        }
    }

    #[test]
    fn skip_drops_missed_releases_and_rephases() {
        let mut s = Schedule::new(0, 100, OverrunPolicy::Skip);
        // Tick 0 finishes at 250: releases 100 and 200 are gone; next is 300.
        assert_eq!(s.advance(250), Advance { overran: true, skipped: 2 });
        assert_eq!(s.release_ns(), 300);
        // Finishing exactly on the next release is not an overrun.
        assert_eq!(s.advance(400), Advance::default());
        assert_eq!(s.release_ns(), 400);
    }

    #[test]
    fn catch_up_keeps_the_grid() {
        let mut s = Schedule::new(0, 100, OverrunPolicy::CatchUp);
        assert_eq!(s.advance(250), Advance { overran: true, skipped: 0 });
        assert_eq!(s.release_ns(), 100); // already past: runs at once
        // The missed tick runs at once (release 100, done 260): still past release 200.
        assert_eq!(s.advance(260), Advance { overran: true, skipped: 0 });
        assert_eq!(s.release_ns(), 200);
        // Caught up: done at 270, before release 300.
        assert_eq!(s.advance(270), Advance::default());
        assert_eq!(s.release_ns(), 300);
    }

    #[test]
    fn skipped_plus_run_equals_elapsed_periods() {
        let mut s = Schedule::new(0, 100, OverrunPolicy::Skip);
        let mut run = 0u64;
        let mut skipped = 0u64;
        for k in 0..1000u64 {
            let release = s.release_ns();
            let done = release + if k % 97 == 0 { 350 } else { 30 };
            run += 1;
            skipped += s.advance(done).skipped;
        }
        assert_eq!(run + skipped, s.release_ns() / 100);
    }
}
