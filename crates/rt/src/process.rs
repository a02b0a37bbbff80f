//! Watching another process's life through a pidfd (Linux ≥ 5.3): open a handle on a PID, then
//! wait (bounded) until it exits. Used by the daemon's non-real-time I/O watcher thread.
//!
//! Never used on the real-time thread (each call is a syscall that may block up to its timeout).

use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::time::Duration;

/// Why a process could not be watched.
#[derive(Debug, thiserror::Error)]
pub enum WatchError {
    /// No such process (it already exited, or lives in another PID namespace).
    #[error("no process {0} (exited, or in another PID namespace)")]
    Gone(u32),
    #[error("pidfd_open({pid}): {source}")]
    Os { pid: u32, source: std::io::Error },
}

/// A handle on a live process.
#[derive(Debug)]
pub struct ProcessHandle {
    pid: u32,
    fd: OwnedFd,
}

impl ProcessHandle {
    /// Open a pidfd on `pid`.
    pub fn open(pid: u32) -> Result<Self, WatchError> {
        // SAFETY: pidfd_open takes a pid and flags and returns a new descriptor or −1.
        let fd = unsafe { libc::syscall(libc::SYS_pidfd_open, pid as libc::pid_t, 0) };
        if fd < 0 {
            let e = std::io::Error::last_os_error();
            return Err(if e.raw_os_error() == Some(libc::ESRCH) { WatchError::Gone(pid) } else { WatchError::Os { pid, source: e } });
        }
        // SAFETY: fd is a fresh descriptor we own.
        Ok(Self { pid, fd: unsafe { OwnedFd::from_raw_fd(fd as i32) } })
    }

    pub fn pid(&self) -> u32 {
        self.pid
    }

    /// Wait at most `timeout` for the process to exit; true if it has.
    pub fn wait_exit(&self, timeout: Duration) -> std::io::Result<bool> {
        let mut pfd = libc::pollfd { fd: self.fd.as_raw_fd(), events: libc::POLLIN, revents: 0 };
        let ms = timeout.as_millis().min(i32::MAX as u128) as i32;
        // SAFETY: one valid pollfd.
        let n = unsafe { libc::poll(&mut pfd, 1, ms) };
        if n < 0 {
            let e = std::io::Error::last_os_error();
            return if e.kind() == std::io::ErrorKind::Interrupted { Ok(false) } else { Err(e) };
        }
        Ok(n > 0 && pfd.revents & (libc::POLLIN | libc::POLLHUP) != 0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sees_a_child_exit() {
        let mut child = std::process::Command::new("sleep").arg("0.2").spawn().expect("sleep");
        let h = ProcessHandle::open(child.id()).expect("pidfd");
        assert!(!h.wait_exit(Duration::from_millis(10)).unwrap(), "still running");
        assert!(h.wait_exit(Duration::from_secs(5)).unwrap(), "exited");
        child.wait().unwrap();
        assert!(matches!(ProcessHandle::open(child.id()), Err(WatchError::Gone(_))), "reaped: gone");
    }

    #[test]
    fn sees_sigkill() {
        let mut child = std::process::Command::new("sleep").arg("30").spawn().expect("sleep");
        let h = ProcessHandle::open(child.id()).expect("pidfd");
        child.kill().unwrap();
        assert!(h.wait_exit(Duration::from_secs(5)).unwrap());
        child.wait().unwrap();
    }
}
