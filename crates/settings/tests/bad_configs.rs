//! Issue 6 item 5: a table of bad configurations, each with the key it must name and words the
//! reason must contain. Every case must fail with a located message, never a panic.

use galfenol_settings::parse;
use std::path::Path;

fn lab() -> String {
    std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml")).unwrap()
}

include!("cases/bad_configs_table.rs");

#[test]
fn every_bad_configuration_names_its_key_and_reason() {
    assert!(CASES.len() >= 30);
    let text = lab();
    for &(what, from, to, key, reason) in CASES {
        assert!(text.contains(from), "test bug ({what}): `{from}` is not in default.toml");
        let broken = text.replacen(from, to, 1);
        let result = std::panic::catch_unwind(|| parse(Path::new("config/broken.toml"), &broken));
        let err =
            result.unwrap_or_else(|_| panic!("{what}: parsing panicked")).err().unwrap_or_else(|| panic!("{what}: accepted")).to_string();
        assert!(err.starts_with("config/broken.toml:"), "{what}: no file/line: {err}");
        assert!(err.contains(&format!("key `{key}`")), "{what}: does not name `{key}`: {err}");
        assert!(err.contains(reason), "{what}: reason lacks \"{reason}\": {err}");
        let line = err.split(':').nth(1).and_then(|l| l.parse::<usize>().ok());
        assert!(line.is_some_and(|l| l >= 1), "{what}: no line number: {err}");
    }
}

#[test]
fn empty_and_garbage_files_fail_cleanly() {
    for (what, text) in
        [("empty", ""), ("binary", "\u{0}\u{1}\u{2}"), ("not toml", "this is = = not toml"), ("only a family", "family = \"x\"")]
    {
        let err = parse(Path::new("x.toml"), text).err().unwrap_or_else(|| panic!("{what}: accepted"));
        assert!(err.to_string().starts_with("x.toml"), "{what}: {err}");
    }
}
