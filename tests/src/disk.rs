//! A small tmpfs (full or nearly so) and a read-only directory, mounted in a temporary directory
//! and unmounted when dropped: where the tests check what every output does on a full disk or a
//! read-only directory. Needs root (CAP_SYS_ADMIN): as root a `chmod 0555` directory is still
//! writable, a read-only mount is not.
//!
//! Test support only; never shipped.

use std::path::{Path, PathBuf};
use std::process::Command;

/// A mounted tmpfs, unmounted (lazily) and its directory removed when dropped.
pub struct ScratchMount {
    dir: PathBuf,
}

fn run(cmd: &mut Command) {
    let out = cmd.output().unwrap_or_else(|e| panic!("{cmd:?}: {e}"));
    assert!(out.status.success(), "{cmd:?}: {} (these tests mount a tmpfs: they need root)", String::from_utf8_lossy(&out.stderr));
}

impl ScratchMount {
    /// An empty tmpfs of `size_bytes` (rounded up to pages).
    pub fn tmpfs(size_bytes: u64) -> Self {
        static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let dir = std::env::temp_dir().join(format!(
            "galfenol-scratch-{}-{}",
            std::process::id(),
            NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
        ));
        std::fs::create_dir_all(&dir).unwrap();
        let mount = Self { dir };
        run(Command::new("mount").args(["-t", "tmpfs", "-o", &format!("size={size_bytes},mode=0755"), "tmpfs"]).arg(&mount.dir));
        mount
    }

    /// Grow a filler file until at most `free_bytes` (rounded to pages) are left.
    pub fn fill_leaving(&self, free_bytes: u64) {
        use std::io::Write;
        let mut f = std::fs::OpenOptions::new().create(true).append(true).open(self.dir.join(".filler")).unwrap();
        let page = [0xa5u8; 4096];
        while self.free_bytes() > free_bytes {
            if f.write_all(&page).is_err() {
                break;
            }
        }
    }

    /// Remove the filler file: the space comes back.
    pub fn unfill(&self) {
        let _ = std::fs::remove_file(self.dir.join(".filler"));
    }

    /// Remount with another size (space comes back, or goes, without touching the files).
    pub fn resize(&self, size_bytes: u64) {
        run(Command::new("mount").args(["-o", &format!("remount,size={size_bytes}")]).arg(&self.dir));
    }

    /// Free bytes (statvfs(2), through `df`).
    pub fn free_bytes(&self) -> u64 {
        let out = Command::new("df").args(["--output=avail", "-B1"]).arg(&self.dir).output().unwrap();
        String::from_utf8_lossy(&out.stdout).lines().nth(1).and_then(|l| l.trim().parse().ok()).expect("df avail")
    }

    /// A read-only tmpfs holding what `populate` put in it before the remount.
    pub fn read_only(populate: impl FnOnce(&Path)) -> Self {
        let m = Self::tmpfs(1 << 20);
        populate(&m.dir);
        run(Command::new("mount").args(["-o", "remount,ro"]).arg(&m.dir));
        m
    }

    pub fn path(&self) -> &Path {
        &self.dir
    }

    /// The files in it (the filler excepted), sorted.
    pub fn files(&self) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(&self.dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n != ".filler")
            .collect();
        v.sort();
        v
    }
}

impl Drop for ScratchMount {
    fn drop(&mut self) {
        // Lazy: a process a failed test left behind must not keep the mount.
        let _ = Command::new("umount").arg("-l").arg(&self.dir).status();
        let _ = std::fs::remove_dir(&self.dir);
    }
}
