//! The flight log: one CSV schema for simulation and flight, plus a JSON sidecar.
//!
//! - [`record`]: the row type, [`LogRecord`], and its documented columns.
//! - [`schema`]: the column names in file order.
//! - [`writer`]: [`LogWriter`], which streams records to CSV.
//! - [`reader`]: [`read_log`], which parses a log (and its sidecar) back.
//! - [`sidecar`]: [`Sidecar`], the JSON file next to the CSV (`<log>.json`) holding the
//!   run's configuration and provenance.
//! - [`tlog`]: MAVLink telemetry logs (`.tlog`): a non-blocking recorder and a robust reader.
//! - [`truth`]: the SITL stub's truth CSV and [`merge_truth`], which fills the true
//!   disturbance and position of flight records by time.
//!
//! Errors of every part are [`LogError`]; parse errors name the file, the line and the
//! column.

pub mod error;
pub mod reader;
pub mod record;
pub mod schema;
pub mod sidecar;
pub mod tlog;
pub mod truth;
pub mod writer;

pub use error::{LogError, at_line};
pub use reader::{read_log, read_records};
pub use record::LogRecord;
pub use sidecar::{Frame, SenderRow, Sidecar, Source, sidecar_path};
pub use truth::{TruthRow, merge_truth, read_truth};
pub use writer::LogWriter;

#[cfg(test)]
pub(crate) mod testutil;
