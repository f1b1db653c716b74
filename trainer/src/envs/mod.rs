//! Per-environment adapters: what a trainer needs to know about an environment beyond
//! `gmah_env`'s traits — how to build it, which subgoals and actions are feasible, its input
//! features and how a policy on it is evaluated. Algorithms sit above this layer
//! ([`crate::algos`], [`crate::gmah`]) and never the other way round.

pub mod doorkey;
pub mod trash;
