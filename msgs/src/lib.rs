//! Placeholder: `gmah_msgs` is being written.
