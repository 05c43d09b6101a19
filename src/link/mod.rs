//! The MAVLink boundary: fxtrack's own message types, the codec that converts them to and
//! from generated MAVLink types (the only place those appear), and the transports.

pub mod messages;
