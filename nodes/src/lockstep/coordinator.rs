//! The coordinator's side of the lockstep: per-robot high-level decisions once a robot's
//! observation and status of a step are in, and the mixer once every robot is decided.

use gmah_msgs::{
    Freshness, GridState, JointGoalValue, Limits, Observation, Rejection, Stamp, SubgoalCommand,
    SubgoalReason, SubgoalStatus,
};

use super::{first_observation, stamp_of_obs};
use crate::policy::{decide, GoalMixer, Schedule, SubgoalPolicy};

#[derive(Debug, Clone, Default)]
struct RobotSlot {
    episode: Option<u32>,
    obs_fresh: Freshness,
    status_fresh: Freshness,
    obs: Option<(Stamp, Vec<f32>)>,
    prev_obs: Option<(Stamp, Vec<f32>)>,
    status: Option<SubgoalStatus>,
    decided: Option<(Stamp, u8, f32)>,
}

/// What the coordinator does with its inputs: per-robot high-level decisions and the mixer.
pub struct CoordinatorCore {
    limits: Limits,
    schedule: Schedule,
    robots: Vec<RobotSlot>,
    state: Option<(Stamp, Vec<f32>)>,
    state_fresh: Freshness,
    last_joint: Option<Stamp>,
    values: Vec<f32>,
}

impl CoordinatorCore {
    pub fn new(limits: Limits, schedule: Schedule) -> Self {
        CoordinatorCore {
            limits,
            schedule,
            robots: vec![RobotSlot::default(); usize::from(limits.n_agents)],
            state: None,
            state_fresh: Freshness::default(),
            last_joint: None,
            values: vec![0.0; usize::from(limits.n_subgoals)],
        }
    }

    /// Robot `topic_agent`'s observation (from its observation topic).
    pub fn on_observation(
        &mut self,
        topic_agent: u8,
        msg: &Observation,
        policy: &mut dyn SubgoalPolicy,
    ) -> Result<Option<SubgoalCommand>, Rejection> {
        self.limits.check_observation(msg, Some(topic_agent))?;
        let stamp = stamp_of_obs(msg);
        let slot = &mut self.robots[usize::from(topic_agent)];
        slot.obs_fresh.check(stamp)?;
        if slot.episode != Some(msg.episode) {
            slot.episode = Some(msg.episode);
            slot.prev_obs = None;
            slot.obs = None;
            policy.begin_episode(
                usize::from(topic_agent),
                msg.episode,
                first_observation(msg),
            );
        }
        if msg.done() {
            slot.prev_obs = None;
            slot.obs = None;
            return Ok(None);
        }
        slot.prev_obs = slot.obs.take();
        slot.obs = Some((stamp, msg.obs.clone()));
        Ok(self.try_decide(topic_agent, policy))
    }

    /// Robot `topic_agent`'s subgoal status.
    pub fn on_status(
        &mut self,
        topic_agent: u8,
        msg: &SubgoalStatus,
        policy: &mut dyn SubgoalPolicy,
    ) -> Result<Option<SubgoalCommand>, Rejection> {
        self.limits.check_status(msg, Some(topic_agent))?;
        let stamp = Stamp::new(msg.episode, msg.step);
        let slot = &mut self.robots[usize::from(topic_agent)];
        slot.status_fresh.check(stamp)?;
        slot.status = Some(msg.clone());
        Ok(self.try_decide(topic_agent, policy))
    }

    /// The global state for the mixer.
    pub fn on_state(&mut self, msg: &GridState) -> Result<(), Rejection> {
        self.limits.check_state(msg)?;
        let stamp = Stamp::new(msg.episode, msg.step);
        self.state_fresh.check(stamp)?;
        self.state = Some((stamp, state_vector(msg)));
        Ok(())
    }

    /// Decides robot `agent`'s subgoal once its observation and status of the same step are in.
    fn try_decide(&mut self, agent: u8, policy: &mut dyn SubgoalPolicy) -> Option<SubgoalCommand> {
        let i = usize::from(agent);
        let slot = &self.robots[i];
        let (stamp, obs) = slot.obs.as_ref()?;
        let status = slot.status.as_ref()?;
        if Stamp::new(status.episode, status.step) != *stamp
            || slot.decided.is_some_and(|(s, _, _)| s == *stamp)
        {
            return None;
        }
        let stamp = *stamp;
        policy.values(i, obs, &mut self.values);
        let triggered = match &slot.prev_obs {
            Some((_, prev)) if self.schedule.adaptive => policy.adaptive_trigger(i, prev, obs),
            _ => false,
        };
        let (subgoal, reason) = match decide(&self.schedule, status, triggered) {
            Some(reason) => (policy.choose(i, obs, &self.values), reason),
            None => (status.subgoal, SubgoalReason::Continue),
        };
        let q = self.values[usize::from(subgoal)];
        self.robots[i].decided = Some((stamp, subgoal, q));
        Some(SubgoalCommand {
            episode: stamp.episode,
            step: stamp.step,
            agent_id: agent,
            subgoal,
            reason: reason.code(),
        })
    }

    /// The joint value of the newest step at which every robot is decided and the state is in
    /// (once per step).
    pub fn joint_value(&mut self, mixer: &mut dyn GoalMixer) -> Option<JointGoalValue> {
        let (state_stamp, state) = self.state.as_ref()?;
        if self.last_joint.is_some_and(|s| s >= *state_stamp) {
            return None;
        }
        let mut subgoals = Vec::with_capacity(self.robots.len());
        let mut agent_q = Vec::with_capacity(self.robots.len());
        for slot in &self.robots {
            match slot.decided {
                Some((stamp, g, q)) if stamp == *state_stamp => {
                    subgoals.push(g);
                    agent_q.push(q);
                }
                _ => return None,
            }
        }
        let stamp = *state_stamp;
        let q_tot = mixer.q_tot(state, &agent_q);
        self.last_joint = Some(stamp);
        Some(JointGoalValue {
            episode: stamp.episode,
            step: stamp.step,
            q_tot,
            subgoals,
            agent_q,
        })
    }
}

/// The environment's global state vector from a `GridState`: the cell codes, then each agent's
/// (load, dir) (SPEC 2.1, 106 values for the default grid).
pub fn state_vector(msg: &GridState) -> Vec<f32> {
    let mut state: Vec<f32> = msg.cells.0.iter().map(|&c| f32::from(c)).collect();
    for (load, dir) in msg.agent_loads.iter().zip(&msg.agent_dirs) {
        state.push(f32::from(*load));
        state.push(f32::from(*dir));
    }
    state
}
#[cfg(test)]
mod tests {
    use super::*;
    use crate::lockstep::test_util::{obs, LIMITS};
    use crate::policy::{RandomSubgoals, SumMixer};

    #[test]
    fn coordinator_decides_per_robot_and_mixes_when_all_are_in() {
        let schedule = Schedule {
            max_interval: 2,
            adaptive: false,
        };
        let mut core = CoordinatorCore::new(LIMITS, schedule);
        let mut policy = RandomSubgoals::new(0, 2, 4);
        let mut mixer = SumMixer;
        let status = |agent, step, subgoal, achieved, steps_active| SubgoalStatus {
            episode: 0,
            step,
            agent_id: agent,
            subgoal,
            achieved,
            steps_active,
        };
        let state = GridState {
            episode: 0,
            step: 0,
            agent_rows: vec![0, 0],
            agent_cols: vec![0, 2],
            agent_dirs: vec![1, 1],
            agent_loads: vec![0, 0],
            ..Default::default()
        };
        core.on_state(&state).expect("valid state");
        // Status before observation: waits; then the observation completes the pair.
        assert_eq!(
            core.on_status(
                0,
                &status(0, 0, SubgoalStatus::NO_SUBGOAL, false, 0),
                &mut policy
            ),
            Ok(None)
        );
        let cmd0 = core
            .on_observation(0, &obs(0, 0, 0), &mut policy)
            .expect("valid")
            .expect("decided");
        assert_eq!(cmd0.reason, SubgoalReason::Initial.code());
        assert!(
            core.joint_value(&mut mixer).is_none(),
            "robot 1 not decided yet"
        );
        core.on_observation(1, &obs(1, 0, 0), &mut policy)
            .expect("valid");
        let cmd1 = core
            .on_status(
                1,
                &status(1, 0, SubgoalStatus::NO_SUBGOAL, false, 0),
                &mut policy,
            )
            .expect("valid")
            .expect("decided");
        let joint = core.joint_value(&mut mixer).expect("all decided");
        assert_eq!(joint.subgoals, vec![cmd0.subgoal, cmd1.subgoal]);
        // The random policy has no value estimates; the sum mixer adds its zeros.
        assert_eq!((joint.q_tot, joint.agent_q.clone()), (0.0, vec![0.0, 0.0]));
        assert!(core.joint_value(&mut mixer).is_none(), "once per step");

        // Step 1: robot 0 continues, robot 1 achieved.
        core.on_observation(0, &obs(0, 0, 1), &mut policy)
            .expect("valid");
        let c = core
            .on_status(0, &status(0, 1, cmd0.subgoal, false, 1), &mut policy)
            .expect("valid")
            .expect("decided");
        assert_eq!(
            (c.subgoal, c.reason),
            (cmd0.subgoal, SubgoalReason::Continue.code())
        );
        core.on_observation(1, &obs(1, 0, 1), &mut policy)
            .expect("valid");
        let c = core
            .on_status(1, &status(1, 1, cmd1.subgoal, true, 1), &mut policy)
            .expect("valid")
            .expect("decided");
        assert_eq!(c.reason, SubgoalReason::Achieved.code());
        // Step 2: interval reached for robot 0.
        core.on_observation(0, &obs(0, 0, 2), &mut policy)
            .expect("valid");
        let c = core
            .on_status(0, &status(0, 2, cmd0.subgoal, false, 2), &mut policy)
            .expect("valid")
            .expect("decided");
        assert_eq!(c.reason, SubgoalReason::Interval.code());

        // Rejections: duplicates, wrong agent, bad subgoal in a status, bad state.
        assert_eq!(
            core.on_status(0, &status(0, 2, 0, false, 0), &mut policy)
                .unwrap_err()
                .kind(),
            "duplicate"
        );
        assert_eq!(
            core.on_status(0, &status(1, 3, 0, false, 0), &mut policy)
                .unwrap_err()
                .kind(),
            "agent_mismatch"
        );
        assert_eq!(
            core.on_status(1, &status(1, 3, 9, false, 0), &mut policy)
                .unwrap_err()
                .kind(),
            "subgoal_out_of_range"
        );
        let mut bad_state = state.clone();
        bad_state.step = 5;
        bad_state.agent_dirs.pop();
        assert_eq!(
            core.on_state(&bad_state).unwrap_err().kind(),
            "wrong_length"
        );
    }

    #[test]
    fn state_vector_is_cells_then_load_dir_per_agent() {
        let mut state = GridState {
            agent_dirs: vec![1, 3],
            agent_loads: vec![2, 0],
            ..Default::default()
        };
        state.cells.0[5] = 4;
        let v = state_vector(&state);
        assert_eq!(v.len(), 104);
        assert_eq!(v[5], 4.0);
        assert_eq!(&v[100..], &[2.0, 1.0, 0.0, 3.0]);
    }
}
