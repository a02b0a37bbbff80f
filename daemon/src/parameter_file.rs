//! `daemon.parameter_file`: the parameter set in effect, kept across restarts (DESIGN §11). Each
//! accepted set is written atomically (a temporary file beside it, fsync, rename, fsync of the
//! directory), so a crash leaves the previous set or the new one, never a mix; at start it is
//! applied on top of the configuration like `galfenol apply`, and a file that does not parse or
//! validate is refused with its reasons (line included) while the daemon starts from the
//! configuration alone, saying so.
//!
//! Off the real-time thread only (start-up and the tuning thread).

use galfenol_settings::live::LiveConfig;
use std::io::Write;
use std::path::Path;

/// Why the file could not be written.
#[derive(Debug, thiserror::Error)]
#[error("cannot write the parameter file {}: {cause}", path.display())]
pub struct SaveError {
    pub path: std::path::PathBuf,
    pub cause: std::io::Error,
}

const HEADER: &str = "# galfenol parameter set, written by galfenold; generation ";

/// Write `live`'s set as generation `generation`, atomically.
pub fn save(path: &Path, generation: u64, live: &LiveConfig) -> Result<(), SaveError> {
    let err = |cause| SaveError { path: path.to_owned(), cause };
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let tmp = dir.join(format!(".{}.tmp", path.file_name().and_then(|n| n.to_str()).unwrap_or("parameters")));
    let text = format!("{HEADER}{generation}\n{}", live.live_toml());
    let mut f = std::fs::File::create(&tmp).map_err(err)?;
    f.write_all(text.as_bytes()).map_err(err)?;
    f.sync_all().map_err(err)?;
    drop(f);
    std::fs::rename(&tmp, path).map_err(err)?;
    std::fs::File::open(dir).and_then(|d| d.sync_all()).map_err(err)?;
    Ok(())
}

/// Apply the file's set on top of `base`; returns the set and its generation. A missing file is
/// the configuration alone (generation 0); a bad one is refused and logged with its reasons.
pub fn load(path: &Path, base: LiveConfig) -> (LiveConfig, u64) {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            tracing::info!(file = %path.display(), "no parameter file yet: the configuration's parameters");
            return (base, 0);
        }
        Err(e) => {
            tracing::error!(file = %path.display(), "cannot read the parameter file ({e}); starting from the configuration alone");
            return (base, 0);
        }
    };
    let generation = text.lines().next().and_then(|l| l.strip_prefix(HEADER)).and_then(|g| g.trim().parse().ok()).unwrap_or(0);
    match base.apply(path, &text) {
        Ok(live) => {
            tracing::info!(file = %path.display(), generation, "parameter set loaded: {}", base.diff(&live).join("; "));
            (live, generation)
        }
        Err(refusals) => {
            tracing::error!(
                file = %path.display(),
                "the parameter file is refused, starting from the configuration alone: {}",
                refusals.iter().map(ToString::to_string).collect::<Vec<_>>().join("; ")
            );
            (base, 0)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lab() -> LiveConfig {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/default.toml");
        let text = std::fs::read_to_string(&path).unwrap();
        LiveConfig::new(text.clone(), galfenol_settings::parse(&path, &text).unwrap())
    }

    #[test]
    fn a_saved_set_loads_back_and_a_corrupt_one_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("params.toml");
        assert_eq!(load(&path, lab()).1, 0, "no file: the configuration");
        let tuned = lab().set(&["controller.dob.bandwidth_hz=450".into()]).unwrap();
        save(&path, 7, &tuned).unwrap();
        let (loaded, generation) = load(&path, lab());
        assert_eq!(generation, 7);
        assert!(lab().diff(&loaded) == vec!["controller.dob.bandwidth_hz: 600.0 → 450".to_owned()], "{:?}", lab().diff(&loaded));
        assert!(std::fs::read_dir(dir.path()).unwrap().count() == 1, "no temporary file left");
        std::fs::write(&path, "[controller.dob]\nbandwidth_hz = \n").unwrap();
        let (fallback, generation) = load(&path, lab());
        assert_eq!((generation, lab().diff(&fallback).len()), (0, 0), "corrupt: the configuration alone");
    }
}
