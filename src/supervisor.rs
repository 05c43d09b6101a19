//! (placeholder: supervisor, being written)
