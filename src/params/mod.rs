//! (placeholder: params, being written)
