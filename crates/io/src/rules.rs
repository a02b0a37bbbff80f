//! The rules of the I/O contract (docs/io-contract.md) as one list: each rule's number and title
//! in io-check's table, and the `--break` name of its deliberate violation where the state
//! machine has one (the negative controls: `galfenol-plant-sim --break RULE` must fail exactly
//! that rule's row of `galfenol io-check`).
//!
//! Plain data: this module never judges a rule and never applies one; [`crate::contract`]
//! applies them (and breaks them when asked), [`crate::check::evaluate`] judges them.

/// A rule of the I/O contract, in the order of io-check's table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Rule {
    /// An ARM is answered with sample 0 of its run. No deliberate violation.
    ArmAnswered,
    /// Samples are taken on the release grid. Broken (`grid`): every other sample is taken
    /// 10 µs after its grid instant.
    Grid,
    /// Samples are published before the release they serve. No deliberate violation.
    Latency,
    /// A command acts from its arrival. No deliberate violation.
    AppliedOnArrival,
    /// A repeated (older) actuation is ignored. Broken (`duplicates`): it is applied.
    DuplicatesIgnored,
    /// A tick without an actuation holds the last command. Broken (`gap`): it outputs 0 V.
    GapHeld,
    /// A non-finite command is made 0 V. Broken (`non-finite`): the previous one is held.
    NonFiniteZero,
    /// Actuations of another run or protocol version are ignored. Broken (`foreign`): they are
    /// applied.
    ForeignIgnored,
    /// The actuation timeout applies the safe state. Broken (`safe-state`): it never does.
    SafeStateOnTimeout,
    /// Safe-state actuations of an unknown run are joined. Broken (`join`): they are not.
    Join,
    /// END_OF_RUN ends the run. Broken (`end-of-run`): it is ignored and the run goes on
    /// sampling.
    EndOfRun,
    /// LOCKSTEP is answered by a simulator and refused by hardware. Broken (`lockstep`): it is
    /// accepted even by hardware.
    Lockstep,
    /// Commands beyond the ceiling are clamped to it. Broken (`ceiling`): they are applied
    /// unclamped.
    Ceiling,
    /// The predicted commands an actuation carries (DESIGN §13) are played for the ticks they
    /// cover, then the last one is held, then the safe state comes at the actuation timeout, and
    /// no prediction at or past it is ever played. Broken (`predictions`): every prediction is
    /// played, the timeout notwithstanding, and the timeout counts from the last one played.
    Predictions,
}

impl Rule {
    /// Every rule, in the order of the table (rule n at index n − 1).
    pub const ALL: [Rule; 14] = [
        Rule::ArmAnswered,
        Rule::Grid,
        Rule::Latency,
        Rule::AppliedOnArrival,
        Rule::DuplicatesIgnored,
        Rule::GapHeld,
        Rule::NonFiniteZero,
        Rule::ForeignIgnored,
        Rule::SafeStateOnTimeout,
        Rule::Join,
        Rule::EndOfRun,
        Rule::Lockstep,
        Rule::Ceiling,
        Rule::Predictions,
    ];

    /// 1 to 14.
    pub fn number(self) -> u8 {
        self as u8 + 1
    }

    /// The title of its row in io-check's table.
    pub fn title(self) -> &'static str {
        match self {
            Rule::ArmAnswered => "ARM answered",
            Rule::Grid => "samples on the release grid",
            Rule::Latency => "answer latency",
            Rule::AppliedOnArrival => "commands applied on arrival",
            Rule::DuplicatesIgnored => "duplicates ignored",
            Rule::GapHeld => "a gap holds the last command",
            Rule::NonFiniteZero => "non-finite command → 0 V",
            Rule::ForeignIgnored => "foreign messages ignored",
            Rule::SafeStateOnTimeout => "safe state on timeout",
            Rule::Join => "join a run in the safe state",
            Rule::EndOfRun => "END_OF_RUN applied",
            Rule::Lockstep => "LOCKSTEP",
            Rule::Ceiling => "commands beyond the ceiling clamped",
            Rule::Predictions => "predicted commands played, then held, then the safe state",
        }
    }

    /// The name of its deliberate violation (`--break NAME`), if the state machine has one.
    pub fn break_name(self) -> Option<&'static str> {
        match self {
            Rule::ArmAnswered | Rule::Latency | Rule::AppliedOnArrival => None,
            Rule::Grid => Some("grid"),
            Rule::DuplicatesIgnored => Some("duplicates"),
            Rule::GapHeld => Some("gap"),
            Rule::NonFiniteZero => Some("non-finite"),
            Rule::ForeignIgnored => Some("foreign"),
            Rule::SafeStateOnTimeout => Some("safe-state"),
            Rule::Join => Some("join"),
            Rule::EndOfRun => Some("end-of-run"),
            Rule::Lockstep => Some("lockstep"),
            Rule::Ceiling => Some("ceiling"),
            Rule::Predictions => Some("predictions"),
        }
    }

    /// The rules that can be broken on purpose, with their `--break` names, in table order.
    pub fn breakable() -> impl Iterator<Item = (&'static str, Rule)> {
        Rule::ALL.into_iter().filter_map(|r| r.break_name().map(|n| (n, r)))
    }

    /// One bit per rule (14 of a u32), for a set of broken rules that costs no allocation.
    pub(crate) fn bit(self) -> u32 {
        1 << self as u32
    }
}

/// A `--break` name: only the rules that can be broken on purpose parse.
impl std::str::FromStr for Rule {
    type Err = String;
    fn from_str(name: &str) -> Result<Self, String> {
        Rule::breakable()
            .find(|(n, _)| *n == name)
            .map(|(_, r)| r)
            .ok_or_else(|| format!("unknown rule \"{name}\" (rules: {})", Rule::breakable().map(|(n, _)| n).collect::<Vec<_>>().join(", ")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rules_are_numbered_in_table_order() {
        for (i, rule) in Rule::ALL.iter().enumerate() {
            assert_eq!(usize::from(rule.number()), i + 1, "{rule:?}");
        }
        assert_eq!(Rule::Ceiling.number(), 13);
        assert_eq!(Rule::Predictions.number(), 14);
    }

    #[test]
    fn every_break_name_parses_to_its_rule_and_no_other_word_does() {
        let names: Vec<&str> = Rule::breakable().map(|(n, _)| n).collect();
        // The simulator's `--break` words, in the order its help and error list them.
        assert_eq!(
            names,
            [
                "grid",
                "duplicates",
                "gap",
                "non-finite",
                "foreign",
                "safe-state",
                "join",
                "end-of-run",
                "lockstep",
                "ceiling",
                "predictions"
            ]
        );
        for (name, rule) in Rule::breakable() {
            assert_eq!(name.parse::<Rule>(), Ok(rule));
        }
        for rule in [Rule::ArmAnswered, Rule::Latency, Rule::AppliedOnArrival] {
            assert_eq!(rule.break_name(), None);
        }
        let err = "latency".parse::<Rule>().unwrap_err();
        assert_eq!(
            err,
            "unknown rule \"latency\" (rules: grid, duplicates, gap, non-finite, foreign, safe-state, join, end-of-run, lockstep, ceiling, predictions)"
        );
    }

    #[test]
    fn each_rule_has_a_bit_of_its_own() {
        let all = Rule::ALL.iter().fold(0u32, |bits, r| {
            assert_eq!(bits & r.bit(), 0, "{r:?}");
            bits | r.bit()
        });
        assert_eq!(all.count_ones(), 14);
    }
}
