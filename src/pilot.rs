//! (placeholder: pilot, being written)
