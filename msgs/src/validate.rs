//! Checks every node runs on a received sample before acting on it (SPEC 4.2, 5): agent id,
//! action and subgoal ranges, observation length, and step freshness. A failed check is a
//! [`Rejection`]: the node logs it, counts it and drops the sample.

use crate::{Action, GridState, Observation, SubgoalCommand, SubgoalReason, SubgoalStatus};

/// (episode, step): the lockstep position a sample belongs to. Ordered episode first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize)]
pub struct Stamp {
    pub episode: u32,
    pub step: u32,
}

impl Stamp {
    pub fn new(episode: u32, step: u32) -> Self {
        Stamp { episode, step }
    }

    /// Accepts `got` only if it is strictly newer than `last` (a node's last accepted stamp on
    /// one input): equal is a duplicate, older is stale.
    pub fn check_newer(last: Option<Stamp>, got: Stamp) -> Result<(), Rejection> {
        match last {
            Some(last) if got == last => Err(Rejection::DuplicateStep { got }),
            Some(last) if got < last => Err(Rejection::StaleStep { got, current: last }),
            _ => Ok(()),
        }
    }

    /// Accepts `got` only if it is exactly `current` (the sim collecting actions for a step).
    pub fn check_current(current: Stamp, got: Stamp) -> Result<(), Rejection> {
        if got < current {
            Err(Rejection::StaleStep { got, current })
        } else if got > current {
            Err(Rejection::FutureStep { got, current })
        } else {
            Ok(())
        }
    }
}

impl std::fmt::Display for Stamp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "episode {} step {}", self.episode, self.step)
    }
}

/// Step freshness of one input stream (observations from the sim, statuses from a robot):
/// accepts only stamps newer than the last accepted one. A single bogus sample stamped far in
/// the future would otherwise make every real sample after it stale forever; so after
/// [`Freshness::RESYNC_AFTER`] consecutive stale samples that are themselves in increasing
/// order, the stream is taken to be the real one and the last stamp is reset to it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Freshness {
    last: Option<Stamp>,
    stale_run: u32,
    stale_last: Option<Stamp>,
}

impl Freshness {
    /// Consecutive, increasing stale samples after which the stream resynchronises.
    pub const RESYNC_AFTER: u32 = 3;

    /// The last accepted stamp.
    pub fn last(&self) -> Option<Stamp> {
        self.last
    }

    /// Accepts `got` (and remembers it) or says why not.
    pub fn check(&mut self, got: Stamp) -> Result<(), Rejection> {
        match Stamp::check_newer(self.last, got) {
            Ok(()) => {
                self.accept(got);
                Ok(())
            }
            Err(Rejection::StaleStep { .. }) if !matches!(self.stale_last, Some(s) if got <= s) => {
                self.stale_run += 1;
                self.stale_last = Some(got);
                if self.stale_run >= Self::RESYNC_AFTER {
                    self.accept(got);
                    return Ok(());
                }
                Stamp::check_newer(self.last, got)
            }
            Err(other) => {
                if matches!(other, Rejection::StaleStep { .. }) {
                    // Stale but not increasing: not a coherent stream, start counting again.
                    self.stale_run = 1;
                    self.stale_last = Some(got);
                }
                Err(other)
            }
        }
    }

    fn accept(&mut self, got: Stamp) {
        self.last = Some(got);
        self.stale_run = 0;
        self.stale_last = None;
    }
}

/// Why a sample was dropped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Rejection {
    #[error("unknown agent id {agent} (the graph has agents 0..{n_agents})")]
    UnknownAgent { agent: u8, n_agents: u8 },
    #[error("agent id {got} on a topic of agent {expected}")]
    AgentMismatch { expected: u8, got: u8 },
    #[error("action {action} is outside 0..{n_actions}")]
    ActionOutOfRange { action: u8, n_actions: u8 },
    #[error("subgoal {subgoal} is outside 0..{n_subgoals}")]
    SubgoalOutOfRange { subgoal: u8, n_subgoals: u8 },
    #[error("unknown subgoal reason code {0}")]
    UnknownReason(u8),
    #[error("{field} has {got} values, expected {expected}")]
    WrongLength {
        field: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("non-finite value in {0}")]
    NonFinite(&'static str),
    #[error("stale: {got} is older than {current}")]
    StaleStep { got: Stamp, current: Stamp },
    #[error("duplicate: {got} was already received")]
    DuplicateStep { got: Stamp },
    #[error("future: {got} is ahead of {current}")]
    FutureStep { got: Stamp, current: Stamp },
    #[error("late: {got} was already acted on without it (after the timeout)")]
    LateStep { got: Stamp },
    #[error("malformed sample: {0}")]
    Malformed(String),
}

impl Rejection {
    /// A short stable label for counters and logs (`"unknown_agent"`, `"stale"`, ...).
    pub fn kind(&self) -> &'static str {
        match self {
            Rejection::UnknownAgent { .. } => "unknown_agent",
            Rejection::AgentMismatch { .. } => "agent_mismatch",
            Rejection::ActionOutOfRange { .. } => "action_out_of_range",
            Rejection::SubgoalOutOfRange { .. } => "subgoal_out_of_range",
            Rejection::UnknownReason(_) => "unknown_reason",
            Rejection::WrongLength { .. } => "wrong_length",
            Rejection::NonFinite(_) => "non_finite",
            Rejection::StaleStep { .. } => "stale",
            Rejection::DuplicateStep { .. } => "duplicate",
            Rejection::FutureStep { .. } => "future",
            Rejection::LateStep { .. } => "late",
            Rejection::Malformed(_) => "malformed",
        }
    }
}

/// The sizes a graph's samples must respect.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    pub n_agents: u8,
    pub n_actions: u8,
    pub n_subgoals: u8,
    pub observation_dim: usize,
}

impl Limits {
    /// Checks that `agent` is one of the graph's agents and, when the sample came on agent
    /// `expected`'s own topic, that it is that agent.
    pub fn check_agent(&self, agent: u8, expected: Option<u8>) -> Result<(), Rejection> {
        if agent >= self.n_agents {
            return Err(Rejection::UnknownAgent {
                agent,
                n_agents: self.n_agents,
            });
        }
        match expected {
            Some(expected) if expected != agent => Err(Rejection::AgentMismatch {
                expected,
                got: agent,
            }),
            _ => Ok(()),
        }
    }

    pub fn check_subgoal(&self, subgoal: u8) -> Result<(), Rejection> {
        if subgoal >= self.n_subgoals {
            Err(Rejection::SubgoalOutOfRange {
                subgoal,
                n_subgoals: self.n_subgoals,
            })
        } else {
            Ok(())
        }
    }

    pub fn check_action(&self, msg: &Action, expected_agent: Option<u8>) -> Result<(), Rejection> {
        self.check_agent(msg.agent_id, expected_agent)?;
        if msg.action >= self.n_actions {
            return Err(Rejection::ActionOutOfRange {
                action: msg.action,
                n_actions: self.n_actions,
            });
        }
        Ok(())
    }

    pub fn check_command(
        &self,
        msg: &SubgoalCommand,
        expected_agent: Option<u8>,
    ) -> Result<SubgoalReason, Rejection> {
        self.check_agent(msg.agent_id, expected_agent)?;
        self.check_subgoal(msg.subgoal)?;
        SubgoalReason::from_code(msg.reason).ok_or(Rejection::UnknownReason(msg.reason))
    }

    pub fn check_status(
        &self,
        msg: &SubgoalStatus,
        expected_agent: Option<u8>,
    ) -> Result<(), Rejection> {
        self.check_agent(msg.agent_id, expected_agent)?;
        if msg.subgoal != SubgoalStatus::NO_SUBGOAL {
            self.check_subgoal(msg.subgoal)?;
        }
        Ok(())
    }

    pub fn check_observation(
        &self,
        msg: &Observation,
        expected_agent: Option<u8>,
    ) -> Result<(), Rejection> {
        self.check_agent(msg.agent_id, expected_agent)?;
        if msg.obs.len() != self.observation_dim {
            return Err(Rejection::WrongLength {
                field: "obs",
                expected: self.observation_dim,
                got: msg.obs.len(),
            });
        }
        if !msg.obs.iter().all(|v| v.is_finite()) || !msg.reward.is_finite() {
            return Err(Rejection::NonFinite("obs"));
        }
        Ok(())
    }

    pub fn check_state(&self, msg: &GridState) -> Result<(), Rejection> {
        let n = usize::from(self.n_agents);
        for (field, values) in [
            ("agent_rows", &msg.agent_rows),
            ("agent_cols", &msg.agent_cols),
            ("agent_dirs", &msg.agent_dirs),
            ("agent_loads", &msg.agent_loads),
        ] {
            if values.len() != n {
                return Err(Rejection::WrongLength {
                    field,
                    expected: n,
                    got: values.len(),
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMITS: Limits = Limits {
        n_agents: 3,
        n_actions: 6,
        n_subgoals: 4,
        observation_dim: 58,
    };

    #[test]
    fn stamps_order_episode_first() {
        assert!(Stamp::new(1, 0) > Stamp::new(0, 127));
        assert!(Stamp::check_newer(None, Stamp::new(0, 0)).is_ok());
        assert!(Stamp::check_newer(Some(Stamp::new(2, 5)), Stamp::new(3, 0)).is_ok());
        assert_eq!(
            Stamp::check_newer(Some(Stamp::new(2, 5)), Stamp::new(2, 5)),
            Err(Rejection::DuplicateStep {
                got: Stamp::new(2, 5)
            })
        );
        assert_eq!(
            Stamp::check_newer(Some(Stamp::new(2, 5)), Stamp::new(2, 4))
                .unwrap_err()
                .kind(),
            "stale"
        );
        assert_eq!(
            Stamp::check_current(Stamp::new(2, 5), Stamp::new(2, 6))
                .unwrap_err()
                .kind(),
            "future"
        );
        assert!(Stamp::check_current(Stamp::new(2, 5), Stamp::new(2, 5)).is_ok());
    }

    #[test]
    fn freshness_resyncs_after_a_bogus_future_stamp() {
        let mut f = Freshness::default();
        assert!(f.check(Stamp::new(0, 0)).is_ok());
        assert!(f.check(Stamp::new(0, 1)).is_ok());
        assert_eq!(f.check(Stamp::new(0, 1)).unwrap_err().kind(), "duplicate");
        // A bogus sample from the far future is accepted (it is newer) ...
        assert!(f.check(Stamp::new(1_000_000, 0)).is_ok());
        // ... then the real stream is stale twice, and on the third sample in order it wins.
        assert_eq!(f.check(Stamp::new(0, 2)).unwrap_err().kind(), "stale");
        assert_eq!(f.check(Stamp::new(0, 3)).unwrap_err().kind(), "stale");
        assert!(f.check(Stamp::new(0, 4)).is_ok());
        assert_eq!(f.last(), Some(Stamp::new(0, 4)));
        assert!(f.check(Stamp::new(0, 5)).is_ok());
        // Old samples replayed out of order never resync.
        let mut g = Freshness::default();
        g.check(Stamp::new(3, 0)).expect("first");
        for step in [5, 2, 7, 1, 6, 0] {
            assert!(
                g.check(Stamp::new(1, step)).is_err(),
                "step {step} accepted"
            );
        }
        assert_eq!(g.last(), Some(Stamp::new(3, 0)));
    }

    #[test]
    fn actions_are_range_checked() {
        let ok = Action {
            episode: 0,
            step: 0,
            agent_id: 2,
            action: 5,
        };
        assert!(LIMITS.check_action(&ok, Some(2)).is_ok());
        let bad_agent = Action {
            agent_id: 3,
            ..ok.clone()
        };
        assert_eq!(
            LIMITS.check_action(&bad_agent, None).unwrap_err().kind(),
            "unknown_agent"
        );
        assert_eq!(
            LIMITS.check_action(&ok, Some(1)).unwrap_err().kind(),
            "agent_mismatch"
        );
        let bad_action = Action {
            action: 6,
            ..ok.clone()
        };
        assert_eq!(
            LIMITS.check_action(&bad_action, Some(2)).unwrap_err(),
            Rejection::ActionOutOfRange {
                action: 6,
                n_actions: 6
            }
        );
    }

    #[test]
    fn commands_and_statuses_are_range_checked() {
        let cmd = SubgoalCommand {
            agent_id: 0,
            subgoal: 3,
            reason: SubgoalReason::Interval.code(),
            ..Default::default()
        };
        assert_eq!(
            LIMITS.check_command(&cmd, Some(0)),
            Ok(SubgoalReason::Interval)
        );
        let bad_goal = SubgoalCommand {
            subgoal: 4,
            ..cmd.clone()
        };
        assert_eq!(
            LIMITS.check_command(&bad_goal, Some(0)).unwrap_err().kind(),
            "subgoal_out_of_range"
        );
        let bad_reason = SubgoalCommand {
            reason: 9,
            ..cmd.clone()
        };
        assert_eq!(
            LIMITS.check_command(&bad_reason, Some(0)),
            Err(Rejection::UnknownReason(9))
        );
        let none_yet = SubgoalStatus {
            subgoal: SubgoalStatus::NO_SUBGOAL,
            ..Default::default()
        };
        assert!(LIMITS.check_status(&none_yet, Some(0)).is_ok());
        let bad_status = SubgoalStatus {
            subgoal: 7,
            ..Default::default()
        };
        assert!(LIMITS.check_status(&bad_status, Some(0)).is_err());
    }

    #[test]
    fn observations_are_length_and_finiteness_checked() {
        let mut obs = Observation {
            agent_id: 1,
            obs: vec![0.0; 58],
            ..Default::default()
        };
        assert!(LIMITS.check_observation(&obs, Some(1)).is_ok());
        obs.obs.pop();
        assert_eq!(
            LIMITS.check_observation(&obs, Some(1)).unwrap_err().kind(),
            "wrong_length"
        );
        obs.obs.push(f32::NAN);
        assert_eq!(
            LIMITS.check_observation(&obs, Some(1)).unwrap_err().kind(),
            "non_finite"
        );
    }

    #[test]
    fn states_need_one_entry_per_agent() {
        let mut state = GridState {
            agent_rows: vec![0; 3],
            agent_cols: vec![0; 3],
            agent_dirs: vec![1; 3],
            agent_loads: vec![0; 3],
            ..Default::default()
        };
        assert!(LIMITS.check_state(&state).is_ok());
        state.agent_loads.push(0);
        assert!(LIMITS.check_state(&state).is_err());
    }
}
