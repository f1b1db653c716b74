//! The sim's side of the lockstep: the collection of one step's actions, the episode's action
//! digest, and the messages it publishes each step (the state and each robot's observation).

use gmah_env::trash_grid::{TrashGrid, TrashInfo};
use gmah_env::ParallelEnv;
use gmah_msgs::{Action, Cells, GridState, Limits, Observation, Rejection, Stamp, N_CELLS};

/// The sim's collection of the actions for one step.
#[derive(Debug, Clone)]
pub struct ActionCollector {
    limits: Limits,
    current: Option<Stamp>,
    actions: Vec<Option<u8>>,
}

impl ActionCollector {
    pub fn new(limits: Limits) -> Self {
        ActionCollector {
            limits,
            current: None,
            actions: vec![None; usize::from(limits.n_agents)],
        }
    }

    /// Starts collecting for `stamp` (right before its observations are published).
    pub fn begin(&mut self, stamp: Stamp) {
        self.current = Some(stamp);
        self.actions.iter_mut().for_each(|a| *a = None);
    }

    /// An action that came on robot `topic_agent`'s action topic. `Ok(true)` once every
    /// robot's action for the current step is in.
    pub fn offer(&mut self, topic_agent: u8, msg: &Action) -> Result<bool, Rejection> {
        self.limits.check_action(msg, Some(topic_agent))?;
        let got = Stamp::new(msg.episode, msg.step);
        let Some(current) = self.current else {
            return Err(Rejection::FutureStep {
                got,
                current: Stamp::new(0, 0),
            });
        };
        Stamp::check_current(current, got)?;
        let slot = &mut self.actions[usize::from(msg.agent_id)];
        if slot.is_some() {
            return Err(Rejection::DuplicateStep { got });
        }
        *slot = Some(msg.action);
        Ok(self.complete())
    }

    pub fn complete(&self) -> bool {
        self.actions.iter().all(Option::is_some)
    }

    /// The collected actions (`None` for robots that did not answer).
    pub fn actions(&self) -> &[Option<u8>] {
        &self.actions
    }
}

/// `EpisodeStats.action_hash`: FNV-1a (64 bit) over each step's index (u32 little-endian) and
/// joint action (one byte per agent).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ActionDigest(u64);

impl Default for ActionDigest {
    fn default() -> Self {
        ActionDigest(0xcbf2_9ce4_8422_2325)
    }
}

impl ActionDigest {
    pub fn push(&mut self, step: u32, actions: &[u8]) {
        for &byte in step.to_le_bytes().iter().chain(actions) {
            self.0 ^= u64::from(byte);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    pub fn value(self) -> u64 {
        self.0
    }
}

/// `/sim/state` for `stamp` from the env (`state` is scratch of the env's state width).
pub fn grid_state(env: &TrashGrid, stamp: Stamp, state: &mut [f32]) -> GridState {
    env.write_state(state);
    let mut cells = [0u8; N_CELLS];
    for (cell, &code) in cells.iter_mut().zip(state.iter()) {
        *cell = code as u8;
    }
    let agents = env.agents();
    GridState {
        episode: stamp.episode,
        step: stamp.step,
        cells: Cells(cells),
        agent_rows: agents.iter().map(|a| a.row).collect(),
        agent_cols: agents.iter().map(|a| a.col).collect(),
        agent_dirs: agents.iter().map(|a| a.dir).collect(),
        agent_loads: agents.iter().map(|a| a.load).collect(),
        trash_left: env.trash_left() as u8,
    }
}

/// Robot `agent`'s `/robot_<i>/observation` for `stamp`, with its last reward and step info.
pub fn observation_msg(
    env: &TrashGrid,
    stamp: Stamp,
    agent: usize,
    reward: f32,
    info: &TrashInfo,
) -> Observation {
    let mut obs = vec![0.0; env.observation_dim()];
    env.write_observation(agent, &mut obs);
    let status = env.status();
    Observation {
        episode: stamp.episode,
        step: stamp.step,
        agent_id: agent as u8,
        obs,
        reward,
        terminated: status.terminated,
        truncated: status.truncated,
        picked_small: info.picked_small,
        picked_split_piece: info.picked_split_piece,
        split: info.split,
        delivered: info.delivered,
        collided: info.collided,
        facing_trash: info.facing_trash,
        achieved: info.achieved,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lockstep::test_util::{action, LIMITS};

    #[test]
    fn collector_accepts_each_robot_once_for_the_current_step() {
        let mut c = ActionCollector::new(LIMITS);
        assert_eq!(
            c.offer(0, &action(0, 0, 0, 1)).unwrap_err().kind(),
            "future"
        );
        c.begin(Stamp::new(0, 3));
        assert_eq!(c.offer(0, &action(0, 0, 3, 1)), Ok(false));
        assert_eq!(
            c.offer(0, &action(0, 0, 3, 2)).unwrap_err().kind(),
            "duplicate"
        );
        assert_eq!(c.offer(1, &action(1, 0, 2, 2)).unwrap_err().kind(), "stale");
        assert_eq!(
            c.offer(1, &action(1, 0, 4, 2)).unwrap_err().kind(),
            "future"
        );
        assert_eq!(
            c.offer(1, &action(0, 0, 3, 2)).unwrap_err().kind(),
            "agent_mismatch"
        );
        assert_eq!(
            c.offer(1, &action(5, 0, 3, 2)).unwrap_err().kind(),
            "unknown_agent"
        );
        assert_eq!(
            c.offer(1, &action(1, 0, 3, 9)).unwrap_err().kind(),
            "action_out_of_range"
        );
        assert_eq!(c.actions(), &[Some(1), None]);
        assert_eq!(c.offer(1, &action(1, 0, 3, 5)), Ok(true));
        assert_eq!(c.actions(), &[Some(1), Some(5)]);
        c.begin(Stamp::new(0, 4));
        assert_eq!(c.actions(), &[None, None]);
    }

    #[test]
    fn action_digest_is_fnv1a() {
        // FNV-1a 64 of the bytes 00 00 00 00 01 02, computed by hand from the reference
        // definition (offset basis cbf29ce484222325, prime 100000001b3).
        let mut reference: u64 = 0xcbf2_9ce4_8422_2325;
        for b in [0u8, 0, 0, 0, 1, 2] {
            reference = (reference ^ u64::from(b)).wrapping_mul(0x100_0000_01b3);
        }
        let mut d = ActionDigest::default();
        d.push(0, &[1, 2]);
        assert_eq!(d.value(), reference);
        let mut e = ActionDigest::default();
        e.push(0, &[2, 1]);
        assert_ne!(d, e, "order matters");
    }
}
