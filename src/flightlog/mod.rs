//! The flight log: one CSV schema for simulation and flight, plus a JSON sidecar.

pub mod record;
