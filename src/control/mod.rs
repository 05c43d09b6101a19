//! The pure, deterministic control core (spec `control.md`): one call per control step,
//! no IO, no clock, no allocation per step.

pub mod config;
pub mod types;
