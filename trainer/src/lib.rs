//! `gmah_trainer`: GMAH and its baselines on candle, and the `gmah-train` binary's library.
//!
//! - [`core`]: the learning core every algorithm uses (networks, init, distributions, GAE,
//!   normalisation, optimiser, schedules, target updates, RNG state).
//! - [`pool`], [`rollout`]: batched environment stepping and on-policy rollouts.
//! - [`checkpoint`], [`logger`], [`harness`]: run folders, atomic checkpoints, CSV logs, resume.
//! - [`algos`]: PPO and A2C; [`gmah`]: the hierarchical method (low level, high level,
//!   adaptive trigger, the subgoal scheduler).

pub mod algos;
pub mod bench_update;
pub mod checkpoint;
pub mod cli;
pub mod core;
pub mod error;
pub mod eval;
pub mod experiment;
pub mod gmah;
pub mod harness;
pub mod logger;
pub mod malloc_tuning;
pub mod marl;
pub mod plot;
pub mod pool;
pub mod registry;
pub mod rollout;
pub mod stats;
pub mod trash;

pub use error::{Result, TrainerError};
