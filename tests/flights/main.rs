//! The SITL and service integration tests, one test binary: every test here runs fxtrack's
//! service (against the Python stub or the in-process fake PX4), so they share one copy of
//! the harness in `tests/common` and one pool of flight slots.
//!
//! One binary instead of ten: each separate binary compiled its own copy of the harness and
//! of the service's async code (about a minute each on the loaded 2-core machine), and cargo
//! runs test binaries one after another, so each binary's last flight ran alone. Run one
//! group with `cargo test --release --test flights sitl_flight::`.

#[path = "../common/mod.rs"]
mod common;

mod demo;
mod hardening_input;
mod hardening_link;
mod hardening_longrun;
mod hardening_signing;
mod identify_stub;
mod interop;
mod params_mavlink;
mod sim_vs_sitl;
mod sitl_flight;
mod telemetry;
mod tune_push;
