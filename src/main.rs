//! The `fxtrack` binary: a thin shell over [`fxtrack::cli`].

fn main() {}
