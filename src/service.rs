//! (placeholder: service, being written)
