//! The message structs, one per `msg/*.msg` file, fields in the `.msg` order (the CDR layout).
//! Constants of the `.msg` files are associated constants here.

use serde::{Deserialize, Serialize};

use crate::{Cells, RosMessage};

macro_rules! ros_message {
    ($ty:ident, $file:literal) => {
        impl RosMessage for $ty {
            const NAME: &'static str = stringify!($ty);
            const DEFINITION: &'static str = include_str!(concat!("../msg/", $file));
        }
    };
}

/// `GridState.msg`: the global state at one step (`/sim/state`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct GridState {
    pub episode: u32,
    pub step: u32,
    pub cells: Cells,
    pub agent_rows: Vec<u8>,
    pub agent_cols: Vec<u8>,
    pub agent_dirs: Vec<u8>,
    pub agent_loads: Vec<u8>,
    pub trash_left: u8,
}
ros_message!(GridState, "GridState.msg");

/// `Observation.msg`: one agent's observation and the outcome of the step that led to it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    pub episode: u32,
    pub step: u32,
    pub agent_id: u8,
    pub obs: Vec<f32>,
    pub reward: f32,
    pub terminated: bool,
    pub truncated: bool,
    pub picked_small: bool,
    pub picked_split_piece: bool,
    pub split: bool,
    pub delivered: u8,
    pub collided: bool,
    pub facing_trash: bool,
    pub achieved: u8,
}
ros_message!(Observation, "Observation.msg");

impl Observation {
    /// The episode ended at this step: nobody acts on it.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }

    /// Whether subgoal `subgoal` is set in the achieved bitmask (false for ids >= 8).
    pub fn achieved_subgoal(&self, subgoal: u8) -> bool {
        subgoal < 8 && self.achieved & (1 << subgoal) != 0
    }
}

/// `Action.msg`: a robot's action answering the observation of `step`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Action {
    pub episode: u32,
    pub step: u32,
    pub agent_id: u8,
    pub action: u8,
}
ros_message!(Action, "Action.msg");

/// `SubgoalStatus.msg`: a robot's report on its subgoal at `step`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SubgoalStatus {
    pub episode: u32,
    pub step: u32,
    pub agent_id: u8,
    pub subgoal: u8,
    pub achieved: bool,
    pub steps_active: u32,
}
ros_message!(SubgoalStatus, "SubgoalStatus.msg");

impl SubgoalStatus {
    /// `NO_SUBGOAL`: the robot has not been given a subgoal in this episode.
    pub const NO_SUBGOAL: u8 = 255;
}

/// `SubgoalCommand.msg`: the coordinator's subgoal for one robot at `step`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SubgoalCommand {
    pub episode: u32,
    pub step: u32,
    pub agent_id: u8,
    pub subgoal: u8,
    /// A [`SubgoalReason`] code.
    pub reason: u8,
}
ros_message!(SubgoalCommand, "SubgoalCommand.msg");

/// The `REASON_*` constants of `SubgoalCommand.msg`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SubgoalReason {
    Continue = 0,
    Initial = 1,
    Achieved = 2,
    Interval = 3,
    Adaptive = 4,
}

impl SubgoalReason {
    pub const ALL: [SubgoalReason; 5] = [
        SubgoalReason::Continue,
        SubgoalReason::Initial,
        SubgoalReason::Achieved,
        SubgoalReason::Interval,
        SubgoalReason::Adaptive,
    ];

    /// The wire code (`REASON_*`).
    pub fn code(self) -> u8 {
        self as u8
    }

    /// The reason for a wire code, `None` for an unknown code.
    pub fn from_code(code: u8) -> Option<Self> {
        Self::ALL.into_iter().find(|r| r.code() == code)
    }

    pub fn as_str(self) -> &'static str {
        match self {
            SubgoalReason::Continue => "continue",
            SubgoalReason::Initial => "initial",
            SubgoalReason::Achieved => "achieved",
            SubgoalReason::Interval => "interval",
            SubgoalReason::Adaptive => "adaptive",
        }
    }
}

/// `EpisodeStats.msg`: what happened in one finished episode (`/sim/episode_stats`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeStats {
    pub episode: u32,
    pub seed: u64,
    pub steps: u32,
    pub team_return: f32,
    pub agent_returns: Vec<f32>,
    pub trash_delivered: u32,
    pub trash_total: u32,
    pub full_clear: bool,
    pub terminated: bool,
    pub truncated: bool,
    pub collisions: u32,
    pub action_hash: u64,
    pub action_timeouts: Vec<u32>,
    pub rejected_messages: u32,
    pub wall_time_s: f64,
    pub step_latency_us: Vec<f32>,
}
ros_message!(EpisodeStats, "EpisodeStats.msg");

/// `JointGoalValue.msg`: the goal mixer's `Q_tot` over the chosen subgoals (`/coordinator/q_tot`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct JointGoalValue {
    pub episode: u32,
    pub step: u32,
    pub q_tot: f32,
    pub subgoals: Vec<u8>,
    pub agent_q: Vec<f32>,
}
ros_message!(JointGoalValue, "JointGoalValue.msg");

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reason_codes_match_the_msg_constants() {
        for reason in SubgoalReason::ALL {
            let constant = format!(
                "uint8 REASON_{}={}",
                reason.as_str().to_uppercase(),
                reason.code()
            );
            assert!(
                SubgoalCommand::DEFINITION.contains(&constant),
                "SubgoalCommand.msg lacks `{constant}`"
            );
            assert_eq!(SubgoalReason::from_code(reason.code()), Some(reason));
        }
        assert_eq!(SubgoalReason::from_code(5), None);
        assert!(SubgoalStatus::DEFINITION.contains("uint8 NO_SUBGOAL=255"));
    }

    #[test]
    fn achieved_bitmask() {
        let obs = Observation {
            achieved: 0b1010,
            ..Default::default()
        };
        assert!(!obs.achieved_subgoal(0));
        assert!(obs.achieved_subgoal(1));
        assert!(obs.achieved_subgoal(3));
        assert!(!obs.achieved_subgoal(200));
    }
}
