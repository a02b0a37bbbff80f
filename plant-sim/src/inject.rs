//! Fault injection: corrupt chosen sensor samples on purpose, so that a lab (and the test suite)
//! can see what the daemon does with bad input. `--inject KIND@SEQ[xCOUNT]` on the simulator.
//!
//! Pure: parses specifications and rewrites one sample at a time. Never active unless asked for.

use galfenol_bus::SensorSample;

/// What to do to a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultKind {
    /// Displacement NaN.
    Nan,
    /// Displacement +∞.
    Inf,
    /// Displacement 1 m (far outside any stage's range).
    OutOfRange,
    /// Sample time 10 ms earlier than it should be (time going backwards).
    TimeBackwards,
    /// Publish the sample twice.
    Duplicate,
    /// Do not publish the sample (a gap).
    Drop,
    /// Sequence number 1000 ahead.
    SequenceAhead,
}

impl FaultKind {
    const NAMES: [(&'static str, FaultKind); 7] = [
        ("nan", Self::Nan),
        ("inf", Self::Inf),
        ("out-of-range", Self::OutOfRange),
        ("time-backwards", Self::TimeBackwards),
        ("duplicate", Self::Duplicate),
        ("drop", Self::Drop),
        ("sequence-ahead", Self::SequenceAhead),
    ];
}

/// One injection: `kind` on the samples with sequence `first .. first + count` of every run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Injection {
    pub kind: FaultKind,
    pub first: u64,
    pub count: u64,
}

impl std::str::FromStr for Injection {
    type Err = String;

    /// `KIND@SEQ` or `KIND@SEQxCOUNT`, e.g. `nan@5000`, `drop@8000x3`.
    fn from_str(spec: &str) -> Result<Self, String> {
        let kinds = || FaultKind::NAMES.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(", ");
        let (name, at) = spec.split_once('@').ok_or_else(|| format!("\"{spec}\": expected KIND@SEQ[xCOUNT], e.g. nan@5000"))?;
        let kind = FaultKind::NAMES
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, k)| *k)
            .ok_or_else(|| format!("\"{spec}\": unknown kind \"{name}\" (kinds: {})", kinds()))?;
        let (first, count) = match at.split_once('x') {
            Some((f, c)) => (f, c),
            None => (at, "1"),
        };
        let first = first.parse::<u64>().map_err(|_| format!("\"{spec}\": \"{first}\" is not a sample number"))?;
        let count =
            count.parse::<u64>().ok().filter(|&c| c > 0).ok_or_else(|| format!("\"{spec}\": \"{count}\" is not a positive count"))?;
        Ok(Self { kind, first, count })
    }
}

/// How many copies of the (possibly rewritten) sample to publish: 0, 1 or 2.
pub fn apply(injections: &[Injection], sample: &mut SensorSample, period_ns: u64) -> u8 {
    let mut copies = 1;
    let seq = sample.sequence;
    for i in injections.iter().filter(|i| seq >= i.first && seq - i.first < i.count) {
        match i.kind {
            FaultKind::Nan => sample.displacement_m = f64::NAN,
            FaultKind::Inf => sample.displacement_m = f64::INFINITY,
            FaultKind::OutOfRange => sample.displacement_m = 1.0,
            FaultKind::TimeBackwards => sample.sample_time_ns = sample.sample_time_ns.saturating_sub(100 * period_ns),
            FaultKind::Duplicate => copies = 2,
            FaultKind::Drop => copies = 0,
            FaultKind::SequenceAhead => sample.sequence += 1000,
        }
    }
    copies
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_explains() {
        assert_eq!("nan@5".parse(), Ok(Injection { kind: FaultKind::Nan, first: 5, count: 1 }));
        assert_eq!("drop@8000x3".parse(), Ok(Injection { kind: FaultKind::Drop, first: 8000, count: 3 }));
        let e = "lava@3".parse::<Injection>().unwrap_err();
        assert!(e.contains("unknown kind \"lava\"") && e.contains("out-of-range"), "{e}");
        assert!("nan".parse::<Injection>().unwrap_err().contains("KIND@SEQ"));
        assert!("nan@x2".parse::<Injection>().unwrap_err().contains("not a sample number"));
        assert!("nan@3x0".parse::<Injection>().unwrap_err().contains("positive count"));
    }

    #[test]
    fn rewrites_only_the_chosen_samples() {
        let list: Vec<Injection> =
            ["nan@10x2", "duplicate@20", "drop@30", "time-backwards@40", "sequence-ahead@50"].iter().map(|s| s.parse().unwrap()).collect();
        let mut copies = Vec::new();
        for k in 0..60 {
            let mut s = SensorSample::new(0, k, 1_000_000 + k * 100_000, 1e-6);
            copies.push(apply(&list, &mut s, 100_000));
            assert_eq!(s.displacement_m.is_nan(), k == 10 || k == 11, "tick {k}");
            assert_eq!(s.sample_time_ns < 1_000_000, k == 40, "tick {k}");
            assert_eq!(s.sequence, if k == 50 { 1050 } else { k });
        }
        assert_eq!(copies[20], 2);
        assert_eq!(copies[30], 0);
        assert_eq!(copies.iter().map(|&c| c as u32).sum::<u32>(), 60);
    }
}
