//! scripts/install and scripts/uninstall against a staging root: everything lands in its system
//! place, the installed configuration loads and keeps its tuned parameters in the unit's state
//! directory, an edited configuration survives a reinstall, uninstall keeps it unless --purge.
//! (tests/tests/systemd_real.rs runs both scripts for real, in a booted container.)

use galfenol_tests::repo_file;
use std::process::Command;

fn script(name: &str, args: &[&str]) -> std::process::Output {
    Command::new("bash").arg(repo_file(&format!("scripts/{name}"))).args(args).output().unwrap()
}

#[test]
fn install_reinstall_uninstall_purge() {
    let root = tempfile::tempdir().unwrap();
    let r = root.path().to_str().unwrap();
    let o = script("install", &["--root", r]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in [
        "usr/local/bin/galfenold",
        "usr/local/bin/galfenol-plant-sim",
        "usr/local/bin/galfenol",
        "etc/systemd/system/galfenold.service",
        "etc/systemd/system/galfenol-plant-sim.service",
        "etc/tmpfiles.d/galfenol.conf",
        "etc/udev/rules.d/60-galfenol.rules",
        "etc/galfenol/galfenol.toml",
        "usr/local/share/doc/galfenol/README.md",
        "usr/local/share/doc/galfenol/CHANGELOG.md",
        "usr/local/share/doc/galfenol/config/README.md",
        "usr/local/share/doc/galfenol/docs/deploying.md",
    ] {
        assert!(root.path().join(f).exists(), "{f} missing");
    }
    let config = root.path().join("etc/galfenol/galfenol.toml");
    // The installed configuration is the default with the parameter file in the state directory
    // the daemon's unit makes writable (StateDirectory=galfenol), and it loads.
    let installed = galfenol_settings::load(&config).unwrap_or_else(|e| panic!("the installed configuration does not load: {e}"));
    assert_eq!(installed.daemon.parameter_file.as_deref(), Some(std::path::Path::new("/var/lib/galfenol/parameters.toml")));
    let unit = std::fs::read_to_string(root.path().join("etc/systemd/system/galfenold.service")).unwrap();
    assert!(
        unit.contains("StateDirectory=galfenol\n") && unit.contains("--trace-dir %S/galfenol"),
        "runs.csv and the parameter file share the state directory"
    );
    let rule = std::fs::read_to_string(root.path().join("etc/udev/rules.d/60-galfenol.rules")).unwrap();
    assert!(rule.contains("KERNEL==\"cpu_dma_latency\"") && rule.contains("GROUP=\"galfenol\""), "{rule}");
    std::fs::write(&config, "# edited by the lab\n").unwrap();
    let o = script("install", &["--root", r]);
    assert!(o.status.success());
    assert_eq!(std::fs::read_to_string(&config).unwrap(), "# edited by the lab\n", "reinstall must not overwrite the configuration");
    assert!(String::from_utf8_lossy(&o.stdout).contains("kept"));
    assert!(String::from_utf8_lossy(&o.stdout).contains("sets no daemon.parameter_file"), "a kept file without one is pointed out");
    let o = script("uninstall", &["--root", r]);
    assert!(o.status.success());
    assert!(!root.path().join("usr/local/bin/galfenold").exists());
    assert!(!root.path().join("etc/systemd/system/galfenold.service").exists());
    assert!(!root.path().join("etc/udev/rules.d/60-galfenol.rules").exists());
    assert!(config.exists(), "uninstall keeps the configuration");
    let o = script("uninstall", &["--root", r, "--purge"]);
    assert!(o.status.success());
    assert!(!config.exists());
    let o = script("install", &["--bogus"]);
    assert_eq!(o.status.code(), Some(2));
}
