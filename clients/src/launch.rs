//! Starting the real processes (`galfenol-plant-sim`, `galfenold`) from the directory of this
//! executable, waiting for the simulator to be ready, and stopping them cleanly.
//!
//! Used by `galfenol run` and `galfenol experiment --ipc`. Never leaves a child behind: every
//! child is killed if the launcher errors out before stopping it.

use anyhow::{Context, bail};
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::Duration;

/// Where a sibling binary is.
pub fn sibling(name: &str) -> anyhow::Result<PathBuf> {
    let me = std::env::current_exe().context("locating the galfenol executable")?;
    let dir = me.parent().context("the galfenol executable has no directory")?;
    let path = dir.join(name);
    if !path.exists() {
        bail!("{} not found beside {}: build every binary with `cargo build --release --bins`", name, me.display());
    }
    Ok(path)
}

/// A child process that is killed on drop unless it was waited for.
pub struct Guarded {
    pub name: &'static str,
    child: Option<Child>,
    /// The child leads its own process group, and the whole group is killed (tools that fork
    /// workers, such as hackbench, would otherwise leave them running).
    group: bool,
}

impl Guarded {
    pub fn spawn(name: &'static str, command: &mut Command) -> anyhow::Result<Self> {
        let child = command.spawn().with_context(|| format!("starting {name}"))?;
        Ok(Self { name, child: Some(child), group: false })
    }

    /// Like [`Self::spawn`], in a new process group that is killed as a whole.
    pub fn spawn_group(name: &'static str, command: &mut Command) -> anyhow::Result<Self> {
        use std::os::unix::process::CommandExt;
        let child = command.process_group(0).spawn().with_context(|| format!("starting {name}"))?;
        Ok(Self { name, child: Some(child), group: true })
    }

    pub fn child(&mut self) -> &mut Child {
        self.child.as_mut().expect("not yet waited for")
    }

    /// Send SIGTERM (the process applies its safe state and exits).
    pub fn terminate(&mut self) {
        if let Some(c) = &self.child {
            // SAFETY: kill(2) on our own child's pid.
            unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
        }
    }

    /// Wait for the exit, at most `timeout`; then kill.
    pub fn wait(mut self, timeout: Duration) -> anyhow::Result<ExitStatus> {
        let mut child = self.child.take().expect("waited once");
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if let Some(status) = child.try_wait()? {
                return Ok(status);
            }
            if std::time::Instant::now() >= deadline {
                let _ = child.kill();
                let status = child.wait()?;
                bail!("{} did not exit within {:?} and was killed ({status})", self.name, timeout);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Guarded {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            if self.group {
                // SAFETY: kill(2) on the process group our child leads.
                unsafe { libc::kill(-(c.id() as i32), libc::SIGKILL) };
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Start the plant simulator with `args` and wait (at most 10 s) for its "ready" line; its stdout
/// is then discarded and its stderr passed through.
pub fn start_plant_sim(args: &[String]) -> anyhow::Result<Guarded> {
    let mut sim = Guarded::spawn("galfenol-plant-sim", Command::new(sibling("galfenol-plant-sim")?).args(args).stdout(Stdio::piped()))?;
    let stdout = sim.child().stdout.take().context("simulator stdout")?;
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut lines = BufReader::new(stdout).lines();
        let ready = lines.next().and_then(Result::ok).is_some_and(|l| l.contains("ready"));
        let _ = tx.send(ready);
        for _ in lines {}
    });
    match rx.recv_timeout(Duration::from_secs(10)) {
        Ok(true) => Ok(sim),
        Ok(false) => {
            let status = sim.wait(Duration::from_secs(2))?;
            bail!("galfenol-plant-sim exited before it was ready ({status}); its message is above")
        }
        Err(_) => bail!("galfenol-plant-sim was not ready within 10 s"),
    }
}
