//! `gmah-train`: placeholder while the trainer is being written.
fn main() {}
