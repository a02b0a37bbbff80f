//! What the I/O process declares its output does if the process stops (its hardware watchdog,
//! bits 16–31 of every sample's flags): reported by io-check beside the rules, with a plain
//! warning for a hardware process that declares none. Not a rule of the contract (a process
//! cannot prove its hardware's watchdog over the bus; it can only say what it is), so it never
//! changes the verdict.
//!
//! Pure: a [`Session`] in, text out; never talks to the bus, never reads a clock.

use crate::check::session::Session;
use galfenol_bus::HardwareWatchdog;
use std::collections::BTreeSet;

/// The report's lines on the hardware watchdog.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WatchdogReport {
    /// One sentence: what the samples declare.
    pub declared: String,
    /// Set when the declaration leaves the stage unprotected if the process stops (with
    /// `--hardware`), or when it contradicts itself.
    pub warning: Option<String>,
}

const WHY: &str = "if this I/O process is killed (SIGKILL), stalls or crashes, the DAC keeps its last output and the amplifier its last voltage: neither the daemon nor the contract's actuation timeout can act then. Use a DAQ output watchdog or an amplifier enable on a timer, and declare it (Device::hardware_watchdog; docs/writing-an-io-process.md, \"A real DAQ needs a hardware watchdog\")";

/// The report for `session`.
pub fn report(session: &Session) -> WatchdogReport {
    // Each distinct declaration (None: a sample that declares nothing).
    let mut seen = BTreeSet::new();
    for r in &session.received {
        seen.insert(HardwareWatchdog::from_flags(r.sample.flags).map(key));
    }
    let hardware = session.hardware;
    let declared: Vec<Option<HardwareWatchdog>> = seen.into_iter().map(|k| k.map(unkey)).collect();
    match declared.as_slice() {
        [] => WatchdogReport { declared: "hardware watchdog: not known (no sample came)".into(), warning: None },
        [one] => {
            let (declared, unsafe_when_stopped) = match one {
                Some(HardwareWatchdog::SafeWithinMs(ms)) => (
                    format!(
                        "hardware watchdog: the output reaches its safe state by itself within {ms} ms if the I/O process stops (declared)"
                    ),
                    false,
                ),
                Some(HardwareWatchdog::HoldsLastOutput) => {
                    ("hardware watchdog: none (declared): the output holds its last value if the I/O process stops".to_owned(), true)
                }
                Some(HardwareWatchdog::NoHardware) => {
                    ("hardware watchdog: not applicable: a model, it drives no hardware (declared)".to_owned(), false)
                }
                None => (
                    "hardware watchdog: not declared (samples carry no declaration: an I/O process not built on galfenol-io?)".to_owned(),
                    true,
                ),
            };
            let warning = match one {
                _ if !hardware => None,
                Some(HardwareWatchdog::NoHardware) => {
                    Some("the process declares it drives no hardware (a model), yet it is checked with --hardware".to_owned())
                }
                _ if unsafe_when_stopped => Some(format!("the device declares no hardware watchdog: {WHY}")),
                _ => None,
            };
            WatchdogReport { declared, warning }
        }
        many => {
            let list: Vec<String> = many.iter().map(|d| d.map_or("nothing".to_owned(), |w| format!("{w:?}"))).collect();
            WatchdogReport {
                declared: format!("hardware watchdog: the samples declare different things: {}", list.join(", ")),
                warning: Some(format!("the process's samples contradict each other on the hardware watchdog ({})", list.join(", "))),
            }
        }
    }
}

/// A sortable key of a declaration (for the set of distinct ones).
fn key(w: HardwareWatchdog) -> (u8, u16) {
    match w {
        HardwareWatchdog::SafeWithinMs(ms) => (0, ms),
        HardwareWatchdog::HoldsLastOutput => (1, 0),
        HardwareWatchdog::NoHardware => (2, 0),
    }
}

fn unkey(k: (u8, u16)) -> HardwareWatchdog {
    match k {
        (0, ms) => HardwareWatchdog::SafeWithinMs(ms),
        (1, _) => HardwareWatchdog::HoldsLastOutput,
        _ => HardwareWatchdog::NoHardware,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::check::synthetic::{Fault, session};
    use galfenol_bus::SampleFlags;

    fn declaring(hardware: bool, declaration: Option<HardwareWatchdog>) -> Session {
        let mut s = session(Fault::None, hardware);
        for r in &mut s.received {
            r.sample.flags = (r.sample.flags & !SampleFlags::HARDWARE_WATCHDOG_MASK) | declaration.map_or(0, HardwareWatchdog::to_flags);
        }
        s
    }

    #[test]
    fn hardware_that_declares_none_is_warned_about_plainly() {
        for declaration in [Some(HardwareWatchdog::HoldsLastOutput), None] {
            let r = report(&declaring(true, declaration));
            let warning = r.warning.unwrap_or_else(|| panic!("{declaration:?} must warn: {}", r.declared));
            assert!(warning.contains("amplifier its last voltage"), "{warning}");
        }
        // Without --hardware it is said, not warned about.
        let r = report(&declaring(false, Some(HardwareWatchdog::HoldsLastOutput)));
        assert!(r.warning.is_none() && r.declared.contains("none (declared)"), "{r:?}");
    }

    #[test]
    fn a_declared_watchdog_is_reported_with_its_time() {
        let r = report(&declaring(true, Some(HardwareWatchdog::SafeWithinMs(20))));
        assert_eq!(r.warning, None);
        assert!(r.declared.contains("within 20 ms"), "{}", r.declared);
        let r = report(&declaring(false, Some(HardwareWatchdog::NoHardware)));
        assert!(r.warning.is_none() && r.declared.contains("a model"), "{r:?}");
        assert!(report(&declaring(true, Some(HardwareWatchdog::NoHardware))).warning.unwrap().contains("--hardware"));
    }

    #[test]
    fn contradicting_samples_are_warned_about() {
        let mut s = declaring(true, Some(HardwareWatchdog::SafeWithinMs(20)));
        let last = s.received.len() - 1;
        s.received[last].sample.flags |= HardwareWatchdog::HoldsLastOutput.to_flags();
        assert!(report(&s).warning.unwrap().contains("contradict"));
    }
}
