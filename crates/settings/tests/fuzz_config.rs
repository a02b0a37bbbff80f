//! Fuzzing the configuration parser (proptest): mutated shipped configs and arbitrary values for
//! every numeric key. Whatever the text, parsing returns (never panics), every error names the
//! file and a line that exists, and every accepted configuration builds its control laws and twins.
//!
//! CI runs the default number of cases; for a longer run:
//! `PROPTEST_CASES=100000 cargo test --release -p galfenol-settings --test fuzz_config`.

use galfenol_settings::{ConfigError, parse};
use proptest::prelude::*;
use std::path::Path;

fn shipped(name: &str) -> String {
    std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config").join(name)).unwrap()
}

fn cases() -> u32 {
    std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(512)
}

/// Parse and check the outcome's invariants.
fn parse_checked(text: &str) -> Result<(), TestCaseError> {
    let lines = text.lines().count().max(1);
    let outcome = std::panic::catch_unwind(|| parse(Path::new("fuzz.toml"), text));
    let Ok(result) = outcome else { return Err(TestCaseError::fail("parse panicked")) };
    match result {
        Ok(config) => {
            prop_assert!(!config.scenarios.is_empty());
            for s in &config.scenarios {
                let law = galfenol_control::ControlLaw::new(config.controller, s.reference.clone());
                prop_assert!(law.is_ok(), "accepted, but its control law does not build: {:?}", law.err());
                let twin = galfenol_twin::Twin::new(s.twin.clone());
                prop_assert!(twin.is_ok(), "accepted, but its twin does not build: {:?}", twin.err());
            }
        }
        Err(e) => {
            let shown = e.to_string();
            prop_assert!(shown.starts_with("fuzz.toml"), "the file is not named: {shown}");
            let located = match &e {
                ConfigError::Parse { problem, .. } => vec![problem.line],
                ConfigError::Invalid { problems, .. } => problems.iter().map(|p| p.line).collect(),
                ConfigError::Read { .. } | ConfigError::NotUtf8 { .. } => return Err(TestCaseError::fail("a read error from text")),
            };
            for line in located.into_iter().flatten() {
                prop_assert!(line >= 1 && line <= lines + 1, "line {line} of a {lines}-line file: {shown}");
            }
        }
    }
    Ok(())
}

/// One edit of a text.
#[derive(Debug, Clone)]
enum Edit {
    DeleteLine(usize),
    DuplicateLine(usize),
    SwapLines(usize, usize),
    InsertText(usize, String),
    TruncateAt(usize),
    ReplaceByte(usize, u8),
}

fn apply(text: &str, edits: &[Edit]) -> String {
    let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
    let mut out_bytes: Option<Vec<u8>> = None;
    for e in edits {
        let n = lines.len().max(1);
        match e {
            Edit::DeleteLine(i) if !lines.is_empty() => {
                lines.remove(i % n);
            }
            Edit::DuplicateLine(i) if !lines.is_empty() => {
                let l = lines[i % n].clone();
                lines.insert(i % n, l);
            }
            Edit::SwapLines(a, b) if !lines.is_empty() => lines.swap(a % n, b % n),
            Edit::InsertText(i, t) => lines.insert(i % (lines.len() + 1), t.clone()),
            Edit::TruncateAt(i) => {
                let joined = lines.join("\n");
                let cut = i % (joined.len() + 1);
                out_bytes = Some(joined.as_bytes()[..cut].to_vec());
            }
            Edit::ReplaceByte(i, b) => {
                let mut bytes = lines.join("\n").into_bytes();
                if !bytes.is_empty() {
                    let at = i % bytes.len();
                    bytes[at] = *b;
                }
                out_bytes = Some(bytes);
            }
            _ => {}
        }
        if let Some(bytes) = out_bytes.take() {
            lines = String::from_utf8_lossy(&bytes).lines().map(str::to_owned).collect();
        }
    }
    lines.join("\n")
}

fn edit() -> impl Strategy<Value = Edit> {
    let fragment = prop_oneof![
        Just("[controller]".to_owned()),
        Just("[[scenario]]".to_owned()),
        Just("name = \"1hz\"".to_owned()),
        Just("x = ".to_owned()),
        Just("sine = [{ amplitude_um = 1e300, frequency_hz = 0.0 }]".to_owned()),
        Just("\"".to_owned()),
        "[a-z_\\[\\]\\.= \"0-9{}-]{0,40}",
    ];
    prop_oneof![
        any::<usize>().prop_map(Edit::DeleteLine),
        any::<usize>().prop_map(Edit::DuplicateLine),
        (any::<usize>(), any::<usize>()).prop_map(|(a, b)| Edit::SwapLines(a, b)),
        (any::<usize>(), fragment).prop_map(|(i, t)| Edit::InsertText(i, t)),
        any::<usize>().prop_map(Edit::TruncateAt),
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Edit::ReplaceByte(i, b)),
    ]
}

/// A TOML number literal, in range or wildly out of it.
fn number() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<f64>().prop_map(|v| format!("{v:?}")),
        any::<i64>().prop_map(|v| v.to_string()),
        (-1e6..1e6f64).prop_map(|v| format!("{v:e}")),
        Just("nan".to_owned()),
        Just("inf".to_owned()),
        Just("-inf".to_owned()),
        Just("0".to_owned()),
        Just("-0.0".to_owned()),
        Just("1e-300".to_owned()),
        Just("18446744073709551616".to_owned()),
    ]
}

/// Every `key = <number>` line (and inline-table member) of a text, as (start, end) of the number.
fn number_spans(text: &str) -> Vec<(usize, usize)> {
    let bytes = text.as_bytes();
    let mut spans = Vec::new();
    let mut i = 0;
    while i + 2 < bytes.len() {
        if bytes[i] == b'=' && bytes[i + 1] == b' ' && (bytes[i + 2].is_ascii_digit() || bytes[i + 2] == b'-') {
            let start = i + 2;
            let mut end = start;
            while end < bytes.len() && (bytes[end].is_ascii_alphanumeric() || b".-+_".contains(&bytes[end])) {
                end += 1;
            }
            spans.push((start, end));
            i = end;
        } else {
            i += 1;
        }
    }
    spans
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(cases()))]

    #[test]
    fn mutated_shipped_configs(paper in any::<bool>(), edits in proptest::collection::vec(edit(), 1..6)) {
        let text = shipped(if paper { "paper.toml" } else { "default.toml" });
        parse_checked(&apply(&text, &edits))?;
    }

    #[test]
    fn arbitrary_numbers_for_numeric_keys(picks in proptest::collection::vec((any::<usize>(), number()), 1..4)) {
        let text = shipped("default.toml");
        let spans = number_spans(&text);
        prop_assume!(!spans.is_empty());
        let mut chosen: Vec<(usize, usize, String)> = picks.iter().map(|(i, v)| {
            let (s, e) = spans[i % spans.len()];
            (s, e, v.clone())
        }).collect();
        chosen.sort_by_key(|c| std::cmp::Reverse(c.0));
        chosen.dedup_by_key(|c| c.0);
        let mut mutated = text.clone();
        for (s, e, v) in chosen {
            mutated.replace_range(s..e, &v);
        }
        parse_checked(&mutated)?;
    }
}

#[test]
fn the_span_finder_finds_the_numbers() {
    // Guard against a fuzzer that silently mutates nothing.
    let text = shipped("default.toml");
    let spans = number_spans(&text);
    assert!(spans.len() > 40, "{} numeric values found", spans.len());
    assert!(spans.iter().any(|&(s, e)| &text[s..e] == "10000.0"));
}
