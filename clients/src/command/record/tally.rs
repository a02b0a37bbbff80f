//! What a recording holds and what it missed: ticks written, runs seen, gaps in the ticks of a
//! run, trace batches this recorder lost, records the daemon itself dropped; and the one line
//! `galfenol record` prints at exit, "gapless" or every gap counted.
//!
//! Counts only: it never writes a file and never decides what is recorded.

use std::collections::BTreeSet;

#[derive(Debug, Clone, Default, PartialEq)]
pub struct Tally {
    /// Rows written.
    pub ticks: u64,
    /// Times a run's sequence jumped between two written ticks.
    pub tick_gaps: u64,
    /// Ticks missing in those jumps.
    pub ticks_missing: u64,
    /// Times a run's sequence jumped ahead beyond `telemetry::MAX_GAP` (nothing counted
    /// missing: such a number is not to be believed). Backwards is a new pass of the run
    /// (`--forever` repeats a run id from tick 0), not a reset.
    pub sequence_resets: u64,
    /// Trace batches lost by this recorder (it fell behind).
    pub batches_lost: u64,
    /// The daemon's own count of records it could not queue.
    pub daemon_dropped: u64,
    /// (run, next expected sequence) after the last tick checked.
    next: Option<(u32, u64)>,
    runs_seen: BTreeSet<u32>,
}

impl Tally {
    /// Tick `sequence` of run `run_id` is written, checked for a jump after the previous one of
    /// its run (a new run starts anywhere).
    pub fn written(&mut self, run_id: u32, sequence: u64) {
        use crate::telemetry::Step;
        let next = self.next.filter(|(run, _)| *run == run_id).map(|(_, k)| k);
        match Step::of(next, sequence) {
            Step::Gap(n) => {
                self.tick_gaps += 1;
                self.ticks_missing = self.ticks_missing.saturating_add(n);
            }
            // Backwards: the next pass of a repeated run. Beyond any gap: not to be believed.
            Step::Reset if next.is_some_and(|k| sequence < k) => {}
            Step::Reset => self.sequence_resets += 1,
            Step::First | Step::InOrder | Step::Repeat => {}
        }
        self.next = Some((run_id, sequence.wrapping_add(1)));
        self.runs_seen.insert(run_id);
        self.ticks += 1;
    }

    /// The exit line: what was recorded to `files`, gapless or the gaps, the daemon's
    /// drops, where the trigger fired, and how many messages were skipped (`rejected`).
    pub fn summary(&self, files: &str, triggered_at: Option<(u32, u64)>, rejected: u64) -> String {
        let gaps = if self.batches_lost == 0 && self.ticks_missing == 0 && self.sequence_resets == 0 {
            "gapless".to_owned()
        } else {
            let resets = match self.sequence_resets {
                0 => String::new(),
                n => format!(", {n} tick sequence reset(s) (a jump beyond any gap: what was lost there is unknown)"),
            };
            format!(
                "GAPS: {} trace batch(es) lost by this recorder, {} gap(s) with {} tick(s) missing{resets}",
                self.batches_lost, self.tick_gaps, self.ticks_missing
            )
        };
        format!(
            "recorded {} tick(s) of {} run(s) to {files}: {gaps}; the daemon's own queue dropped {} record(s){}{}",
            self.ticks,
            self.runs_seen.len().max(usize::from(self.ticks > 0)),
            self.daemon_dropped,
            triggered_at.map_or(String::new(), |(run, k)| format!("; triggered at run {run} tick {k}")),
            if rejected > 0 { format!("; {rejected} message(s) of another protocol version or malformed skipped") } else { String::new() }
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary(t: &Tally) -> String {
        t.summary("r.csv and r.hlog", None, 0)
    }

    #[test]
    fn consecutive_ticks_and_new_runs_are_gapless() {
        let mut t = Tally::default();
        for k in 5..10 {
            t.written(1, k);
        }
        t.written(2, 0); // a new run starts anywhere
        t.written(2, 1);
        t.written(1, 3); // and so does a run seen again
        assert_eq!((t.ticks, t.tick_gaps, t.ticks_missing), (8, 0, 0));
        assert_eq!(summary(&t), "recorded 8 tick(s) of 2 run(s) to r.csv and r.hlog: gapless; the daemon's own queue dropped 0 record(s)");
    }

    #[test]
    fn jumps_and_lost_batches_are_reported_as_gaps() {
        let mut t = Tally::default();
        t.written(1, 0);
        t.written(1, 4); // 1, 2, 3 missing
        t.written(1, 4); // a repeat is not a gap
        t.written(1, 7); // 5, 6 missing
        t.daemon_dropped = 9;
        assert_eq!((t.tick_gaps, t.ticks_missing), (2, 5));
        assert_eq!(
            summary(&t),
            "recorded 4 tick(s) of 1 run(s) to r.csv and r.hlog: GAPS: 0 trace batch(es) lost by this recorder, 2 gap(s) with 5 \
             tick(s) missing; the daemon's own queue dropped 9 record(s)"
        );
        let lost = Tally { batches_lost: 3, ..Tally::default() };
        assert!(summary(&lost).contains("GAPS: 3 trace batch(es) lost by this recorder, 0 gap(s) with 0 tick(s) missing"));
    }

    #[test]
    fn hostile_tick_numbers_are_resets_not_panics_or_huge_gaps() {
        let mut t = Tally::default();
        t.written(1, u64::MAX);
        t.written(1, 0); // wraps by design
        t.written(1, u64::MAX); // a jump of 2^64 − 1: a reset
        t.written(1, 10); // backwards... or 11 ahead over the wrap: a gap of 10
        t.written(1, 3); // backwards: the run's next pass, neither a gap nor a reset
        t.written(1, 4);
        assert_eq!((t.ticks, t.tick_gaps, t.ticks_missing, t.sequence_resets), (6, 1, 10, 1));
        assert!(summary(&t).contains("1 gap(s) with 10 tick(s) missing, 1 tick sequence reset(s)"), "{}", summary(&t));
    }

    #[test]
    fn the_trigger_and_skips_are_said() {
        let mut t = Tally::default();
        t.written(3, 1199);
        t.written(3, 1200);
        assert_eq!(
            t.summary("r.csv and r.hlog", Some((3, 1200)), 2),
            "recorded 2 tick(s) of 1 run(s) to r.csv and r.hlog: gapless; the daemon's own queue dropped 0 record(s); triggered at \
             run 3 tick 1200; 2 message(s) of another protocol version or malformed skipped"
        );
        assert!(summary(&Tally::default()).starts_with("recorded 0 tick(s) of 0 run(s)"));
    }
}
