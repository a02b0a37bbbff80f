//! Service names: everything of one deployment lives under `<instance>/`.
//!
//! Names only; opening the services is [`crate::ports`].

use iceoryx2::prelude::ServiceName;

/// Why an instance prefix is unusable.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum InstanceError {
    /// Empty, too long, or with characters other than letters, digits, `-`, `_` and `.`.
    #[error("instance name \"{0}\" must be 1 to 64 characters of letters, digits, '-', '_' or '.'")]
    BadName(String),
}

/// The names of every service of one instance.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    instance: String,
}

impl ServiceNames {
    pub fn new(instance: &str) -> Result<Self, InstanceError> {
        let ok = !instance.is_empty() && instance.len() <= 64 && instance.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c));
        if ok { Ok(Self { instance: instance.to_owned() }) } else { Err(InstanceError::BadName(instance.to_owned())) }
    }

    pub fn instance(&self) -> &str {
        &self.instance
    }

    fn name(&self, suffix: &str) -> ServiceName {
        ServiceName::new(&format!("galfenol/{}/{suffix}", self.instance)).expect("validated instance gives a valid service name")
    }

    /// Daemon → I/O: [`crate::Actuation`] (publish-subscribe).
    pub fn actuation(&self) -> ServiceName {
        self.name("io/actuation")
    }

    /// Daemon → I/O: "an actuation was published" (event), for I/O processes that wait by event.
    pub fn actuation_event(&self) -> ServiceName {
        self.name("io/actuation-ready")
    }

    /// I/O → daemon: [`crate::SensorSample`] (publish-subscribe).
    pub fn sensor(&self) -> ServiceName {
        self.name("io/sensor")
    }

    /// Daemon → clients: [`crate::telemetry::TraceBatch`] (publish-subscribe).
    pub fn trace(&self) -> ServiceName {
        self.name("telemetry/trace")
    }

    /// Daemon → clients: [`crate::telemetry::StatusSnapshot`] (publish-subscribe).
    pub fn status(&self) -> ServiceName {
        self.name("telemetry/status")
    }

    /// I/O → daemon: "a sample was published" (event), for a daemon that waits by event (lockstep).
    pub fn sensor_event(&self) -> ServiceName {
        self.name("io/sensor-ready")
    }

    /// Clients → daemon: [`crate::params::ParamRequest`] (live tuning).
    pub fn params_request(&self) -> ServiceName {
        self.name("params/request")
    }

    /// Daemon → clients: [`crate::params::ParamReply`].
    pub fn params_reply(&self) -> ServiceName {
        self.name("params/reply")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_live_under_the_instance() {
        let n = ServiceNames::new("lab-1").unwrap();
        assert_eq!(n.actuation().as_str(), "galfenol/lab-1/io/actuation");
        assert_eq!(n.sensor_event().as_str(), "galfenol/lab-1/io/sensor-ready");
        assert_ne!(ServiceNames::new("a").unwrap().sensor(), ServiceNames::new("b").unwrap().sensor());
    }

    #[test]
    fn rejects_bad_instances() {
        for bad in ["", "a/b", "sp ace", &"x".repeat(65)] {
            assert!(ServiceNames::new(bad).is_err(), "{bad}");
        }
    }
}
