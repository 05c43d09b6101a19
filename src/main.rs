//! fxtrack command-line entry point.
fn main() {}
