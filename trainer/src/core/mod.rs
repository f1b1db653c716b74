//! The learning core shared by every algorithm: networks, initialisation, distributions, GAE,
//! observation normalisation, the optimiser (with grad clipping and LR schedules), target-network
//! updates and RNG state.

pub mod dense;
pub mod dist;
pub mod gae;
pub mod init;
pub mod nn;
pub mod normalize;
pub mod optim;
pub mod rng;
