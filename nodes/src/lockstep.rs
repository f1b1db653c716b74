//! The lockstep protocol of SPEC 4.2 as plain state machines, one per node role, free of DDS so
//! they can be tested directly. The binaries feed them received samples and publish what they
//! return.
//!
//! Step t: sim publishes state(t) and observation_i(t) -> robot i publishes status_i(t) ->
//! coordinator publishes command_i(t) (and q_tot(t) once every robot is decided) -> robot i
//! publishes action_i(t) -> sim steps when every action for t is in or the action timeout passes.
//!
//! Every input is checked (agent id, ranges, lengths, step freshness); a failed check is a
//! [`Rejection`] that the caller logs and counts, and the sample changes nothing.

use gmah_msgs::{
    Action, Freshness, GridState, JointGoalValue, Limits, Observation, Rejection, Stamp,
    SubgoalCommand, SubgoalReason, SubgoalStatus,
};

use crate::policy::{decide, GoalMixer, RobotPolicy, Schedule, SubgoalPolicy};

fn stamp_of_obs(msg: &Observation) -> Stamp {
    Stamp::new(msg.episode, msg.step)
}

/// The observation a policy's `begin_episode` gets: `msg`'s when it is its episode's step-0
/// (reset) observation, `None` for a later step (the node joined late or missed step 0).
fn first_observation(msg: &Observation) -> Option<&[f32]> {
    (msg.step == 0 && !msg.done()).then_some(&msg.obs[..])
}

// ------------------------------------------------------------------------------------------------
// sim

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

// ------------------------------------------------------------------------------------------------
// robot

/// A step the robot has reported on and is waiting to act on.
#[derive(Debug, Clone)]
struct PendingStep {
    stamp: Stamp,
    obs: Vec<f32>,
}

/// What a robot node does with its inputs.
#[derive(Debug, Clone)]
pub struct RobotCore {
    agent: u8,
    limits: Limits,
    obs_fresh: Freshness,
    episode: Option<u32>,
    subgoal: Option<u8>,
    steps_active: u32,
    pending: Option<PendingStep>,
    last_command: Option<Stamp>,
    /// Subgoal used when the coordinator never answered in this episode.
    pub fallback_subgoal: u8,
}

/// What the robot should do after an observation.
#[derive(Debug, Clone, PartialEq)]
pub enum RobotStep {
    /// Publish this status, then wait for the command (or the subgoal timeout) and act.
    Report(SubgoalStatus),
    /// The episode ended at this observation: nothing to do.
    EpisodeOver,
}

impl RobotCore {
    pub fn new(agent: u8, limits: Limits) -> Self {
        RobotCore {
            agent,
            limits,
            obs_fresh: Freshness::default(),
            episode: None,
            subgoal: None,
            steps_active: 0,
            pending: None,
            last_command: None,
            fallback_subgoal: 0,
        }
    }

    /// The stamp the robot waits to act on, if any.
    pub fn pending(&self) -> Option<Stamp> {
        self.pending.as_ref().map(|p| p.stamp)
    }

    pub fn subgoal(&self) -> Option<u8> {
        self.subgoal
    }

    /// An observation from the robot's own observation topic. A still-pending older step is
    /// abandoned (the sim has moved on without it).
    pub fn on_observation(
        &mut self,
        msg: &Observation,
        policy: &mut dyn RobotPolicy,
    ) -> Result<(RobotStep, Option<Stamp>), Rejection> {
        self.limits.check_observation(msg, Some(self.agent))?;
        let stamp = stamp_of_obs(msg);
        self.obs_fresh.check(stamp)?;
        let abandoned = self.pending.take().map(|p| p.stamp);
        if self.episode != Some(msg.episode) {
            self.episode = Some(msg.episode);
            self.subgoal = None;
            self.steps_active = 0;
            policy.begin_episode(msg.episode, first_observation(msg));
        }
        if msg.done() {
            return Ok((RobotStep::EpisodeOver, abandoned));
        }
        let status = SubgoalStatus {
            episode: msg.episode,
            step: msg.step,
            agent_id: self.agent,
            subgoal: self.subgoal.unwrap_or(SubgoalStatus::NO_SUBGOAL),
            achieved: self.subgoal.is_some_and(|g| msg.achieved_subgoal(g)),
            steps_active: self.steps_active,
        };
        self.pending = Some(PendingStep {
            stamp,
            obs: msg.obs.clone(),
        });
        Ok((RobotStep::Report(status), abandoned))
    }

    /// A command from the robot's own subgoal topic; `Ok(())` when it applies to the pending
    /// step (then call [`RobotCore::act`]).
    pub fn on_command(&mut self, msg: &SubgoalCommand) -> Result<SubgoalReason, Rejection> {
        let reason = self.limits.check_command(msg, Some(self.agent))?;
        let got = Stamp::new(msg.episode, msg.step);
        match &self.pending {
            Some(p) => Stamp::check_current(p.stamp, got)?,
            // Nothing pending: a repeat of a command already applied, a late one for a step
            // the robot already acted on after its subgoal timeout (stale), or one ahead.
            None => match self.obs_fresh.last() {
                _ if self.last_command == Some(got) => {
                    return Err(Rejection::DuplicateStep { got })
                }
                Some(last) if got > last => {
                    return Err(Rejection::FutureStep { got, current: last })
                }
                Some(last) if got == last => return Err(Rejection::LateStep { got }),
                Some(last) => return Err(Rejection::StaleStep { got, current: last }),
                None => {
                    return Err(Rejection::FutureStep {
                        got,
                        current: Stamp::new(0, 0),
                    })
                }
            },
        }
        self.last_command = Some(got);
        // Any (re)assignment starts the subgoal's count again, also when the coordinator
        // chose the same subgoal anew (as the trainer's `SubgoalScheduler::assign` does).
        if reason != SubgoalReason::Continue || self.subgoal != Some(msg.subgoal) {
            self.subgoal = Some(msg.subgoal);
            self.steps_active = 0;
        }
        Ok(reason)
    }

    /// Acts on the pending step with the current subgoal (after a command, or when the
    /// subgoal timeout passed: the robot keeps its subgoal). `None` if nothing is pending.
    pub fn act(&mut self, policy: &mut dyn RobotPolicy) -> Option<Action> {
        let pending = self.pending.take()?;
        let subgoal = *self.subgoal.get_or_insert(self.fallback_subgoal);
        let action = policy.act(&pending.obs, subgoal);
        self.steps_active += 1;
        Some(Action {
            episode: pending.stamp.episode,
            step: pending.stamp.step,
            agent_id: self.agent,
            action,
        })
    }
}

// ------------------------------------------------------------------------------------------------
// coordinator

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
    use crate::policy::{RandomRobot, RandomSubgoals, SumMixer};

    const LIMITS: Limits = Limits {
        n_agents: 2,
        n_actions: 6,
        n_subgoals: 4,
        observation_dim: 3,
    };

    fn obs(agent: u8, episode: u32, step: u32) -> Observation {
        Observation {
            episode,
            step,
            agent_id: agent,
            obs: vec![1.0, 2.0, 3.0],
            ..Default::default()
        }
    }

    fn action(agent: u8, episode: u32, step: u32, a: u8) -> Action {
        Action {
            episode,
            step,
            agent_id: agent,
            action: a,
        }
    }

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
    fn robot_reports_waits_and_acts_on_its_command() {
        let mut policy = RandomRobot::new(0, 1, 6);
        let mut robot = RobotCore::new(1, LIMITS);
        let (step, abandoned) = robot
            .on_observation(&obs(1, 0, 0), &mut policy)
            .expect("valid");
        assert_eq!(abandoned, None);
        let RobotStep::Report(status) = step else {
            panic!("expected a report")
        };
        assert_eq!(status.subgoal, SubgoalStatus::NO_SUBGOAL);
        assert!(!status.achieved);
        // Another robot's command, a bad subgoal, a wrong step: all rejected, nothing changes.
        let cmd = |agent, step, subgoal, reason: SubgoalReason| SubgoalCommand {
            episode: 0,
            step,
            agent_id: agent,
            subgoal,
            reason: reason.code(),
        };
        assert!(robot
            .on_command(&cmd(0, 0, 1, SubgoalReason::Initial))
            .is_err());
        assert!(robot
            .on_command(&cmd(1, 0, 7, SubgoalReason::Initial))
            .is_err());
        assert!(robot
            .on_command(&cmd(1, 1, 1, SubgoalReason::Initial))
            .is_err());
        assert_eq!(robot.pending(), Some(Stamp::new(0, 0)));
        assert_eq!(
            robot.on_command(&cmd(1, 0, 2, SubgoalReason::Initial)),
            Ok(SubgoalReason::Initial)
        );
        let act = robot.act(&mut policy).expect("pending step");
        assert_eq!((act.episode, act.step, act.agent_id), (0, 0, 1));
        assert!(act.action < 6);
        assert!(robot.act(&mut policy).is_none(), "acts once per step");
        // A repeat of the command is a duplicate.
        assert_eq!(
            robot
                .on_command(&cmd(1, 0, 2, SubgoalReason::Initial))
                .unwrap_err()
                .kind(),
            "duplicate"
        );

        // Step 1: subgoal 2 achieved.
        let mut o = obs(1, 0, 1);
        o.achieved = 1 << 2;
        let (RobotStep::Report(status), _) = robot.on_observation(&o, &mut policy).expect("ok")
        else {
            panic!("expected a report")
        };
        assert_eq!(
            (status.subgoal, status.achieved, status.steps_active),
            (2, true, 1)
        );
        // The coordinator is silent: the robot keeps subgoal 2.
        robot.act(&mut policy).expect("acts on timeout");
        assert_eq!(robot.subgoal(), Some(2));
        // The command for step 1 arrives late: not applied; step 0's again is a duplicate.
        assert_eq!(
            robot
                .on_command(&cmd(1, 1, 3, SubgoalReason::Achieved))
                .unwrap_err()
                .kind(),
            "late"
        );
        assert_eq!(
            robot
                .on_command(&cmd(1, 0, 3, SubgoalReason::Achieved))
                .unwrap_err()
                .kind(),
            "duplicate"
        );
        assert_eq!(robot.subgoal(), Some(2));

        // Stale and duplicate observations are rejected.
        assert_eq!(
            robot
                .on_observation(&obs(1, 0, 1), &mut policy)
                .unwrap_err()
                .kind(),
            "duplicate"
        );
        assert_eq!(
            robot
                .on_observation(&obs(1, 0, 0), &mut policy)
                .unwrap_err()
                .kind(),
            "stale"
        );
        assert_eq!(
            robot
                .on_observation(&obs(0, 0, 5), &mut policy)
                .unwrap_err()
                .kind(),
            "agent_mismatch"
        );

        // Step 2 reported but never acted on; step 3 arrives: step 2 is abandoned.
        robot
            .on_observation(&obs(1, 0, 2), &mut policy)
            .expect("ok");
        let (_, abandoned) = robot
            .on_observation(&obs(1, 0, 3), &mut policy)
            .expect("ok");
        assert_eq!(abandoned, Some(Stamp::new(0, 2)));

        // The terminal observation needs no action; a new episode resets the subgoal.
        let mut last = obs(1, 0, 4);
        last.truncated = true;
        assert_eq!(
            robot.on_observation(&last, &mut policy).expect("ok").0,
            RobotStep::EpisodeOver
        );
        let (RobotStep::Report(status), _) = robot
            .on_observation(&obs(1, 1, 0), &mut policy)
            .expect("ok")
        else {
            panic!("expected a report")
        };
        assert_eq!(status.subgoal, SubgoalStatus::NO_SUBGOAL);
    }

    #[test]
    fn reassigning_the_same_subgoal_restarts_its_count() {
        let mut policy = RandomRobot::new(0, 0, 6);
        let mut robot = RobotCore::new(0, LIMITS);
        let cmd = |step, reason: SubgoalReason| SubgoalCommand {
            episode: 0,
            step,
            agent_id: 0,
            subgoal: 1,
            reason: reason.code(),
        };
        let status_at = |robot: &mut RobotCore, policy: &mut RandomRobot, step| match robot
            .on_observation(&obs(0, 0, step), policy)
            .expect("valid")
            .0
        {
            RobotStep::Report(s) => s.steps_active,
            RobotStep::EpisodeOver => panic!("not over"),
        };
        status_at(&mut robot, &mut policy, 0);
        robot
            .on_command(&cmd(0, SubgoalReason::Initial))
            .expect("ok");
        robot.act(&mut policy);
        assert_eq!(status_at(&mut robot, &mut policy, 1), 1);
        robot
            .on_command(&cmd(1, SubgoalReason::Continue))
            .expect("ok");
        robot.act(&mut policy);
        assert_eq!(status_at(&mut robot, &mut policy, 2), 2);
        // Interval: the coordinator picks subgoal 1 again; the count starts over.
        robot
            .on_command(&cmd(2, SubgoalReason::Interval))
            .expect("ok");
        robot.act(&mut policy);
        assert_eq!(status_at(&mut robot, &mut policy, 3), 1);
    }

    #[test]
    fn robot_survives_a_forged_future_observation() {
        let mut policy = RandomRobot::new(0, 0, 6);
        let mut robot = RobotCore::new(0, LIMITS);
        robot
            .on_observation(&obs(0, 2, 10), &mut policy)
            .expect("real");
        robot.act(&mut policy).expect("acts");
        // Well-formed but stamped far ahead: indistinguishable from a real one, so accepted.
        robot
            .on_observation(&obs(0, 1_000_000, 0), &mut policy)
            .expect("forged");
        // The real stream goes on: stale twice, then the robot resynchronises to it.
        assert_eq!(
            robot
                .on_observation(&obs(0, 2, 11), &mut policy)
                .unwrap_err()
                .kind(),
            "stale"
        );
        assert_eq!(
            robot
                .on_observation(&obs(0, 2, 12), &mut policy)
                .unwrap_err()
                .kind(),
            "stale"
        );
        let (step, _) = robot
            .on_observation(&obs(0, 2, 13), &mut policy)
            .expect("resynced");
        assert!(matches!(step, RobotStep::Report(s) if (s.episode, s.step) == (2, 13)));
        assert_eq!(robot.pending(), Some(Stamp::new(2, 13)));
    }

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
