//! Shared helpers of the end-to-end tests: where the repository and its files are.
//!
//! Test support only; never shipped.

use std::path::{Path, PathBuf};

/// The repository root.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").canonicalize().expect("repository root")
}

/// A file of the repository.
pub fn repo_file(relative: &str) -> PathBuf {
    repo_root().join(relative)
}

/// Load a shipped config after replacing text in it (to derive variants, e.g. the nominal twin).
pub fn config_variant(relative: &str, replacements: &[(&str, &str)]) -> galfenol_settings::Config {
    let mut text = std::fs::read_to_string(repo_file(relative)).expect("shipped config");
    for (from, to) in replacements {
        assert!(text.contains(from), "test bug: `{from}` not in {relative}");
        text = text.replace(from, to);
    }
    galfenol_settings::parse(Path::new(relative), &text).expect("variant config is valid")
}
