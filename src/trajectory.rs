//! (placeholder: trajectory, being written)
