//! Configuration of the galfenol stack: one TOML format for experiments, the daemon and the plant
//! simulator.
//!
//! Two stages, as in DESIGN and the style guide: [`raw`] mirrors the file (serde, unknown keys
//! rejected), [`validate`] checks every value and builds [`Config`], the only type the rest of the
//! stack accepts. Every error names the file, the line, the key and the reason ([`ConfigError`]).
//! This crate reads the one file it is given and nothing else; it never starts anything.

pub mod error;
pub mod live;
pub mod location;
pub mod machine;
pub mod raw;
pub mod reference_check;
pub mod reference_file;
pub mod validate;

pub use error::{ConfigError, Problem};
pub use location::KeyPath;
pub use validate::{
    Config, DaemonConfig, OverrunPolicy, PlacementProblem, PlantSimConfig, RecoveryPolicy, Scenario, TimingMode, WaitMode,
    placement_problems,
};

use std::path::Path;

/// Read, parse and validate a configuration file.
pub fn load(path: &Path) -> Result<Config, ConfigError> {
    parse(path, &read(path)?)
}

/// Every `file` reference's points, read before validation (which reads nothing); a unit or gap
/// that is itself invalid is read with its default, and validation refuses it.
fn read_reference_files(source_dir: &Path, raw: &raw::RawConfig) -> validate::ReferenceFiles {
    let mut files = validate::ReferenceFiles::new();
    for (i, s) in raw.scenario.iter().enumerate() {
        let Some(r) = s.reference.as_ref().filter(|r| r.kind == "file") else { continue };
        let Some(path) = &r.path else { continue };
        let scale_m =
            validate::POSITION_UNITS.iter().find(|(name, _)| Some(*name) == r.position_unit.as_deref()).map_or(1.0, |&(_, scale)| scale);
        let spec = reference_file::FileSpec {
            time_column: r.time_column.as_deref().unwrap_or("t_s"),
            column: r.column.as_deref().unwrap_or("x_m"),
            scale_m,
            max_gap_s: r.max_gap_s.filter(|g| g.is_finite() && *g > 0.0).unwrap_or(validate::DEFAULT_MAX_GAP_S),
            min_points: galfenol_control::reference::samples::MIN_POINTS,
        };
        files.insert(i, reference_file::read(&source_dir.join(path), &spec));
    }
    files
}

/// The file's text; a byte that is not UTF-8 is reported with its line and column.
fn read(path: &Path) -> Result<String, ConfigError> {
    let bytes = std::fs::read(path).map_err(|cause| ConfigError::Read { path: path.to_path_buf(), cause })?;
    String::from_utf8(bytes).map_err(|e| {
        let at = e.utf8_error().valid_up_to();
        let bytes = e.as_bytes();
        let valid = std::str::from_utf8(&bytes[..at]).expect("valid up to here");
        let line = valid.matches('\n').count() + 1;
        let column = valid.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
        ConfigError::NotUtf8 { path: path.to_path_buf(), line, column, byte: bytes[at] }
    })
}

/// Parse and validate configuration text; `path` names it in messages, and its directory is where
/// `file` references are found.
pub fn parse(path: &Path, text: &str) -> Result<Config, ConfigError> {
    parse_with(path, text, |_| Vec::new())
}

/// [`parse`] with `file` references found in `source_dir` (text that is not a file's, such as a
/// live parameter set over one).
pub fn parse_in(source_dir: &Path, name: &Path, text: &str) -> Result<Config, ConfigError> {
    parse_from(source_dir, name, text, |_| Vec::new())
}

/// [`load`], then `machine_check` (e.g. "does this CPU exist here?"), whose problems are reported
/// with file, line and key like any other.
pub fn load_with(path: &Path, machine_check: impl Fn(&Config) -> Vec<Problem>) -> Result<Config, ConfigError> {
    parse_with(path, &read(path)?, machine_check)
}

fn parse_with(path: &Path, text: &str, machine_check: impl Fn(&Config) -> Vec<Problem>) -> Result<Config, ConfigError> {
    parse_from(path.parent().unwrap_or(Path::new("")), path, text, machine_check)
}

fn parse_from(source_dir: &Path, path: &Path, text: &str, machine_check: impl Fn(&Config) -> Vec<Problem>) -> Result<Config, ConfigError> {
    let map = location::SourceMap::new(text);
    let raw: raw::RawConfig = toml::from_str(text).map_err(|e| ConfigError::from_toml(path, &map, &e))?;
    let files = read_reference_files(source_dir, &raw);
    let config = validate::validate(&raw, &files, source_dir).map_err(|problems| ConfigError::invalid(path, &map, problems))?;
    let problems = machine_check(&config);
    if problems.is_empty() { Ok(config) } else { Err(ConfigError::invalid(path, &map, problems)) }
}
