//! Checks of a valid configuration against the machine it is about to run on ("does this CPU
//! exist here?"), reported like every other configuration problem: file, line, key, reason.
//! Also the choice lists a command line shares with the file, and values derived from a valid
//! configuration.
//!
//! Reads only what it is given (the list of available CPUs); never changes anything.

use crate::error::Problem;
use crate::location::KeyPath;
use crate::validate::{Config, TimingMode};

impl TimingMode {
    /// The names of the modes, as the file (`daemon.mode`) and `--mode` spell them.
    pub const CHOICES: [(&'static str, TimingMode); 2] = [("realtime", TimingMode::Realtime), ("lockstep", TimingMode::Lockstep)];

    /// The mode called `name`.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::CHOICES.iter().find(|(n, _)| *n == name).map(|&(_, m)| m)
    }

    /// `"realtime"` or `"lockstep"`.
    pub fn name(self) -> &'static str {
        Self::CHOICES.iter().find(|(_, m)| *m == self).map_or("?", |(n, _)| n)
    }

    /// The choices for a message: `"realtime" or "lockstep"`.
    pub fn choice_list() -> String {
        Self::CHOICES.iter().map(|(n, _)| format!("\"{n}\"")).collect::<Vec<_>>().join(" or ")
    }
}

impl Config {
    /// The sample period in ns (rounded to the nearest ns).
    pub fn sample_period_ns(&self) -> u64 {
        (self.sample_period_s() * 1e9).round() as u64
    }
}

fn cpu_problem(key: KeyPath, cpu: usize, available: &[usize]) -> Option<Problem> {
    (!available.contains(&cpu))
        .then(|| Problem { key, message: format!("CPU {cpu} does not exist on this machine (available: {available:?})") })
}

/// The daemon's CPUs (`daemon.cpu`, `daemon.helper_cpus`) that `available` lacks.
pub fn daemon_cpu_problems(c: &Config, available: &[usize]) -> Vec<Problem> {
    let key = KeyPath::root().key("daemon");
    let mut problems: Vec<Problem> = cpu_problem(key.key("cpu"), c.daemon.cpu, available).into_iter().collect();
    for (i, &cpu) in c.daemon.helper_cpus.iter().enumerate() {
        problems.extend(cpu_problem(key.key("helper_cpus").index(i), cpu, available));
    }
    problems
}

/// The simulator's CPU (`plant_sim.cpu`) if `available` lacks it.
pub fn plant_sim_cpu_problems(c: &Config, available: &[usize]) -> Vec<Problem> {
    cpu_problem(KeyPath::root().key("plant_sim").key("cpu"), c.plant_sim.cpu, available).into_iter().collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn modes_round_trip_by_name() {
        for (name, mode) in TimingMode::CHOICES {
            assert_eq!(TimingMode::from_name(name), Some(mode));
            assert_eq!(mode.name(), name);
        }
        assert_eq!(TimingMode::from_name("fast"), None);
        assert_eq!(TimingMode::choice_list(), "\"realtime\" or \"lockstep\"");
    }

    #[test]
    fn missing_cpus_are_named_by_key() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
        let mut c = crate::load(&path).unwrap();
        c.daemon.cpu = 7;
        c.daemon.helper_cpus = vec![0, 9];
        let p = daemon_cpu_problems(&c, &[0, 1]);
        assert_eq!(p.len(), 2);
        assert_eq!(p[0].key.to_string(), "daemon.cpu");
        assert_eq!(p[1].key.to_string(), "daemon.helper_cpus[1]");
        assert!(p[1].message.contains("CPU 9 does not exist"));
        c.plant_sim.cpu = 5;
        let p = plant_sim_cpu_problems(&c, &[0, 1]);
        assert_eq!(p.len(), 1);
        assert_eq!(p[0].key.to_string(), "plant_sim.cpu");
        c.plant_sim.cpu = 1;
        assert!(plant_sim_cpu_problems(&c, &[0, 1]).is_empty());
    }
}
