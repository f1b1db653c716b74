//! Flat (non-hierarchical) baselines, one algorithm per file.

pub mod a2c;
pub mod ppo;
