//! The robot's side of the lockstep: report the subgoal on each observation, wait for the
//! coordinator's command (or the subgoal timeout), act.

use gmah_msgs::{
    Action, Freshness, Limits, Observation, Rejection, Stamp, SubgoalCommand, SubgoalReason,
    SubgoalStatus,
};

use super::{first_observation, stamp_of_obs};
use crate::policy::RobotPolicy;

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
#[cfg(test)]
mod tests {
    use super::*;
    use crate::lockstep::test_util::{obs, LIMITS};
    use crate::policy::RandomRobot;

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
}
