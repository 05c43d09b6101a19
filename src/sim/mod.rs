//! Offline simulation: the paper's plant, the closed-loop runner and the run metrics.

pub mod metrics;
