//! The MAVLink boundary: fxtrack's own message types, the codec that converts them to and
//! from generated MAVLink types (the only place those appear), and the transports.
//!
//! - [`messages`]: fxtrack's own message types, spoken by everything above this module.
//! - [`codec`]: messages <-> generated MAVLink types <-> frame bytes.
//! - [`frame`]: finding CRC-valid frames in bytes, counting what is skipped.
//! - `inbound` / `outbound`: the sans-IO receive pipeline (bytes -> messages, signing policy,
//!   sequence accounting, stream reassembly) and send pipeline (messages -> bytes: sequence
//!   numbers, signing, framing), shared by every transport.
//! - [`signing`]: MAVLink 2 signing: the key file, persistent timestamps, verification.
//! - [`endpoint`]: connection strings in mavlink-crate, pymavlink and MAVSDK spellings.
//! - [`stats`]: link counters.
//! - [`tap`]: the hook that sees every raw frame (the `.tlog` writer attaches one).
//! - [`transport`]: the async [`Link`], which joins the pipelines to one of `udp`, `tcp` or
//!   `serial` (the sockets and ports, nothing else); `io` holds what they all return.

pub mod codec;
pub mod endpoint;
#[cfg(test)]
mod fixtures;
pub mod frame;
mod inbound;
mod io;
pub mod messages;
mod outbound;
mod serial;
pub mod signing;
pub mod stats;
pub mod tap;
mod tcp;
#[cfg(test)]
mod test_support;
pub mod transport;
mod udp;

pub use endpoint::{Endpoint, EndpointError, parse_endpoint};
pub use io::{Incoming, LinkError, SendOutcome};
pub use stats::LinkStats;
pub use transport::{Link, LinkConfig};
