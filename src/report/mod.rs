//! (placeholder: report, being written)
