//! Umbrella package of GMAH-ROS. It holds no code of its own: it owns the cross-crate and
//! multi-process integration tests in `tests/` and re-exports the member crates for them.

pub use gmah_env as env;
