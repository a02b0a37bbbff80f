//! Moving IRQs off the real-time CPU for a measurement (`galfenol loadtest`), and putting them
//! back: the affinities are restored when the [`IrqMove`] is dropped. Writes `/proc/irq` only;
//! never from the real-time thread.

use std::path::PathBuf;

/// IRQ affinities moved off a CPU, restored on drop.
pub struct IrqMove {
    /// (smp_affinity_list path, original value).
    changed: Vec<(PathBuf, String)>,
    refused: usize,
}

impl IrqMove {
    /// Move every IRQ that may run on `rt_cpu` to `other_cpu`, where the kernel allows it.
    pub fn apply(rt_cpu: usize, other_cpu: usize) -> Self {
        let mut m = IrqMove { changed: Vec::new(), refused: 0 };
        let Ok(dir) = std::fs::read_dir("/proc/irq") else { return m };
        for e in dir.filter_map(Result::ok) {
            let path = e.path().join("smp_affinity_list");
            let Ok(original) = std::fs::read_to_string(&path) else { continue };
            if !crate::doctor::parse_cpu_list(&original).contains(&rt_cpu) {
                continue;
            }
            match std::fs::write(&path, other_cpu.to_string()) {
                Ok(()) => m.changed.push((path, original.trim().to_owned())),
                Err(_) => m.refused += 1,
            }
        }
        m
    }

    /// IRQs moved.
    pub fn changed(&self) -> usize {
        self.changed.len()
    }

    /// IRQs the kernel would not move.
    pub fn refused(&self) -> usize {
        self.refused
    }
}

impl Drop for IrqMove {
    fn drop(&mut self) {
        for (path, original) in &self.changed {
            let _ = std::fs::write(path, original);
        }
    }
}
