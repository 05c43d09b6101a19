//! The bookkeeping of a flight session below the tokio shell ([`crate::service`]): wait
//! hints, the latency histogram, link summaries, the flight report, and the writer thread
//! that saves the flight log and parameter changes off the control path.

pub mod flight_report;
pub mod latency;
pub mod link_summary;
pub mod wait_notices;
pub mod writer;

pub use flight_report::FlightReport;
pub use latency::{LatencyHistogram, LatencySummary};
pub use link_summary::LinkSummary;
pub use wait_notices::WaitNotices;
pub use writer::{RecordSink, SessionWriter, WriterTotals};
