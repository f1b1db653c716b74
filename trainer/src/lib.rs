//! `gmah_trainer`: GMAH and its baselines on candle, and the `gmah-train` binary's library.
//!
//! Layers, each importing only from the ones above it in this list:
//!
//! - [`core`]: the learning core every algorithm uses (networks, init, distributions, GAE,
//!   normalisation, optimiser, schedules, target updates, RNG state); [`error`], [`stats`],
//!   [`rliable`], [`plot`].
//! - [`pool`]: batched env stepping with exact, replayable positions.
//! - [`harness`]: run folders and atomic checkpoints ([`harness::checkpoint`]), CSV logs and
//!   progress ([`harness::logger`]), the one run harness and the one `--config` loader.
//! - [`rollout`]: on-policy rollouts.
//! - [`envs`]: per-environment adapters (DoorKey, Trash-Grid): factories, feasible subgoals and
//!   actions, features, evaluation metrics.
//! - [`algos`]: the baselines, one algorithm per file (PPO, A2C, MAPPO, IPPO, COMA, QMIX).
//!   [`gmah`]: the paper's method, its rules shared by both environments written once (HER and
//!   the intrinsic reward, the scheduler, the trigger, the goal mixer), and its stages per
//!   environment ([`gmah::doorkey`], [`gmah::trash`]).
//! - [`registry`]: every algorithm by its `meta.json` name, and evaluating a run folder.
//! - [`cli`], [`experiment`], [`bench_update`]: the `gmah-train` commands on top; nothing below
//!   imports them.

pub mod algos;
pub mod bench_update;
pub mod cli;
pub mod core;
pub mod envs;
pub mod error;
pub mod experiment;
pub mod gmah;
pub mod harness;
pub mod malloc_tuning;
pub mod plot;
pub mod pool;
pub mod registry;
pub mod rliable;
pub mod rollout;
pub mod stats;

pub use error::{Result, TrainerError};
