//! (placeholder: config, being written)
