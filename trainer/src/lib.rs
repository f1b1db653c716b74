//! Placeholder: `gmah_trainer` is being written.
