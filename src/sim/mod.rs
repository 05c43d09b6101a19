//! (placeholder: sim, being written)
