//! The configuration each of the load test's daemon runs gets: the lab's own, with
//! `[controller.lookahead] enabled` set to the run's choice (its other keys kept), and every file
//! it names by a relative path (`daemon.parameter_file`, a scenario's reference `path`) made
//! absolute, since the copy lives in the output directory, not beside the original.
//!
//! Pure: text in, text out. It never reads or writes a file.

use std::path::Path;

/// `text` (the configuration found in `source_dir`) with the look-ahead `enabled` or not; an
/// error says what in the text is in the way.
pub(super) fn lookahead_config_text(text: &str, source_dir: &Path, enabled: bool) -> Result<String, String> {
    let mut doc: toml_edit::DocumentMut = text.parse().map_err(|e| format!("not valid TOML: {e}"))?;
    let absolute = |path: &str| -> Option<String> {
        let p = Path::new(path);
        (!p.is_absolute()).then(|| source_dir.join(p).display().to_string())
    };
    if let Some(daemon) = doc.get_mut("daemon").and_then(|d| d.as_table_like_mut())
        && let Some(file) = daemon.get("parameter_file").and_then(|v| v.as_str()).and_then(absolute)
    {
        daemon.insert("parameter_file", toml_edit::value(file));
    }
    if let Some(scenarios) = doc.get_mut("scenario").and_then(|s| s.as_array_of_tables_mut()) {
        for s in scenarios.iter_mut() {
            if let Some(reference) = s.get_mut("reference").and_then(|r| r.as_table_like_mut())
                && let Some(path) = reference.get("path").and_then(|v| v.as_str()).and_then(absolute)
            {
                reference.insert("path", toml_edit::value(path));
            }
        }
    }
    let controller = doc.entry("controller").or_insert_with(toml_edit::table).as_table_like_mut().ok_or("`controller` is not a table")?;
    let lookahead = controller.entry("lookahead").or_insert_with(toml_edit::table);
    if let Some(t) = lookahead.as_table_mut() {
        // An empty [controller.lookahead] header would otherwise be left out.
        t.set_implicit(false);
    }
    let lookahead = lookahead.as_table_like_mut().ok_or("`controller.lookahead` is not a table")?;
    lookahead.insert("enabled", toml_edit::value(enabled));
    Ok(doc.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_copy_sets_only_enabled_and_finds_the_originals_files() {
        let text = "family = \"lab\"\n[daemon]\nparameter_file = \"state/params.toml\"\n[controller]\nkind = \"hobdob\"\n[controller.lookahead]\nhorizon_ticks = 40\n\n[[scenario]]\nname = \"a\"\n[scenario.reference]\nkind = \"file\"\npath = \"references/a.csv\"\n\n[[scenario]]\nname = \"b\"\n[scenario.reference]\nkind = \"file\"\npath = \"/data/b.csv\"\n";
        let on: toml_edit::DocumentMut = lookahead_config_text(text, Path::new("/lab/config"), true).unwrap().parse().unwrap();
        let l = &on["controller"]["lookahead"];
        assert_eq!((l["enabled"].as_bool(), l["horizon_ticks"].as_integer()), (Some(true), Some(40)));
        assert_eq!(on["controller"]["kind"].as_str(), Some("hobdob"));
        assert_eq!(on["daemon"]["parameter_file"].as_str(), Some("/lab/config/state/params.toml"));
        assert_eq!(on["scenario"][0]["reference"]["path"].as_str(), Some("/lab/config/references/a.csv"));
        assert_eq!(on["scenario"][1]["reference"]["path"].as_str(), Some("/data/b.csv"), "an absolute path stays");
        let off: toml_edit::DocumentMut = lookahead_config_text(text, Path::new("/lab/config"), false).unwrap().parse().unwrap();
        assert_eq!(off["controller"]["lookahead"]["enabled"].as_bool(), Some(false));
    }

    #[test]
    fn a_configuration_without_the_table_gets_it_and_the_shipped_one_validates_both_ways() {
        let on: toml_edit::DocumentMut = lookahead_config_text("family = \"x\"\n", Path::new("."), true).unwrap().parse().unwrap();
        assert_eq!(on["controller"]["lookahead"]["enabled"].as_bool(), Some(true));
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        let text = std::fs::read_to_string(dir.join("default.toml")).unwrap();
        for enabled in [true, false] {
            let variant = lookahead_config_text(&text, &dir, enabled).unwrap();
            let config = galfenol_settings::parse(Path::new("variant.toml"), &variant).unwrap();
            assert_eq!(config.controller.lookahead.is_some(), enabled);
        }
    }

    #[test]
    fn what_is_in_the_way_is_named() {
        assert!(lookahead_config_text("controller = 3\n", Path::new("."), true).unwrap_err().contains("`controller` is not a table"));
        assert!(
            lookahead_config_text("[controller]\nlookahead = true\n", Path::new("."), true)
                .unwrap_err()
                .contains("`controller.lookahead` is not a table")
        );
        assert!(lookahead_config_text("[controller\n", Path::new("."), true).unwrap_err().contains("not valid TOML"));
    }
}
