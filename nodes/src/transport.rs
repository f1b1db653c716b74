//! DDS set-up and the topic table (SPEC 4.2-4.4): the domain from `ROS_DOMAIN_ID`, a participant
//! bound to loopback unless multi-host is asked for explicitly, topic names, and the QoS of each
//! topic.
//!
//! | topic | QoS | why |
//! |---|---|---|
//! | `/robot_<i>/observation` | reliable, volatile, keep-last 64 | a lost observation stalls a robot for the action timeout; 64 covers any burst (an episode boundary publishes 2 in a row) |
//! | `/robot_<i>/action` | reliable, volatile, keep-last 64 | a lost action is a timeout at the sim |
//! | `/robot_<i>/subgoal_status` | reliable, volatile, keep-last 64 | the coordinator answers each status once |
//! | `/robot_<i>/subgoal` | reliable, volatile, keep-last 64 | a lost command is a subgoal timeout at the robot |
//! | `/sim/state` | reliable, volatile, keep-last 64 | the mixer needs the state of every step |
//! | `/sim/episode_stats` | reliable, transient-local, keep-last 64 | a launcher or tool that joins late still gets recent episodes |
//! | `/coordinator/q_tot` | best-effort, volatile, keep-last 16 | for tools only; losing one must never slow the graph |
//! | `/sim/map`, `/sim/markers`, `/sim/robot_poses` | reliable, transient-local, keep-last 1 | viewers (RViz2, Foxglove) that join late get the current picture at once |
//!
//! Volatile, not transient-local, for the lockstep topics: a respawned robot must not act on
//! observations from before it started. Keep-last, not keep-all: RustDDS caps keep-all at 64
//! samples anyway (SPEC 4.4), and keep-last states the depth.

use std::net::Ipv4Addr;

use anyhow::{bail, Context as _};
use ros2_client::dds::rustdds::DomainParticipantBuilder;
use ros2_client::qos::{Durability, History, WhenFull};
use ros2_client::{Context, QosProfile};

/// How far DDS reaches.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum NetworkScope {
    /// 127.0.0.1 only (the default, like `ROS_LOCALHOST_ONLY=1`).
    Localhost,
    /// These interfaces (by address), for a multi-host graph. Asked for explicitly with the
    /// `network_interfaces` parameter.
    Interfaces(Vec<Ipv4Addr>),
}

impl NetworkScope {
    /// From the `network_interfaces` parameter (a list of IPv4 addresses; empty = localhost).
    pub fn from_param(addrs: &[String]) -> anyhow::Result<NetworkScope> {
        if addrs.is_empty() {
            return Ok(NetworkScope::Localhost);
        }
        let parsed = addrs
            .iter()
            .map(|a| {
                a.parse::<Ipv4Addr>()
                    .with_context(|| format!("network_interfaces: `{a}` is not an IPv4 address"))
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        Ok(NetworkScope::Interfaces(parsed))
    }

    fn addresses(&self) -> Vec<Ipv4Addr> {
        match self {
            NetworkScope::Localhost => vec![Ipv4Addr::LOCALHOST],
            NetworkScope::Interfaces(addrs) => addrs.clone(),
        }
    }
}

/// The DDS domain from `ROS_DOMAIN_ID` (0 when unset), checked against ROS 2's range.
pub fn domain_id_from_env() -> anyhow::Result<u16> {
    match std::env::var("ROS_DOMAIN_ID") {
        Err(std::env::VarError::NotPresent) => Ok(0),
        Err(e) => bail!("ROS_DOMAIN_ID: {e}"),
        Ok(s) if s.trim().is_empty() => Ok(0),
        Ok(s) => {
            let id: u16 = s
                .trim()
                .parse()
                .with_context(|| format!("ROS_DOMAIN_ID `{s}` is not a number"))?;
            // RTPS port arithmetic leaves 0..=232 for domain ids (ROS 2 documents 0..=101 as safe).
            if id > 232 {
                bail!("ROS_DOMAIN_ID {id} is outside 0..=232");
            }
            Ok(id)
        }
    }
}

/// A ros2-client context on a participant restricted to `scope`. `Context::new()` would ignore
/// the domain and announce on every interface (SPEC 4.4), so the participant is built here.
pub fn make_context(domain: u16, scope: &NetworkScope) -> anyhow::Result<Context> {
    // Before any endpoint exists: each carries its type's REP 2011 hash in USER_DATA.
    crate::ros_types::register_type_hashes();
    let participant = DomainParticipantBuilder::new(domain)
        .with_only_networks(scope.addresses())
        .build()
        .with_context(|| format!("creating the DDS participant on domain {domain} ({scope:?})"))?;
    Context::from_domain_participant(participant).context("creating the ROS 2 context")
}

/// QoS of the lockstep topics (observation, action, subgoal status/command, state).
pub fn lockstep_qos() -> QosProfile {
    QosProfile::publisher_default()
        .reliability_reliable(WhenFull::Wait(std::time::Duration::from_millis(200)))
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 64 })
}

/// QoS of `/sim/episode_stats`.
pub fn stats_qos() -> QosProfile {
    QosProfile::publisher_default()
        .reliability_reliable(WhenFull::Wait(std::time::Duration::from_millis(200)))
        .durability(Durability::TransientLocal)
        .history(History::KeepLast { depth: 64 })
}

/// QoS of the visualization topics (`/sim/map`, `/sim/markers`, `/sim/robot_poses`): the
/// latest sample kept for viewers that join late (RViz2's and Foxglove's map displays ask for
/// transient-local), reliable, depth 1 (only the current picture matters).
pub fn viz_qos() -> QosProfile {
    QosProfile::publisher_default()
        .reliability_reliable(WhenFull::Wait(std::time::Duration::from_millis(20)))
        .durability(Durability::TransientLocal)
        .history(History::KeepLast { depth: 1 })
}

/// QoS of `/coordinator/q_tot`.
pub fn tools_qos() -> QosProfile {
    QosProfile::publisher_default()
        .reliability_best_effort()
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 16 })
}

/// Topic names of the graph (SPEC 4.2). Robots use the relative names under their namespace.
pub mod topics {
    pub const STATE: &str = "/sim/state";
    pub const EPISODE_STATS: &str = "/sim/episode_stats";
    pub const Q_TOT: &str = "/coordinator/q_tot";
    /// Standard visualization topics of the sim (crate::viz).
    pub const MAP: &str = "/sim/map";
    pub const MARKERS: &str = "/sim/markers";
    pub const ROBOT_POSES: &str = "/sim/robot_poses";
    /// Relative names, resolved under `/robot_<i>`.
    pub const OBSERVATION: &str = "observation";
    pub const ACTION: &str = "action";
    pub const SUBGOAL_STATUS: &str = "subgoal_status";
    pub const SUBGOAL: &str = "subgoal";

    /// `/robot_<i>` for agent `i` (with the configurable prefix, default `robot_`).
    pub fn robot_namespace(prefix: &str, agent: usize) -> String {
        format!("/{prefix}{agent}")
    }

    /// `/robot_<i>/<leaf>`.
    pub fn robot_topic(prefix: &str, agent: usize, leaf: &str) -> String {
        format!("/{prefix}{agent}/{leaf}")
    }

    /// Every topic of an `n`-robot graph with its message type name, for tools and tests.
    pub fn all(prefix: &str, n: usize) -> Vec<(String, &'static str)> {
        let mut out = vec![
            (STATE.to_string(), "GridState"),
            (EPISODE_STATS.to_string(), "EpisodeStats"),
            (Q_TOT.to_string(), "JointGoalValue"),
        ];
        for i in 0..n {
            out.push((robot_topic(prefix, i, OBSERVATION), "Observation"));
            out.push((robot_topic(prefix, i, ACTION), "Action"));
            out.push((robot_topic(prefix, i, SUBGOAL_STATUS), "SubgoalStatus"));
            out.push((robot_topic(prefix, i, SUBGOAL), "SubgoalCommand"));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn network_scope_from_param() {
        assert_eq!(
            NetworkScope::from_param(&[]).expect("empty"),
            NetworkScope::Localhost
        );
        assert_eq!(
            NetworkScope::from_param(&["10.0.0.2".into()]).expect("ip"),
            NetworkScope::Interfaces(vec![Ipv4Addr::new(10, 0, 0, 2)])
        );
        assert!(NetworkScope::from_param(&["eth0".into()]).is_err());
        assert_eq!(
            NetworkScope::Localhost.addresses(),
            vec![Ipv4Addr::LOCALHOST]
        );
    }

    #[test]
    fn topic_table() {
        assert_eq!(
            topics::robot_topic("robot_", 2, topics::ACTION),
            "/robot_2/action"
        );
        let all = topics::all("robot_", 3);
        assert_eq!(all.len(), 3 + 4 * 3);
        assert!(all.contains(&("/robot_1/subgoal".to_string(), "SubgoalCommand")));
    }
}
