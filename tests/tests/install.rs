//! scripts/install and scripts/uninstall against a staging root: everything lands in its system
//! place, an edited configuration survives a reinstall, uninstall keeps it unless --purge.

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
        "etc/galfenol/galfenol.toml",
        "usr/local/share/doc/galfenol/README.md",
    ] {
        assert!(root.path().join(f).exists(), "{f} missing");
    }
    let config = root.path().join("etc/galfenol/galfenol.toml");
    std::fs::write(&config, "# edited by the lab\n").unwrap();
    let o = script("install", &["--root", r]);
    assert!(o.status.success());
    assert_eq!(std::fs::read_to_string(&config).unwrap(), "# edited by the lab\n", "reinstall must not overwrite the configuration");
    assert!(String::from_utf8_lossy(&o.stdout).contains("kept"));
    let o = script("uninstall", &["--root", r]);
    assert!(o.status.success());
    assert!(!root.path().join("usr/local/bin/galfenold").exists());
    assert!(!root.path().join("etc/systemd/system/galfenold.service").exists());
    assert!(config.exists(), "uninstall keeps the configuration");
    let o = script("uninstall", &["--root", r, "--purge"]);
    assert!(o.status.success());
    assert!(!config.exists());
    let o = script("install", &["--bogus"]);
    assert_eq!(o.status.code(), Some(2));
}
