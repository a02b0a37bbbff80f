//! Real-time plumbing shared by the daemon and the plant simulator: the monotonic clock and
//! absolute-deadline sleep ([`clock`]), and the explicit set-up steps with a diagnosis of why one
//! failed and how to fix it ([`setup`], [`system`]), and the machine's own baseline
//! ([`cyclictest`]).
//!
//! Nothing here decides policy (refuse or degrade); callers do. Nothing here allocates after set-up.

pub mod clock;
pub mod cyclictest;
pub mod doctor;
pub mod irq;
pub mod process;
pub mod setup;
pub mod system;
