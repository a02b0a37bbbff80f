//! The build and the test step resolve one feature set for every dependency.
//!
//! With resolver 2, `cargo test --workspace` turns on the dev-dependencies' features and
//! `cargo build --workspace --bins` does not. When a dev-dependency (criterion, proptest) adds a
//! feature to a crate the binaries use, every crate above it is compiled twice, once for
//! `scripts/run` and once for `scripts/test`: regex-automata -> tracing-subscriber, zenoh and the
//! CLI cost about five minutes on 2 cores.
//! `tests/Cargo.toml` names those features as normal dependencies; this test says which one
//! to add when a dependency change brings the split back. It must never build anything.

use galfenol_tests::repo_root;
use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

/// package "name vX.Y.Z" -> the feature lists it is resolved with (host and target may differ).
fn features(edges: &str) -> BTreeMap<String, BTreeSet<String>> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .current_dir(repo_root())
        .args(["tree", "--workspace", "--offline", "--prefix", "none", "-f", "{p}|{f}", "-e", edges])
        .output()
        .expect("cargo tree runs");
    assert!(out.status.success(), "cargo tree -e {edges}: {}", String::from_utf8_lossy(&out.stderr));
    let mut map: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let line = line.replace(" (*)", "").replace(" (proc-macro)", "");
        let Some((package, features)) = line.split_once('|') else { continue };
        if package.contains(" (/") {
            continue; // our own crates
        }
        map.entry(package.trim().to_string()).or_default().insert(features.trim().to_string());
    }
    map
}

#[test]
fn dev_dependencies_add_no_feature_to_the_binaries_dependencies() {
    let build = features("no-dev");
    let test = features("normal,build,dev");
    assert!(build.len() > 100, "cargo tree listed {} packages", build.len());
    let split: Vec<String> = build
        .iter()
        .filter_map(|(package, built)| {
            let tested = test.get(package)?;
            (tested != built).then(|| format!("{package}: build {built:?}, test {tested:?}"))
        })
        .collect();
    assert!(
        split.is_empty(),
        "the test step would compile these (and every crate above them) a second time; name the \
         missing features as normal dependencies in tests/Cargo.toml:\n{}",
        split.join("\n")
    );
}
