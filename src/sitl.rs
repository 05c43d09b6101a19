//! (placeholder: sitl, being written)
