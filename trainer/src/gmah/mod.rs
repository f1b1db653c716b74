//! GMAH (the paper's method). The rules both environments share live here, each once: the
//! subgoal-switching rule ([`scheduler`], also run by the ROS coordinator), the adaptive
//! trigger's autoencoder ([`trigger`]), and the intrinsic reward, HER relabelling and SMDP
//! aggregation ([`her`]). The DoorKey trainers are [`low`] (goal-conditioned low level) and
//! [`high`] (the high level over the subgoal set, low level frozen); the Trash-Grid pipeline
//! is in [`crate::trash`].

pub mod her;
pub mod high;
pub mod low;
pub mod scheduler;
pub mod trigger;
