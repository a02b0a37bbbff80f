//! Live parameter sets (DESIGN §11): what may change while the daemon runs, and a change checked
//! with the configuration file's own validator and messages, all keys together or none.
//!
//! A change is made to the text of the configuration in effect (the file's, with earlier changes
//! applied) and the whole text is validated again, so a parameter set obeys exactly the rules of
//! the file. Only `[controller]` and `[model]` are live; anything else ("restart needed") is refused
//! naming the key. Pure text in, text and `Config` out: it never reads a file or talks to the bus.

use crate::error::{ConfigError, Located};
use crate::validate::Config;
use std::path::Path;
use toml_edit::{DocumentMut, Item, Table, Value};

/// The live tables.
pub const LIVE_TABLES: [&str; 2] = ["controller", "model"];

/// Keys inside the live tables that are not live, with why (DESIGN §11): the rate sets the loop's
/// period, and a limit that protects the stage is configuration an operator changes with a
/// restart, never a tuning knob. (The displacement, following-error and clamp limits are in
/// `[daemon]`, which is not live at all.)
pub const NOT_LIVE_KEYS: [(&str, &str); 3] = [
    ("controller.sample_rate_hz", "the sample rate sets the loop's period"),
    (
        "controller.lookahead",
        "the daemon does not send predicted commands yet: the look-ahead runs in-process only, in `galfenol experiment --stall-at-s`",
    ),
    (
        "controller.command_limit_v",
        "the command limit is the DAC ceiling that protects the stage: a limit is configuration, not a tuning knob",
    ),
];

/// The configuration in effect: its text (for the next change) and its validated form.
#[derive(Debug, Clone)]
pub struct LiveConfig {
    pub text: String,
    pub config: Config,
}

/// One refused key (or the whole set), with the reason, in the file's words.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Refusal {
    /// The key, `controller.dob.bandwidth_hz`, when one is to blame.
    pub key: Option<String>,
    pub reason: String,
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.key {
            Some(k) => write!(f, "{k}: {}", self.reason),
            None => f.write_str(&self.reason),
        }
    }
}

fn refusal(key: impl Into<String>, reason: impl Into<String>) -> Refusal {
    Refusal { key: Some(key.into()), reason: reason.into() }
}

/// Why `key` may not change while the daemon runs, if it may not.
pub fn not_live(key: &str) -> Option<String> {
    let table = key.split('.').next().unwrap_or("");
    if !LIVE_TABLES.contains(&table) {
        return Some(format!(
            "not live: restart needed (only {} change while the daemon runs)",
            LIVE_TABLES.map(|t| format!("[{t}]")).join(" and ")
        ));
    }
    // A key, or every key of a table (`controller.lookahead` covers `controller.lookahead.enabled`).
    NOT_LIVE_KEYS
        .iter()
        .find(|(k, _)| key == *k || key.strip_prefix(k).is_some_and(|rest| rest.starts_with('.')))
        .map(|(_, why)| format!("not live: restart needed ({why})"))
}

/// A value as written after `KEY=`: TOML (`450`, `true`, `"hob"`, `[1, 2]`), or a bare word
/// taken as a string (`hob`).
fn parse_value(text: &str) -> Value {
    let text = text.trim();
    text.parse::<Value>().unwrap_or_else(|_| Value::from(text))
}

/// Put `value` at `parts` under `table`, creating tables on the way.
fn insert(table: &mut Table, parts: &[&str], value: Value) -> Result<(), String> {
    match parts {
        [] => Err("an empty key".into()),
        [last] => {
            table[*last] = Item::Value(value);
            Ok(())
        }
        [first, rest @ ..] => match table.entry(first).or_insert_with(|| Item::Table(Table::new())).as_table_mut() {
            Some(t) => insert(t, rest, value),
            None => Err(format!("`{first}` is a value, not a table")),
        },
    }
}

/// The refusals of a validation error, each with its key (no file or line: the set has none).
fn refusals(e: ConfigError) -> Vec<Refusal> {
    let from = |p: &Located| Refusal { key: p.key.clone(), reason: p.message.clone() };
    match e {
        ConfigError::Invalid { problems, .. } => problems.iter().map(from).collect(),
        ConfigError::Parse { problem, .. } => vec![from(&problem)],
        other => vec![Refusal { key: None, reason: other.to_string() }],
    }
}

fn validated(source_dir: &Path, text: String) -> Result<LiveConfig, Vec<Refusal>> {
    crate::parse_in(source_dir, Path::new("<parameter set>"), &text).map(|config| LiveConfig { text, config }).map_err(refusals)
}

impl LiveConfig {
    /// The configuration file's text and what it validated to.
    pub fn new(text: String, config: Config) -> Self {
        Self { text, config }
    }

    /// `KEY=VALUE` assignments, all applied together or none.
    pub fn set(&self, assignments: &[String]) -> Result<LiveConfig, Vec<Refusal>> {
        let mut doc: DocumentMut = self
            .text
            .parse()
            .map_err(|e| vec![Refusal { key: None, reason: format!("the configuration in effect does not parse: {e}") }])?;
        let mut refused = Vec::new();
        for a in assignments {
            let Some((key, value)) = a.split_once('=') else {
                refused.push(Refusal { key: None, reason: format!("\"{a}\" is not KEY=VALUE") });
                continue;
            };
            let key = key.trim();
            if key.is_empty() || key.split('.').any(str::is_empty) {
                refused.push(refusal(key, "not a key path (like controller.dob.bandwidth_hz)"));
                continue;
            }
            if let Some(reason) = not_live(key) {
                refused.push(refusal(key, reason));
                continue;
            }
            let parts: Vec<&str> = key.split('.').collect();
            if let Err(reason) = insert(doc.as_table_mut(), &parts, parse_value(value)) {
                refused.push(refusal(key, reason));
            }
        }
        if !refused.is_empty() {
            return Err(refused);
        }
        validated(&self.config.source_dir, doc.to_string())
    }

    /// A parameter-set file (`[controller]` and/or `[model]` tables, the configuration's format):
    /// its keys replace the ones in effect, all together or none. `path` names the file in
    /// messages about its own syntax.
    pub fn apply(&self, path: &Path, file_text: &str) -> Result<LiveConfig, Vec<Refusal>> {
        let file: DocumentMut =
            file_text.parse().map_err(|e| vec![Refusal { key: None, reason: format!("{}: not valid TOML: {e}", path.display()) }])?;
        let mut assignments = Vec::new();
        let mut refused = Vec::new();
        fn flatten(prefix: &str, table: &Table, out: &mut Vec<(String, String)>) {
            for (k, item) in table.iter() {
                let key = if prefix.is_empty() { k.to_owned() } else { format!("{prefix}.{k}") };
                match item {
                    Item::Table(t) => flatten(&key, t, out),
                    Item::Value(v) => out.push((key, v.to_string())),
                    _ => {}
                }
            }
        }
        let mut pairs = Vec::new();
        flatten("", file.as_table(), &mut pairs);
        let current: Option<DocumentMut> = self.text.parse().ok();
        let value_now = |key: &str| -> Option<String> {
            let mut item = current.as_ref()?.as_item();
            for part in key.split('.') {
                item = item.get(part)?;
            }
            item.as_value().map(|v| v.to_string().trim().to_owned())
        };
        for (key, value) in pairs {
            match not_live(&key) {
                // A file saved from `params` repeats keys that are not live: the same value is fine.
                Some(_) if value_now(&key).as_deref() == Some(value.trim()) => {}
                Some(reason) => refused.push(refusal(key, reason)),
                None => assignments.push(format!("{key}={}", value.trim())),
            }
        }
        if !refused.is_empty() {
            return Err(refused);
        }
        if assignments.is_empty() {
            return Err(vec![Refusal { key: None, reason: format!("{}: no [controller] or [model] key in it", path.display()) }]);
        }
        self.set(&assignments)
    }

    /// The live tables of the configuration in effect, as TOML (what `galfenol params` shows and
    /// `apply` takes back).
    pub fn live_toml(&self) -> String {
        let Ok(doc) = self.text.parse::<DocumentMut>() else { return String::new() };
        let mut out = DocumentMut::new();
        for t in LIVE_TABLES {
            if let Some(item) = doc.get(t) {
                out[t] = item.clone();
            }
        }
        out.to_string()
    }

    /// The live keys whose values differ from `other`'s: `key: ours → theirs`, sorted.
    pub fn diff(&self, other: &LiveConfig) -> Vec<String> {
        diff_texts(&self.text, &other.text)
    }
}

/// Every leaf key of the live tables of a configuration (or parameter-set) text, with its value,
/// sorted by key (`controller.dob.bandwidth_hz` → `600.0`). A text that does not parse has none.
pub fn flatten_live(text: &str) -> std::collections::BTreeMap<String, toml_edit::Value> {
    fn walk(prefix: &str, table: &Table, out: &mut std::collections::BTreeMap<String, toml_edit::Value>) {
        for (k, item) in table.iter() {
            let key = if prefix.is_empty() { k.to_owned() } else { format!("{prefix}.{k}") };
            match item {
                Item::Table(t) => walk(&key, t, out),
                Item::Value(v) => {
                    out.insert(key, v.clone());
                }
                _ => {}
            }
        }
    }
    let mut out = std::collections::BTreeMap::new();
    if let Ok(doc) = text.parse::<DocumentMut>() {
        for t in LIVE_TABLES {
            if let Some(table) = doc.get(t).and_then(Item::as_table) {
                walk(t, table, &mut out);
            }
        }
    }
    out
}

/// The live keys whose values differ between two configuration (or parameter-set) texts:
/// `key: a's → b's`, sorted; a key one of them lacks is `(unset)` there.
pub fn diff_texts(a: &str, b: &str) -> Vec<String> {
    fn flat(text: &str) -> std::collections::BTreeMap<String, String> {
        flatten_live(text).into_iter().map(|(k, v)| (k, v.to_string().trim().to_owned())).collect()
    }
    let (a, b) = (flat(a), flat(b));
    let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    keys.into_iter()
        .filter(|k| a.get(*k) != b.get(*k))
        .map(|k| format!("{k}: {} → {}", a.get(k).map_or("(unset)", String::as_str), b.get(k).map_or("(unset)", String::as_str)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lab() -> LiveConfig {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
        let text = std::fs::read_to_string(&path).unwrap();
        let config = crate::parse(&path, &text).unwrap();
        LiveConfig::new(text, config)
    }

    #[test]
    fn a_set_applies_all_its_keys_or_none() {
        let base = lab();
        let new = base.set(&["controller.dob.bandwidth_hz=450".into(), "controller.kind=hob".into()]).unwrap();
        assert_eq!(new.config.controller.kind, galfenol_control::ControllerKind::Hob);
        assert!(
            matches!(new.config.controller.dob.q, galfenol_control::QFilterKind::FourthOrder { bandwidth_hz, .. } if bandwidth_hz == 450.0)
        );
        assert_eq!(base.diff(&new), vec!["controller.dob.bandwidth_hz: 600.0 → 450", "controller.kind: \"hobdob\" → \"hob\""]);
        // The third key is bad: nothing applies.
        let e = base
            .set(&["controller.dob.bandwidth_hz=450".into(), "controller.kind=hob".into(), "controller.dob.damping=-1".into()])
            .unwrap_err();
        assert_eq!(e.len(), 1);
        assert_eq!(e[0].key.as_deref(), Some("controller.dob.damping"), "{e:?}");
    }

    #[test]
    fn refusals_name_the_key_and_say_why_in_the_files_words() {
        let base = lab();
        let e = base.set(&["daemon.priority=90".into(), "controller.sample_rate_hz=5000".into()]).unwrap_err();
        assert_eq!(
            e[0].to_string(),
            "daemon.priority: not live: restart needed (only [controller] and [model] change while the daemon runs)"
        );
        assert!(e[1].to_string().starts_with("controller.sample_rate_hz: not live: restart needed"), "{}", e[1]);
        // A limit that protects the stage is not a tuning knob (DESIGN §11), up or down.
        for value in ["80", "5"] {
            let e = base.set(&[format!("controller.command_limit_v={value}")]).unwrap_err();
            assert_eq!(e[0].key.as_deref(), Some("controller.command_limit_v"));
            assert!(e[0].reason.starts_with("not live: restart needed (the command limit"), "{}", e[0]);
        }
        // A table not live as a whole: each of its keys.
        for key in ["controller.lookahead.enabled=true", "controller.lookahead.horizon_ticks=50"] {
            let e = base.set(&[key.into()]).unwrap_err();
            assert!(e[0].reason.contains("the daemon does not send predicted commands yet"), "{}", e[0]);
        }
        assert!(not_live("controller.lookaheadx").is_none(), "a prefix of a name is not the table");
        let e = base.apply(Path::new("limits.toml"), "[controller]\ncommand_limit_v = 80.0\n").unwrap_err();
        assert!(e[0].to_string().starts_with("controller.command_limit_v: not live"), "{}", e[0]);
        for key in ["daemon.max_abs_displacement_um=1000", "daemon.max_tracking_error_um=10", "daemon.max_clamped_ticks=100000"] {
            let e = base.set(&[key.into()]).unwrap_err();
            assert!(e[0].reason.starts_with("not live: restart needed"), "{key}: {}", e[0]);
        }
        let e = base.set(&["controller.dob.bandwidht_hz=450".into()]).unwrap_err();
        assert!(e[0].to_string().contains("bandwidht_hz"), "unknown key named: {}", e[0]);
        let e = base.set(&["controller.kind=fast".into()]).unwrap_err();
        assert!(e[0].to_string().contains("controller.kind") && e[0].to_string().contains("fast"), "{}", e[0]);
        let e = base.set(&["controller.dob.bandwidth_hz=\"high\"".into()]).unwrap_err();
        assert!(e[0].to_string().contains("bandwidth_hz"), "wrong type named: {}", e[0]);
        let e = base.set(&["no equals sign".into()]).unwrap_err();
        assert!(e[0].to_string().contains("is not KEY=VALUE"));
    }

    #[test]
    fn a_parameter_file_is_the_configurations_format() {
        let base = lab();
        let new =
            base.apply(Path::new("tuned.toml"), "[controller.dob]\nbandwidth_hz = 300.0\n[model.amplifier]\ntime_constant_s = 1.6e-3\n");
        let new = new.unwrap_or_else(|e| panic!("{e:?}"));
        assert_eq!(base.diff(&new).len(), 2, "{:?}", base.diff(&new));
        let e = base.apply(Path::new("bad.toml"), "[daemon]\ncpu = 0\n").unwrap_err();
        assert_eq!(e[0].key.as_deref(), Some("daemon.cpu"));
        let e = base.apply(Path::new("broken.toml"), "[controller\n").unwrap_err();
        assert!(e[0].reason.starts_with("broken.toml: not valid TOML"), "{}", e[0]);
        // What `params` shows is a file `apply` takes back unchanged.
        let round = base.apply(Path::new("params.toml"), &base.live_toml()).unwrap();
        assert!(base.diff(&round).is_empty(), "{:?}", base.diff(&round));
    }
}
