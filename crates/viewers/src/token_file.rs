//! The live view's token on disk: one file per running view, readable by the deployment's user
//! only (mode 0600), so that whoever can read it, and nobody else, can connect.
//!
//! Written beside iceoryx2's files of the deployment (its root directory, `/tmp/iceoryx2/` or
//! `GALFENOL_IPC_ROOT`): `galfenol-foxglove-<instance>-<port>.token`. It never follows a symbolic
//! link and never widens a mode.

use std::io::Write;
use std::os::unix::fs::{MetadataExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

/// The token file of the view of `instance` on `port`, in `dir`.
pub fn token_path(dir: &Path, instance: &str, port: u16) -> PathBuf {
    dir.join(format!("galfenol-foxglove-{instance}-{port}.token"))
}

/// Write `token` (and a newline) to `path`, mode 0600, replacing an older file atomically; checks
/// afterwards that the file is this user's and no one else's.
pub fn write_token(path: &Path, token: &str) -> std::io::Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir)?;
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
    let _ = std::fs::remove_file(&tmp);
    let mut f = std::fs::OpenOptions::new().write(true).create_new(true).mode(0o600).custom_flags(libc::O_NOFOLLOW).open(&tmp)?;
    f.write_all(format!("{token}\n").as_bytes())?;
    f.sync_all()?;
    drop(f);
    std::fs::rename(&tmp, path)?;
    let m = std::fs::symlink_metadata(path)?;
    // SAFETY: geteuid has no preconditions.
    let euid = unsafe { libc::geteuid() };
    if !m.is_file() || m.uid() != euid || m.permissions().mode() & 0o077 != 0 {
        return Err(std::io::Error::other(format!(
            "{} is not a file of uid {euid} readable by it alone (mode {:o}, uid {})",
            path.display(),
            m.permissions().mode() & 0o7777,
            m.uid()
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_token_file_is_the_users_alone_and_replaced_whole() {
        let dir = tempfile::tempdir().unwrap();
        let path = token_path(dir.path(), "lab", 8765);
        assert!(path.ends_with("galfenol-foxglove-lab-8765.token"));
        write_token(&path, "aaaa").unwrap();
        write_token(&path, "bbbb").unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "bbbb\n");
        assert_eq!(std::fs::metadata(&path).unwrap().permissions().mode() & 0o777, 0o600);
        // No temporary file is left beside it.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn a_link_planted_at_the_path_is_replaced_not_followed() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("elsewhere");
        std::fs::write(&target, "keep").unwrap();
        let path = token_path(dir.path(), "lab", 1);
        std::os::unix::fs::symlink(&target, &path).unwrap();
        write_token(&path, "cccc").unwrap();
        assert_eq!(std::fs::read_to_string(&target).unwrap(), "keep");
        assert!(std::fs::symlink_metadata(&path).unwrap().is_file());
    }
}
