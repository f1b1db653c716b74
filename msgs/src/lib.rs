//! `gmah_msgs`: Rust mirrors of the ROS 2 interface package in this folder (`msg/*.msg`, the
//! source of truth). Each struct lists its fields in the `.msg` order, which is the CDR wire
//! layout ros2-client serialises serde structs with; `tests/msg_files.rs` checks them against the
//! `.msg` files. No ROS or DDS dependency: nodes add the transport.
//!
//! | message | topic (SPEC 4.2) |
//! |---|---|
//! | [`GridState`] | `/sim/state` |
//! | [`Observation`] | `/robot_<i>/observation` |
//! | [`Action`] | `/robot_<i>/action` |
//! | [`SubgoalStatus`] | `/robot_<i>/subgoal_status` |
//! | [`SubgoalCommand`] | `/robot_<i>/subgoal` |
//! | [`EpisodeStats`] | `/sim/episode_stats` |
//! | [`JointGoalValue`] | `/coordinator/q_tot` |

mod cells;
mod messages;
pub mod type_hash;
mod validate;

pub use cells::{Cells, N_CELLS};
pub use messages::{
    Action, EpisodeStats, GridState, JointGoalValue, Observation, SubgoalCommand, SubgoalReason,
    SubgoalStatus,
};
pub use type_hash::{gmah_type_hash, TypeHashError};
pub use validate::{Freshness, Limits, Rejection, Stamp};

/// The ROS 2 package name of these interfaces.
pub const PACKAGE: &str = "gmah_msgs";

/// A message of this package: its interface name, and the `.msg` text it mirrors.
pub trait RosMessage:
    serde::Serialize + serde::de::DeserializeOwned + Clone + std::fmt::Debug + Send + Sync + 'static
{
    /// Interface name inside the package, e.g. `"GridState"`.
    const NAME: &'static str;
    /// The `.msg` definition (embedded at build time), e.g. for MCAP `ros2msg` schemas.
    const DEFINITION: &'static str;

    /// The ROS 2 type name, `gmah_msgs/msg/<Name>`.
    fn ros_type_name() -> String {
        format!("{PACKAGE}/msg/{}", Self::NAME)
    }

    /// The DDS type name ROS 2 uses on the wire, `gmah_msgs::msg::dds_::<Name>_`.
    fn dds_type_name() -> String {
        format!("{PACKAGE}::msg::dds_::{}_", Self::NAME)
    }
}

/// Every interface of the package as (name, `.msg` text), in the CMakeLists.txt order.
pub const DEFINITIONS: &[(&str, &str)] = &[
    (GridState::NAME, GridState::DEFINITION),
    (Observation::NAME, Observation::DEFINITION),
    (Action::NAME, Action::DEFINITION),
    (SubgoalStatus::NAME, SubgoalStatus::DEFINITION),
    (SubgoalCommand::NAME, SubgoalCommand::DEFINITION),
    (EpisodeStats::NAME, EpisodeStats::DEFINITION),
    (JointGoalValue::NAME, JointGoalValue::DEFINITION),
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn type_names_follow_ros2_conventions() {
        assert_eq!(GridState::ros_type_name(), "gmah_msgs/msg/GridState");
        assert_eq!(
            SubgoalCommand::dds_type_name(),
            "gmah_msgs::msg::dds_::SubgoalCommand_"
        );
    }

    #[test]
    fn definitions_are_the_msg_files() {
        for (name, text) in DEFINITIONS {
            assert!(
                text.contains("uint32 episode"),
                "{name}.msg should carry the episode stamp"
            );
        }
        assert_eq!(DEFINITIONS.len(), 7);
    }
}
