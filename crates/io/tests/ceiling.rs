//! The command ceiling is a required setting of every I/O process built on `galfenol-io`: a
//! ceiling that cannot be one is refused with a clear error, by the constructor and by `serve`
//! itself (for options built field by field), before any port exists.

use galfenol_bus::ServiceNames;
use galfenol_io::{Device, DeviceError, Reading, RunClock, ServeError, ServeOptions};
use std::path::Path;
use std::sync::atomic::AtomicBool;

/// A device that must never be touched.
struct Untouched;

impl Device for Untouched {
    fn sample_flags(&self) -> u32 {
        0
    }
    fn is_hardware(&self) -> bool {
        true
    }
    fn start_run(&mut self, _: u32, _: RunClock, _: u64) -> Result<(), DeviceError> {
        panic!("a refused ceiling started a run")
    }
    fn sample_at(&mut self, _: u64) -> Reading {
        panic!("a refused ceiling sampled")
    }
    fn apply_at(&mut self, _: u64, _: f64) {
        panic!("a refused ceiling applied a command")
    }
    fn apply_safe_state(&mut self, _: u64) {
        panic!("a refused ceiling applied the safe state")
    }
}

fn lab_config() -> galfenol_settings::Config {
    galfenol_settings::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml")).unwrap()
}

#[test]
fn a_ceiling_that_is_not_finite_and_positive_is_refused_before_a_port_opens() {
    let config = lab_config();
    for bad in [0.0, -10.0, f64::NAN, f64::INFINITY] {
        let e = ServeOptions::from_config(&config, "test", bad).unwrap_err();
        assert!(e.to_string().contains("must be a finite number of volts above 0"), "{bad}: {e}");
        // Built field by field with a bad ceiling: `serve` refuses it, and never calls on_ready.
        let mut opts = ServeOptions::from_config(&config, "test", 10.0).unwrap();
        assert_eq!(opts.command_ceiling_v, 10.0);
        opts.command_ceiling_v = bad;
        let names = ServiceNames::new(&format!("t-io-ceiling-{}", std::process::id())).unwrap();
        let mut ready = false;
        let err = galfenol_io::serve(&mut Untouched, &opts, &names, &AtomicBool::new(true), || ready = true, |_| 1).unwrap_err();
        assert!(matches!(err, ServeError::Contract(galfenol_io::ContractError::Ceiling(_))), "{bad}: {err:?}");
        assert!(err.to_string().contains("command ceiling"), "{err}");
        assert!(!ready, "on_ready was called: ports were opened");
    }
}

#[test]
fn the_simulator_configuration_carries_its_ceiling() {
    let config = lab_config();
    let opts = ServeOptions::from_config(&config, "test", config.plant_sim.command_ceiling_v).unwrap();
    assert_eq!(opts.command_ceiling_v, 10.0);
}
