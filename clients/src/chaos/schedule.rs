//! The chaos soak's schedule: which faults, in which order, with which durations and values,
//! drawn from a seed. The same seed and the same configuration bounds give the same schedule,
//! fault for fault; what the machine then does with it may differ.
//!
//! Pure: no clock, no processes. Durations are chosen around the configuration's own bounds
//! (shorter and longer than the daemon's miss bound and the I/O timeouts).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A bad sample the simulator can inject (`galfenol-plant-sim --inject KIND@SEQxN`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum SampleFault {
    Nan,
    Inf,
    OutOfRange,
    TimeBackwards,
    SequenceAhead,
    Duplicate,
    Drop,
}

impl SampleFault {
    pub const ALL: [SampleFault; 7] =
        [Self::Nan, Self::Inf, Self::OutOfRange, Self::TimeBackwards, Self::SequenceAhead, Self::Duplicate, Self::Drop];

    /// The simulator's name for it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Nan => "nan",
            Self::Inf => "inf",
            Self::OutOfRange => "out-of-range",
            Self::TimeBackwards => "time-backwards",
            Self::SequenceAhead => "sequence-ahead",
            Self::Duplicate => "duplicate",
            Self::Drop => "drop",
        }
    }

    /// The daemon rejects each such sample (a run of them faults as "bad samples").
    pub fn rejected(self) -> bool {
        !matches!(self, Self::Duplicate | Self::Drop)
    }
}

/// A client process of the daemon.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Client {
    /// `galfenol monitor --plain`.
    Monitor,
    /// `galfenol record`.
    Record,
    /// `galfenol params` (a tuning request).
    Params,
}

impl Client {
    pub const ALL: [Client; 3] = [Self::Monitor, Self::Record, Self::Params];

    pub fn name(self) -> &'static str {
        match self {
            Self::Monitor => "monitor",
            Self::Record => "record",
            Self::Params => "params",
        }
    }
}

/// One parameter set sent to the daemon, and whether the validator must accept it.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamSet {
    /// `KEY=VALUE` lines.
    pub text: String,
    pub valid: bool,
}

/// One fault of the schedule.
#[derive(Debug, Clone, PartialEq)]
pub enum Fault {
    /// SIGKILL the I/O process, start a new one after `down_ms`.
    IoKill { down_ms: u64 },
    /// SIGSTOP the I/O process for `stop_us`, then SIGCONT.
    IoStop { stop_us: u64 },
    /// `count` bad samples of `kind` in a row, injected by the I/O process that the last
    /// [`Fault::IoKill`] restarted (a bad-sample fault always follows one, or another bad-sample
    /// fault).
    BadSamples { kind: SampleFault, count: u32 },
    /// SIGKILL a client `after_ms` after it started.
    ClientKill { client: Client, after_ms: u64 },
    /// SIGSTOP a client for `stop_ms`, then SIGCONT and stop it normally.
    ClientStop { client: Client, stop_ms: u64 },
    /// Tuning requests at `per_s` a second for `duration_ms`, without waiting for the replies.
    TuningFlood { per_s: u32, duration_ms: u64 },
    /// Parameter sets one after the other, each waiting for its reply.
    ParamSets { sets: Vec<ParamSet> },
    /// A recorder writing into a tmpfs of `size_kib` until it is full.
    FullDisk { size_kib: u64 },
    /// Busy threads (normal scheduler, never SCHED_FIFO) on every CPU for `duration_ms`.
    CpuHog { duration_ms: u64, threads_per_cpu: u32 },
}

/// The kinds of the table (one row each).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Kind {
    IoKill,
    IoStop,
    BadSamples(SampleFault),
    ClientKill,
    ClientStop,
    TuningFlood,
    ParamSets,
    FullDisk,
    CpuHog,
}

impl Kind {
    /// Every kind: a count-bounded schedule has each at least once.
    pub fn all() -> Vec<Kind> {
        let mut v = vec![Kind::IoKill, Kind::IoStop];
        v.extend(SampleFault::ALL.map(Kind::BadSamples));
        v.extend([Kind::ClientKill, Kind::ClientStop, Kind::TuningFlood, Kind::ParamSets, Kind::FullDisk, Kind::CpuHog]);
        v
    }

    pub fn name(self) -> String {
        match self {
            Kind::IoKill => "I/O process killed".into(),
            Kind::IoStop => "I/O process stopped".into(),
            Kind::BadSamples(s) => format!("bad samples: {}", s.name()),
            Kind::ClientKill => "client killed".into(),
            Kind::ClientStop => "client stopped".into(),
            Kind::TuningFlood => "tuning flood".into(),
            Kind::ParamSets => "parameter sets".into(),
            Kind::FullDisk => "recorder on a full disk".into(),
            Kind::CpuHog => "CPU hogs".into(),
        }
    }
}

impl Fault {
    pub fn kind(&self) -> Kind {
        match self {
            Fault::IoKill { .. } => Kind::IoKill,
            Fault::IoStop { .. } => Kind::IoStop,
            Fault::BadSamples { kind, .. } => Kind::BadSamples(*kind),
            Fault::ClientKill { .. } => Kind::ClientKill,
            Fault::ClientStop { .. } => Kind::ClientStop,
            Fault::TuningFlood { .. } => Kind::TuningFlood,
            Fault::ParamSets { .. } => Kind::ParamSets,
            Fault::FullDisk { .. } => Kind::FullDisk,
            Fault::CpuHog { .. } => Kind::CpuHog,
        }
    }

    /// One line for the per-fault list.
    pub fn describe(&self) -> String {
        match self {
            Fault::IoKill { down_ms } => format!("SIGKILL the I/O process, restart after {down_ms} ms"),
            Fault::IoStop { stop_us } => format!("SIGSTOP the I/O process for {:.1} ms", *stop_us as f64 / 1e3),
            Fault::BadSamples { kind, count } => format!("{count} × {} sample(s) in a row", kind.name()),
            Fault::ClientKill { client, after_ms } => format!("SIGKILL `galfenol {}` after {after_ms} ms", client.name()),
            Fault::ClientStop { client, stop_ms } => format!("SIGSTOP `galfenol {}` for {stop_ms} ms", client.name()),
            Fault::TuningFlood { per_s, duration_ms } => format!("{per_s} tuning requests/s for {duration_ms} ms"),
            Fault::ParamSets { sets } => {
                format!("{} parameter set(s), {} valid", sets.len(), sets.iter().filter(|s| s.valid).count())
            }
            Fault::FullDisk { size_kib } => format!("`galfenol record` into a {size_kib} KiB tmpfs"),
            Fault::CpuHog { duration_ms, threads_per_cpu } => format!("{threads_per_cpu} busy thread(s) per CPU for {duration_ms} ms"),
        }
    }

    /// About how long it takes to inject and settle, s (to fill a duration-bounded schedule).
    pub fn estimated_s(&self) -> f64 {
        let settle = 0.6;
        settle
            + match self {
                Fault::IoKill { down_ms } => *down_ms as f64 / 1e3 + 0.5,
                Fault::IoStop { stop_us } => *stop_us as f64 / 1e6,
                Fault::BadSamples { .. } => 0.6,
                Fault::ClientKill { after_ms, .. } => *after_ms as f64 / 1e3,
                Fault::ClientStop { stop_ms, .. } => *stop_ms as f64 / 1e3 + 0.3,
                Fault::TuningFlood { duration_ms, .. } => *duration_ms as f64 / 1e3,
                Fault::ParamSets { sets } => sets.len() as f64 * 0.05,
                Fault::FullDisk { .. } => 2.0,
                Fault::CpuHog { duration_ms, .. } => *duration_ms as f64 / 1e3,
            }
    }
}

/// The configuration's bounds the durations are chosen around.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    /// `daemon.max_consecutive_misses` × T, µs: a stop shorter than this may pass without a fault.
    pub miss_bound_us: u64,
    /// `daemon.max_consecutive_misses`: a run of dropped samples this long faults.
    pub max_misses: u32,
    /// `daemon.max_consecutive_bad_samples`: a run of rejected samples this long faults.
    pub max_bad: u32,
    /// `plant_sim.actuation_timeout_ms`, ms: the I/O side's own timeout.
    pub actuation_timeout_ms: u64,
    /// `daemon.sample_timeout_ms`, ms: the longest the daemon waits for the I/O process at a start.
    pub sample_timeout_ms: u64,
}

/// How long the schedule is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Budget {
    /// Exactly this many faults, each kind at least once (needs at least [`Kind::all`]'s length).
    Faults(usize),
    /// Faults until their estimated time reaches this many seconds.
    DurationS(f64),
}

/// Why no schedule can be made.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ScheduleError {
    #[error("--faults {asked}: each of the {kinds} kinds at least once needs at least {kinds} faults")]
    TooFewFaults { asked: usize, kinds: usize },
}

/// A valid parameter set (mild changes the validator accepts: the loop keeps tracking).
fn valid_set(rng: &mut ChaCha8Rng) -> ParamSet {
    let text = match rng.random_range(0..4) {
        0 => format!("controller.dob.bandwidth_hz={}", rng.random_range(400..=800)),
        1 => format!("controller.dob.damping={:.2}", rng.random_range(0.6..=1.0)),
        2 => format!("controller.kind={}", if rng.random_bool(0.5) { "hob" } else { "hobdob" }),
        _ => format!("controller.kind=hobdob\ncontroller.dob.bandwidth_hz={}", rng.random_range(450..=750)),
    };
    ParamSet { text, valid: true }
}

/// An invalid parameter set: unknown keys, keys that are not live, values out of range or of the
/// wrong type, garbage.
fn invalid_set(rng: &mut ChaCha8Rng) -> ParamSet {
    let text = match rng.random_range(0..7) {
        0 => format!("controller.dob.damping={}", -rng.random_range(0.1..10.0f64)),
        1 => format!("daemon.priority={}", rng.random_range(1..99)),
        2 => "controller.dob.bandwidht_hz=450".into(),
        3 => "controller.kind=fast".into(),
        4 => "controller.dob.bandwidth_hz=true".into(),
        5 => format!("controller.sample_rate_hz={}", rng.random_range(1000..20000)),
        _ => "controller.kind=hob\ncontroller.dob.bandwidth_hz=300\ncontroller.dob.damping=-1".into(),
    };
    ParamSet { text, valid: false }
}

/// Draw one fault of `kind`.
fn draw(kind: Kind, rng: &mut ChaCha8Rng, b: &Bounds) -> Fault {
    match kind {
        Kind::IoKill => Fault::IoKill { down_ms: rng.random_range(30..=1200) },
        Kind::IoStop => {
            // Three bands: below the daemon's miss bound (may pass without a fault), between it and
            // a few hundred ms (beyond the I/O side's actuation timeout), and beyond the daemon's
            // start-up sample timeout.
            let stop_us = match rng.random_range(0..3) {
                0 => rng.random_range(b.miss_bound_us / 4..=b.miss_bound_us * 3 / 4),
                1 => rng.random_range(b.miss_bound_us * 2..=(b.actuation_timeout_ms * 1000 * 30).max(b.miss_bound_us * 3)),
                _ => rng.random_range(b.sample_timeout_ms * 1000 + 100_000..=b.sample_timeout_ms * 1000 + 800_000),
            };
            Fault::IoStop { stop_us }
        }
        Kind::BadSamples(sample) => {
            let limit = if sample == SampleFault::Drop { b.max_misses } else { b.max_bad };
            // Shorter or longer than the run that faults.
            let count = if rng.random_bool(0.5) { rng.random_range(1..limit.max(2)) } else { rng.random_range(limit..=limit * 3) };
            Fault::BadSamples { kind: sample, count }
        }
        Kind::ClientKill => Fault::ClientKill { client: Client::ALL[rng.random_range(0..3)], after_ms: rng.random_range(5..=800) },
        Kind::ClientStop => Fault::ClientStop { client: Client::ALL[rng.random_range(0..3)], stop_ms: rng.random_range(100..=2500) },
        Kind::TuningFlood => Fault::TuningFlood { per_s: rng.random_range(600..=2000), duration_ms: rng.random_range(500..=2000) },
        Kind::ParamSets => {
            let n = rng.random_range(3..=10);
            let sets = (0..n).map(|_| if rng.random_bool(0.5) { valid_set(rng) } else { invalid_set(rng) }).collect();
            Fault::ParamSets { sets }
        }
        Kind::FullDisk => Fault::FullDisk { size_kib: rng.random_range(64..=512) },
        Kind::CpuHog => Fault::CpuHog { duration_ms: rng.random_range(500..=3000), threads_per_cpu: rng.random_range(1..=3) },
    }
}

/// The schedule of `budget` from `seed`.
pub fn schedule(seed: u64, budget: Budget, bounds: &Bounds) -> Result<Vec<Fault>, ScheduleError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let all = Kind::all();
    let pick = |rng: &mut ChaCha8Rng| all[rng.random_range(0..all.len())];
    let kinds: Vec<Kind> = match budget {
        Budget::Faults(n) => {
            if n < all.len() {
                return Err(ScheduleError::TooFewFaults { asked: n, kinds: all.len() });
            }
            let mut kinds = all.clone();
            while kinds.len() < n {
                kinds.push(pick(&mut rng));
            }
            // The bad-sample faults go in blocks, each after one of the I/O kills (drawn at
            // random), so the count stays exactly n.
            let (mut bad, mut rest): (Vec<Kind>, Vec<Kind>) = kinds.into_iter().partition(|k| matches!(k, Kind::BadSamples(_)));
            shuffle(&mut rest, &mut rng);
            shuffle(&mut bad, &mut rng);
            let kills: Vec<usize> = (0..rest.len()).filter(|&i| rest[i] == Kind::IoKill).collect();
            let mut blocks: Vec<Vec<Kind>> = vec![Vec::new(); rest.len()];
            for b in bad {
                blocks[kills[rng.random_range(0..kills.len())]].push(b);
            }
            rest.into_iter().zip(blocks).flat_map(|(k, block)| std::iter::once(k).chain(block)).collect()
        }
        Budget::DurationS(s) => {
            // Every kind once first (in a seeded order), then at random, each drawn as it is
            // chosen (with the I/O restart a bad-sample fault rides on) until the faults'
            // estimated time reaches the budget.
            let mut first = all.clone();
            shuffle(&mut first, &mut rng);
            let mut queue = first.into_iter();
            let mut faults: Vec<Fault> = Vec::new();
            let mut total = 0.0;
            while total < s {
                let k = queue.next().unwrap_or_else(|| pick(&mut rng));
                let follows_restart = matches!(faults.last().map(Fault::kind), Some(Kind::IoKill | Kind::BadSamples(_)));
                if matches!(k, Kind::BadSamples(_)) && !follows_restart {
                    let restart = draw(Kind::IoKill, &mut rng, bounds);
                    total += restart.estimated_s();
                    faults.push(restart);
                }
                let f = draw(k, &mut rng, bounds);
                total += f.estimated_s();
                faults.push(f);
            }
            return Ok(faults);
        }
    };
    Ok(kinds.into_iter().map(|k| draw(k, &mut rng, bounds)).collect())
}

fn shuffle<T>(v: &mut [T], rng: &mut ChaCha8Rng) {
    for i in (1..v.len()).rev() {
        v.swap(i, rng.random_range(0..=i));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LAB: Bounds = Bounds { miss_bound_us: 2000, max_misses: 20, max_bad: 10, actuation_timeout_ms: 10, sample_timeout_ms: 2000 };

    #[test]
    fn the_same_seed_gives_the_same_schedule_and_another_seed_another() {
        for budget in [Budget::Faults(16), Budget::DurationS(600.0)] {
            let a = schedule(7, budget, &LAB).unwrap();
            assert_eq!(a, schedule(7, budget, &LAB).unwrap());
            assert_ne!(a, schedule(8, budget, &LAB).unwrap());
        }
    }

    #[test]
    fn a_counted_schedule_has_every_kind_and_exactly_its_count() {
        for seed in 0..200 {
            for n in [15, 16, 18, 20] {
                let s = schedule(seed, Budget::Faults(n), &LAB).unwrap();
                assert_eq!(s.len(), n, "seed {seed}");
                for k in Kind::all() {
                    assert!(s.iter().any(|f| f.kind() == k), "seed {seed}, n {n}: no {k:?}");
                }
                // Every bad-sample fault follows an I/O restart (or another bad-sample fault).
                for (i, f) in s.iter().enumerate() {
                    if let Fault::BadSamples { .. } = f {
                        assert!(i > 0 && matches!(s[i - 1], Fault::IoKill { .. } | Fault::BadSamples { .. }), "seed {seed}: {s:?}");
                    }
                }
            }
        }
        assert_eq!(schedule(1, Budget::Faults(12), &LAB), Err(ScheduleError::TooFewFaults { asked: 12, kinds: 15 }));
    }

    #[test]
    fn durations_fall_on_both_sides_of_the_bounds() {
        let s = schedule(3, Budget::DurationS(3000.0), &LAB).unwrap();
        let stops: Vec<u64> = s.iter().filter_map(|f| if let Fault::IoStop { stop_us } = f { Some(*stop_us) } else { None }).collect();
        assert!(stops.iter().any(|&us| us < LAB.miss_bound_us), "{stops:?}");
        assert!(stops.iter().any(|&us| us > LAB.miss_bound_us && us < 2_000_000), "{stops:?}");
        assert!(stops.iter().any(|&us| us > LAB.sample_timeout_ms * 1000), "{stops:?}");
        let bad: Vec<(SampleFault, u32)> =
            s.iter().filter_map(|f| if let Fault::BadSamples { kind, count } = f { Some((*kind, *count)) } else { None }).collect();
        assert!(bad.iter().any(|&(k, c)| k.rejected() && c >= LAB.max_bad) && bad.iter().any(|&(k, c)| k.rejected() && c < LAB.max_bad));
        assert!(bad.iter().any(|&(k, c)| k == SampleFault::Drop && c >= LAB.max_misses));
        let sets: Vec<&ParamSet> =
            s.iter().filter_map(|f| if let Fault::ParamSets { sets } = f { Some(sets) } else { None }).flatten().collect();
        assert!(sets.iter().any(|p| p.valid) && sets.iter().any(|p| !p.valid));
        // A 600 s schedule fills about 600 s.
        let long = schedule(3, Budget::DurationS(600.0), &LAB).unwrap();
        let estimated: f64 = long.iter().map(Fault::estimated_s).sum();
        assert!((550.0..700.0).contains(&estimated), "{estimated}");
    }

    #[test]
    fn the_invalid_sets_are_what_the_validator_refuses_and_the_valid_ones_pass() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/default.toml");
        let text = std::fs::read_to_string(&path).unwrap();
        let live = galfenol_settings::live::LiveConfig::new(text.clone(), galfenol_settings::parse(&path, &text).unwrap());
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..200 {
            for set in [valid_set(&mut rng), invalid_set(&mut rng)] {
                let lines: Vec<String> = set.text.lines().map(str::to_owned).collect();
                assert_eq!(live.set(&lines).is_ok(), set.valid, "{}", set.text);
            }
        }
    }
}
