//! MCAP files the way rosbag2 writes them (the `ros2` profile): one schema per message type
//! (encoding `ros2msg`, data the `.msg` text with its dependencies appended in rosbag2's
//! `=====`/`MSG: pkg/msg/Type` form), one channel per topic (ROS name, message encoding `cdr`,
//! metadata `offered_qos_profiles` as rosbag2's YAML), and each message the serialized sample
//! (encapsulation header + CDR body) with receive time as log time and the writer's source
//! timestamp as publish time. Also the reading side used by `info` and `render`.

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use anyhow::Context as _;
use ros2_client::dds::rustdds::policy::{Durability, Liveliness, Reliability};
use ros2_client::dds::rustdds::QosPolicies;

use crate::topic::registry::{MessageKind, KINDS};

/// The separator rosbag2 puts between a `.msg` and each of its dependencies.
const DEPENDENCY_SEPARATOR: &str =
    "================================================================================";

/// The `ros2msg` schema text of `kind`: its `.msg` text, then every `gmah_msgs` type it uses
/// (directly or not), each as `=====...`, `MSG: gmah_msgs/msg/<Dep>`, its text.
pub fn schema_text(kind: &MessageKind) -> String {
    let mut text = kind.definition.trim_end().to_string();
    let mut seen = vec![kind.name];
    let mut queue = dependencies(kind.definition);
    while let Some(dep) = queue.pop() {
        if seen.contains(&dep.name) {
            continue;
        }
        seen.push(dep.name);
        text.push_str(&format!(
            "\n{DEPENDENCY_SEPARATOR}\nMSG: {}\n{}",
            dep.ros_type_name(),
            dep.definition.trim_end()
        ));
        queue.extend(dependencies(dep.definition));
    }
    text.push('\n');
    text
}

/// The `gmah_msgs` types a `.msg` text uses as field types (`GridState`, `gmah_msgs/GridState`,
/// `gmah_msgs/msg/GridState`, with or without array brackets).
fn dependencies(definition: &str) -> Vec<&'static MessageKind> {
    definition
        .lines()
        .map(|l| l.split('#').next().unwrap_or("").trim())
        .filter(|l| !l.is_empty() && !l.contains('='))
        .filter_map(|l| l.split_whitespace().next())
        .map(|ty| ty.split('[').next().unwrap_or(ty))
        .filter_map(|ty| {
            let name = ty.rsplit('/').next().unwrap_or(ty);
            KINDS.iter().find(|k| k.name == name)
        })
        .collect()
}

/// rosbag2's `offered_qos_profiles` YAML for writers with these QoS. Discovery does not carry a
/// remote writer's history, so history is 3 (unknown) with depth 0, as rosbag2 records it too;
/// enum values are rmw's (reliability 1 reliable / 2 best effort, durability 1 transient local /
/// 2 volatile, liveliness 1 automatic / 3 manual by topic).
pub fn offered_qos_yaml(offered: &[QosPolicies]) -> String {
    const INFINITE: (i64, i64) = (9_223_372_036, 854_775_807);
    let duration = |d: Option<ros2_client::dds::rustdds::Duration>| -> (i64, i64) {
        match d {
            Some(d) if d.to_nanoseconds() < i64::from(i32::MAX) * 1_000_000_000 => {
                let ns = d.to_nanoseconds();
                (ns / 1_000_000_000, ns % 1_000_000_000)
            }
            _ => INFINITE,
        }
    };
    let mut out = String::new();
    for q in offered {
        let reliability = match q.reliability() {
            Some(Reliability::BestEffort) => 2,
            _ => 1,
        };
        let durability = match q.durability() {
            Some(Durability::Volatile) | None => 2,
            Some(_) => 1,
        };
        let (liveliness, lease) = match q.liveliness() {
            Some(Liveliness::Automatic { lease_duration }) => (1, duration(Some(lease_duration))),
            Some(Liveliness::ManualByParticipant { lease_duration }) => {
                (2, duration(Some(lease_duration)))
            }
            Some(Liveliness::ManualByTopic { lease_duration }) => {
                (3, duration(Some(lease_duration)))
            }
            None => (1, INFINITE),
        };
        let deadline = duration(q.deadline().map(|d| d.0));
        let lifespan = duration(q.lifespan().map(|l| l.duration));
        out.push_str(&format!(
            "- history: 3\n  depth: 0\n  reliability: {reliability}\n  durability: {durability}\n  deadline:\n    sec: {}\n    nsec: {}\n  lifespan:\n    sec: {}\n    nsec: {}\n  liveliness: {liveliness}\n  liveliness_lease_duration:\n    sec: {}\n    nsec: {}\n  avoid_ros_namespace_conventions: false\n",
            deadline.0, deadline.1, lifespan.0, lifespan.1, lease.0, lease.1
        ));
    }
    if out.is_empty() {
        out.push_str("[]\n");
    }
    out
}

/// An MCAP file being written in the `ros2` profile.
pub struct BagWriter<W: Write + Seek> {
    writer: mcap::Writer<W>,
    /// Schema id per ROS type name (`gmah_msgs/msg/GridState`).
    schemas: BTreeMap<String, u16>,
    channels: BTreeMap<String, (u16, u32)>,
}

impl<W: Write + Seek> BagWriter<W> {
    pub fn new(out: W) -> anyhow::Result<Self> {
        let writer = mcap::WriteOptions::new()
            .profile("ros2")
            .library(format!("gmah-record {}", env!("CARGO_PKG_VERSION")))
            .compression(None)
            .create(out)
            .context("starting the MCAP file")?;
        Ok(BagWriter {
            writer,
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
        })
    }

    /// Whether `topic` has a channel yet.
    pub fn has_channel(&self, topic: &str) -> bool {
        self.channels.contains_key(topic)
    }

    /// Adds the channel of `topic` (ROS name) carrying `kind`, offered with `offered` QoS.
    pub fn add_channel(
        &mut self,
        topic: &str,
        kind: &'static MessageKind,
        offered: &[QosPolicies],
    ) -> anyhow::Result<()> {
        self.add_channel_with_schema(topic, &kind.ros_type_name(), &schema_text(kind), offered)
    }

    /// Adds the channel of `topic` carrying `ros_type` (`pkg/msg/Type`) whose `ros2msg` schema
    /// is `schema` (e.g. a standard visualization type, `gmah_nodes::ros_types::ros2msg_schema`).
    pub fn add_channel_with_schema(
        &mut self,
        topic: &str,
        ros_type: &str,
        schema: &str,
        offered: &[QosPolicies],
    ) -> anyhow::Result<()> {
        let schema = match self.schemas.get(ros_type) {
            Some(&id) => id,
            None => {
                let id = self
                    .writer
                    .add_schema(ros_type, "ros2msg", schema.as_bytes())
                    .with_context(|| format!("adding the schema of {ros_type}"))?;
                self.schemas.insert(ros_type.to_string(), id);
                id
            }
        };
        let metadata = BTreeMap::from([(
            "offered_qos_profiles".to_string(),
            offered_qos_yaml(offered),
        )]);
        let id = self
            .writer
            .add_channel(schema, topic, "cdr", &metadata)
            .with_context(|| format!("adding the channel of {topic}"))?;
        self.channels.insert(topic.to_string(), (id, 0));
        Ok(())
    }

    /// Writes one message on `topic` (whose channel must exist).
    pub fn write(
        &mut self,
        topic: &str,
        log_time_ns: u64,
        publish_time_ns: u64,
        data: &[u8],
    ) -> anyhow::Result<()> {
        let (id, sequence) = self
            .channels
            .get_mut(topic)
            .with_context(|| format!("no channel for {topic}"))?;
        *sequence += 1;
        let header = mcap::records::MessageHeader {
            channel_id: *id,
            sequence: *sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        self.writer
            .write_to_known_channel(&header, data)
            .with_context(|| format!("writing a message of {topic}"))
    }

    /// Messages written per topic.
    pub fn counts(&self) -> BTreeMap<String, u32> {
        self.channels
            .iter()
            .map(|(t, (_, n))| (t.clone(), *n))
            .collect()
    }

    /// Writes the summary and footer.
    pub fn finish(mut self) -> anyhow::Result<()> {
        self.writer.finish().context("finishing the MCAP file")?;
        Ok(())
    }
}

// Reading lives in the library, next to the bounds-checked walk it relies on (and where the
// fuzz tests in tests/fuzz_parsers.rs reach it).
pub use gmah_nodes::mcap_scan::read_messages;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::topic::raw::reader_qos;
    use crate::topic::registry::{encode, lookup};

    #[test]
    fn schema_is_the_msg_text() {
        let kind = lookup("gmah_msgs/msg/GridState").expect("known");
        let text = schema_text(kind);
        assert!(text.starts_with("# Global state of the Trash-Grid world"));
        assert!(text.contains("uint8[100] cells"));
        // gmah_msgs types use primitives only: no dependency section.
        assert!(!text.contains(DEPENDENCY_SEPARATOR));
    }

    #[test]
    fn dependencies_are_found_in_field_types() {
        let deps = dependencies("# c\nuint32 a\ngmah_msgs/GridState s\nAction[] acts\nuint8 X=1\n");
        let names: Vec<&str> = deps.iter().map(|k| k.name).collect();
        assert_eq!(names, vec!["GridState", "Action"]);
    }

    #[test]
    fn qos_yaml_like_rosbag2() {
        let yaml = offered_qos_yaml(&[reader_qos(true, true), reader_qos(false, false)]);
        let parsed: Vec<serde_yaml::Value> = serde_yaml::from_str(&yaml).expect("valid YAML");
        assert_eq!(parsed.len(), 2);
        assert_eq!(parsed[0]["reliability"], serde_yaml::Value::from(1));
        assert_eq!(parsed[0]["durability"], serde_yaml::Value::from(1));
        assert_eq!(parsed[1]["reliability"], serde_yaml::Value::from(2));
        assert_eq!(parsed[1]["durability"], serde_yaml::Value::from(2));
        assert_eq!(
            parsed[1]["deadline"]["sec"],
            serde_yaml::Value::from(9_223_372_036i64)
        );
    }

    #[test]
    fn writes_and_reads_back() {
        let kind = lookup("gmah_msgs/msg/Action").expect("known");
        let mut buf = std::io::Cursor::new(Vec::new());
        let mut bag = BagWriter::new(&mut buf).expect("writer");
        bag.add_channel("/robot_0/action", kind, &[reader_qos(true, false)])
            .expect("channel");
        for step in 0..3 {
            let msg = gmah_msgs::Action {
                episode: 0,
                step,
                agent_id: 0,
                action: 2,
            };
            bag.write("/robot_0/action", 10 + u64::from(step), 5, &encode(&msg))
                .expect("write");
        }
        assert!(bag.write("/nope", 0, 0, &[]).is_err());
        assert_eq!(bag.counts()["/robot_0/action"], 3);
        bag.finish().expect("finish");
        let (messages, truncated) = read_messages(buf.get_ref()).expect("read");
        assert!(!truncated);
        assert_eq!(messages.len(), 3);
        assert_eq!(messages[2].schema_name, "gmah_msgs/msg/Action");
        let last: gmah_msgs::Action =
            crate::topic::registry::decode(&messages[2].data).expect("decodes");
        assert_eq!(last.step, 2);
        assert_eq!(messages[2].log_time_ns, 12);
    }
}
