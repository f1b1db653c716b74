//! The lockstep protocol of SPEC 4.2 as plain state machines, one per node role, free of DDS so
//! they can be tested directly. The binaries feed them received samples and publish what they
//! return. One file per role: [`sim`] (the action collection, the action digest and the
//! messages the sim publishes), [`robot`], [`coordinator`]; everything is re-exported here.
//!
//! Step t: sim publishes state(t) and observation_i(t) -> robot i publishes status_i(t) ->
//! coordinator publishes command_i(t) (and q_tot(t) once every robot is decided) -> robot i
//! publishes action_i(t) -> sim steps when every action for t is in or the action timeout passes.
//!
//! Every input is checked (agent id, ranges, lengths, step freshness); a failed check is a
//! [`Rejection`] that the caller logs and counts, and the sample changes nothing.

use gmah_msgs::{Observation, Stamp};

pub mod coordinator;
pub mod robot;
pub mod sim;

pub use coordinator::{state_vector, CoordinatorCore};
pub use robot::{RobotCore, RobotStep};
pub use sim::{grid_state, observation_msg, ActionCollector, ActionDigest};

pub(crate) fn stamp_of_obs(msg: &Observation) -> Stamp {
    Stamp::new(msg.episode, msg.step)
}

/// The observation a policy's `begin_episode` gets: `msg`'s when it is its episode's step-0
/// (reset) observation, `None` for a later step (the node joined late or missed step 0).
pub(crate) fn first_observation(msg: &Observation) -> Option<&[f32]> {
    (msg.step == 0 && !msg.done()).then_some(&msg.obs[..])
}

#[cfg(test)]
pub(crate) mod test_util {
    use gmah_msgs::{Action, Limits, Observation};

    pub const LIMITS: Limits = Limits {
        n_agents: 2,
        n_actions: 6,
        n_subgoals: 4,
        observation_dim: 3,
    };

    pub fn obs(agent: u8, episode: u32, step: u32) -> Observation {
        Observation {
            episode,
            step,
            agent_id: agent,
            obs: vec![1.0, 2.0, 3.0],
            ..Default::default()
        }
    }

    pub fn action(agent: u8, episode: u32, step: u32, a: u8) -> Action {
        Action {
            episode,
            step,
            agent_id: agent,
            action: a,
        }
    }
}
