//! GMAH (the paper's method) on single-agent DoorKey: the goal-conditioned low level
//! ([`low`]), the high level over the subgoal set with the low level frozen ([`high`]), the
//! adaptive trigger's autoencoder ([`trigger`]) and the reusable subgoal-switching rule
//! ([`scheduler`]).

pub mod high;
pub mod low;
pub mod scheduler;
pub mod trigger;
