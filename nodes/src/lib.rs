//! Placeholder: `gmah_nodes` is being written.
