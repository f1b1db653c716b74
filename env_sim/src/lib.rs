//! `gmah_env`: the environments of GMAH-ROS, pure Rust, deterministic, no ROS and no ML.
//!
//! - [`trash_grid`]: the multi-agent Trash-Grid of the paper (SPEC §2.1).
//! - [`doorkey`]: MiniGrid's DoorKey-8x8 with a box as the target (SPEC §2.2).
//! - [`api`]: the `ParallelEnv` trait both implement; [`vec_env`] steps many of them at once
//!   without allocating; [`conformance`] is the check every environment's tests call.

pub mod api;
pub mod conformance;
pub mod doorkey;
pub mod trash_grid;
pub mod vec_env;

pub use api::{Action, EnvError, EnvSpec, ParallelEnv, Status, StepInfo, StepResult};
/// The one SplitMix64 mixer every crate derives structured seeds with.
pub use vec_env::splitmix64;
