//! GMAH (the paper's method). The rules both environments share live here, each once: the
//! subgoal-switching rule ([`scheduler`], also run by the ROS coordinator), the adaptive
//! trigger's autoencoder ([`trigger`]), the intrinsic reward, HER relabelling and SMDP
//! aggregation ([`her`]), and the goal mixing network ([`mixer`]). The stages that train them
//! are per environment: [`doorkey`] (low and high level; one agent, no mixer) and [`trash`]
//! (low, high and mix stages, the pipeline, deployment). What an environment itself provides
//! (features, feasible subgoals, metrics) is its adapter in [`crate::envs`].

pub mod doorkey;
pub mod her;
pub mod mixer;
pub mod scheduler;
pub mod trash;
pub mod trigger;
