//! (placeholder: cli, being written)
