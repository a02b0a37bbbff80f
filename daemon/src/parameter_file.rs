//! `daemon.parameter_file`: the parameter set in effect, kept across restarts (DESIGN §11). Each
//! accepted set is written atomically (a temporary file beside it, fsync, rename, fsync of the
//! directory), so a crash leaves the previous set or the new one, never a mix; at start it is
//! applied on top of the configuration like `galfenol apply`, and a file that does not parse or
//! validate is refused with its reasons (line included) while the daemon starts from the
//! configuration alone, saying so. A save that fails (a full disk, a read-only directory) removes
//! its temporary file and leaves the previous file whole; the tuning thread then replies
//! "applied, not persisted: <reason>". At start, [`check_writable`] refuses a directory the
//! daemon cannot write.
//!
//! Off the real-time thread only (start-up and the tuning thread).

use galfenol_settings::live::LiveConfig;
use galfenol_trace::durable::{FileError, temp_path, write_atomically};
use std::path::Path;

/// Why the file could not be written: the file, the OS error, and that the previous one is kept.
#[derive(Debug, thiserror::Error)]
#[error("parameter file: {0}")]
pub struct SaveError(#[from] pub FileError);

const HEADER: &str = "# galfenol parameter set, written by galfenold; generation ";

/// Write `live`'s set as generation `generation`, atomically (a temporary file beside it, fsync,
/// rename, fsync of the directory).
pub fn save(path: &Path, generation: u64, live: &LiveConfig) -> Result<(), SaveError> {
    let text = format!("{HEADER}{generation}\n{}", live.live_toml());
    Ok(write_atomically(path, text.as_bytes())?)
}

/// Whether the daemon can write `path`'s directory: it creates and removes the temporary file a
/// save writes (as root, only a read-only mount or a missing directory refuses; file modes do not).
pub fn check_writable(path: &Path) -> Result<(), String> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let tmp = temp_path(path);
    match std::fs::File::create(&tmp) {
        Ok(_) => {
            let _ = std::fs::remove_file(&tmp);
            Ok(())
        }
        Err(e) => Err(format!(
            "cannot write in {} ({e}): each tuned set is saved there, so that it survives a restart; make the directory writable by the daemon's user (the shipped unit's StateDirectory=), point daemon.parameter_file elsewhere, or remove the key",
            dir.display()
        )),
    }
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
