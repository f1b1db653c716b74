//! The graph as DDS discovery sees it from a tool's participant: ROS topics (`rt/...`) with
//! their types, and the remote writers and readers on each with their QoS. Built from RustDDS's
//! discovery database snapshots (`discovered_topics/readers/writers`), which hold remote
//! endpoints only, so the tool's own readers never count.

use std::collections::BTreeMap;
use std::time::Duration;

use ros2_client::dds::rustdds::policy::{Durability, History, Liveliness, Reliability};
use ros2_client::dds::rustdds::{DomainParticipant, QosPolicies, GUID};

use super::registry::{ros_topic_name, ros_type_name};

/// One remote endpoint (a DataWriter or DataReader) on a topic.
#[derive(Debug, Clone)]
pub struct Endpoint {
    pub guid: GUID,
    pub qos: QosPolicies,
}

/// One ROS topic.
#[derive(Debug, Clone, Default)]
pub struct TopicInfo {
    /// ROS name, `/sim/state`.
    pub name: String,
    /// DDS name, `rt/sim/state`.
    pub dds_name: String,
    /// DDS type names seen on the topic (one, unless peers disagree).
    pub dds_types: Vec<String>,
    pub publishers: Vec<Endpoint>,
    pub subscribers: Vec<Endpoint>,
}

impl TopicInfo {
    /// The ROS type names, `gmah_msgs/msg/GridState`.
    pub fn ros_types(&self) -> Vec<String> {
        self.dds_types.iter().map(|t| ros_type_name(t)).collect()
    }
}

/// Every ROS topic discovered so far, by ROS name.
pub fn snapshot(participant: &DomainParticipant) -> BTreeMap<String, TopicInfo> {
    let mut topics: BTreeMap<String, TopicInfo> = BTreeMap::new();
    for w in participant.discovered_writers() {
        let data = &w.publication_topic_data;
        if let Some(info) = entry(&mut topics, &data.topic_name, &data.type_name) {
            info.publishers.push(Endpoint {
                guid: data.key,
                qos: writer_qos(data),
            });
        }
    }
    for r in participant.discovered_readers() {
        let data = &r.subscription_topic_data;
        if let Some(info) = entry(&mut topics, data.topic_name(), data.type_name()) {
            info.subscribers.push(Endpoint {
                guid: data.key(),
                qos: data.qos(),
            });
        }
    }
    // Topics announced without an endpoint left (or by topic discovery only).
    for t in participant.discovered_topics() {
        entry(&mut topics, t.topic_name(), t.type_name());
    }
    topics
}

/// The topic `dds_name` in `topics` (created on first sight, recording `dds_type`); `None` for
/// DDS topics that are not ROS topics.
fn entry<'a>(
    topics: &'a mut BTreeMap<String, TopicInfo>,
    dds_name: &str,
    dds_type: &str,
) -> Option<&'a mut TopicInfo> {
    let name = ros_topic_name(dds_name)?;
    let info = topics.entry(name.clone()).or_insert_with(|| TopicInfo {
        name,
        dds_name: dds_name.to_string(),
        ..Default::default()
    });
    if !info.dds_types.iter().any(|t| t == dds_type) {
        info.dds_types.push(dds_type.to_string());
    }
    Some(info)
}

fn writer_qos(
    data: &ros2_client::dds::rustdds::discovery::PublicationBuiltinTopicData,
) -> QosPolicies {
    let mut b = ros2_client::dds::rustdds::QosPolicyBuilder::new();
    if let Some(r) = data.reliability {
        b = b.reliability(r);
    }
    if let Some(d) = data.durability {
        b = b.durability(d);
    }
    if let Some(d) = data.deadline {
        b = b.deadline(d);
    }
    if let Some(l) = data.liveliness {
        b = b.liveliness(l);
    }
    if let Some(l) = data.lifespan {
        b = b.lifespan(l);
    }
    b.build()
}

/// Waits `spin` for discovery to settle (like `ros2 topic list --spin-time`).
/// Listens for at least `spin`, then for as long as discovery keeps finding endpoints (until
/// nothing new has appeared for [`QUIET`]), at most `3 * spin`: a participant that joined just
/// before the tool (or answers it late, as Fast DDS peers of rclpy do) is still being matched
/// when a fixed spin ends.
pub fn wait_settled(participant: &DomainParticipant, spin: Duration) {
    let started = std::time::Instant::now();
    let count = || {
        snapshot(participant)
            .values()
            .map(|t| t.publishers.len() + t.subscribers.len())
            .sum::<usize>()
    };
    std::thread::sleep(spin);
    let mut last = count();
    let mut quiet_since = std::time::Instant::now();
    while started.elapsed() < spin * 3 && quiet_since.elapsed() < QUIET {
        std::thread::sleep(Duration::from_millis(50));
        let now = count();
        if now != last {
            last = now;
            quiet_since = std::time::Instant::now();
        }
    }
}

/// How long discovery must stay unchanged before [`wait_settled`] stops listening.
pub const QUIET: Duration = Duration::from_millis(500);

/// A QoS profile in the words `ros2 topic info -v` uses.
pub fn describe_qos(qos: &QosPolicies) -> Vec<(&'static str, String)> {
    let duration = |d: ros2_client::dds::rustdds::Duration| {
        if d.to_nanoseconds() >= i64::from(i32::MAX) * 1_000_000_000 {
            "Infinite".to_string()
        } else {
            format!("{} nanoseconds", d.to_nanoseconds())
        }
    };
    let reliability = match qos.reliability() {
        Some(Reliability::Reliable { .. }) => "RELIABLE",
        Some(Reliability::BestEffort) => "BEST_EFFORT",
        None => "UNKNOWN",
    };
    let history = match qos.history() {
        Some(History::KeepLast { depth }) => format!("KEEP_LAST ({depth})"),
        Some(History::KeepAll) => "KEEP_ALL".to_string(),
        // Discovery does not carry the history of remote endpoints.
        None => "UNKNOWN".to_string(),
    };
    let durability = match qos.durability() {
        Some(Durability::Volatile) | None => "VOLATILE",
        Some(Durability::TransientLocal) => "TRANSIENT_LOCAL",
        Some(Durability::Transient) => "TRANSIENT",
        Some(Durability::Persistent) => "PERSISTENT",
    };
    let (liveliness, lease) = match qos.liveliness() {
        None => ("AUTOMATIC", "Infinite".to_string()),
        Some(Liveliness::Automatic { lease_duration }) => ("AUTOMATIC", duration(lease_duration)),
        Some(Liveliness::ManualByParticipant { lease_duration }) => {
            ("MANUAL_BY_PARTICIPANT", duration(lease_duration))
        }
        Some(Liveliness::ManualByTopic { lease_duration }) => {
            ("MANUAL_BY_TOPIC", duration(lease_duration))
        }
    };
    vec![
        ("Reliability", reliability.to_string()),
        ("History (Depth)", history),
        ("Durability", durability.to_string()),
        (
            "Lifespan",
            qos.lifespan()
                .map_or("Infinite".to_string(), |l| duration(l.duration)),
        ),
        (
            "Deadline",
            qos.deadline()
                .map_or("Infinite".to_string(), |d| duration(d.0)),
        ),
        ("Liveliness", liveliness.to_string()),
        ("Liveliness lease duration", lease),
    ]
}
