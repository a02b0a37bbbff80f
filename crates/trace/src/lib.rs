//! Traces and their metrics, as every part of the stack writes and reads them: the in-process
//! experiment, the daemon's telemetry thread and the clients (plots, load test, `--ipc` runs).
//!
//! One row type ([`TraceRow`], built on the bus's [`TickSignals`]), one metric definition
//! (DESIGN §6), one CSV format, and [`durable`]: how every output file of the stack survives a
//! crash or a full disk. Pure functions and file writers; nothing here runs on the real-time
//! thread.

pub mod csv_file;
pub mod durable;
pub mod metrics;
pub mod row;

pub use csv_file::{OutputError, TRACE_HEADER, TraceWriter, read_trace, trace_file_name, write_trace};
pub use galfenol_bus::telemetry::TickSignals;
pub use metrics::{Metrics, MetricsAccumulator, PeriodFigures, WINDOW_EPS_S, in_window, metrics, per_period};
pub use row::{TraceRow, signals_of};
