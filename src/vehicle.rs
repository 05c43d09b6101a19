//! (placeholder: vehicle, being written)
