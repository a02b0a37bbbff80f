//! Experiments: the control law against the digital twin, in-process and in lockstep (DESIGN §6),
//! with the metrics, traces and paper comparisons a lab reports.
//!
//! The library runs and measures; it never prints. Writing files happens only in [`output`], into
//! the directory the caller names.

pub mod axes;
pub mod lockstep;
pub mod model_fit;
pub mod moves;
pub mod output;
pub mod paper;
pub mod plan;
pub mod stall;

pub use axes::{AxesError, AxisRun, decoupled_references, run_axes_lockstep};
pub use galfenol_trace::{Metrics, TraceRow, metrics};
pub use lockstep::{Switch, run_lockstep, run_lockstep_switching};
pub use plan::{LearningRun, Plan, RunResult, run_plan};
