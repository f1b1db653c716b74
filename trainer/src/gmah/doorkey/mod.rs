//! GMAH on single-agent DoorKey (SPEC §2.2, §3.1–3.3): [`low`] trains the goal-conditioned
//! low level over DoorKey's subgoals; [`high`] the adaptive trigger and the high level on it,
//! low level frozen. No mixer: one agent.

pub mod high;
pub mod low;
