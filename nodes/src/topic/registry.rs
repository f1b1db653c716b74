//! Every `gmah_msgs` type by name, for tools that only learn a topic's type at run time: ROS 2 and
//! DDS type names, the `.msg` text, and decoding a CDR sample (with its 4-byte encapsulation
//! header, as DDS carries it and MCAP stores it) into YAML like `ros2 topic echo` prints, or JSON.

use gmah_msgs::{
    Action, EpisodeStats, GridState, JointGoalValue, Observation, RosMessage, SubgoalCommand,
    SubgoalStatus,
};
use ros2_client::dds::rustdds::serialization::deserialize_from_cdr_with_rep_id;
use ros2_client::dds::rustdds::RepresentationIdentifier;

/// One message type of the package, with its decoders.
pub struct MessageKind {
    /// Interface name, e.g. `GridState`.
    pub name: &'static str,
    /// The `.msg` text.
    pub definition: &'static str,
    to_yaml: fn(&[u8]) -> Result<String, DecodeError>,
    to_json: fn(&[u8]) -> Result<String, DecodeError>,
}

impl MessageKind {
    /// `gmah_msgs/msg/<Name>`.
    pub fn ros_type_name(&self) -> String {
        format!("{}/msg/{}", gmah_msgs::PACKAGE, self.name)
    }

    /// `gmah_msgs::msg::dds_::<Name>_`.
    pub fn dds_type_name(&self) -> String {
        format!("{}::msg::dds_::{}_", gmah_msgs::PACKAGE, self.name)
    }

    /// The sample (encapsulation header + CDR body) as YAML, fields in `.msg` order.
    pub fn to_yaml(&self, sample: &[u8]) -> Result<String, DecodeError> {
        (self.to_yaml)(sample)
    }

    /// The sample as one line of JSON, fields in `.msg` order.
    pub fn to_json(&self, sample: &[u8]) -> Result<String, DecodeError> {
        (self.to_json)(sample)
    }
}

/// Why a sample could not be decoded.
#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    #[error("sample of {len} bytes is shorter than the 4-byte encapsulation header")]
    NoHeader { len: usize },
    #[error("unsupported encapsulation {0:02x?} (only plain CDR, big or little endian)")]
    Encapsulation([u8; 2]),
    #[error("CDR body does not decode as {ty}: {reason}")]
    Body { ty: &'static str, reason: String },
    #[error("cannot print the decoded {ty}: {reason}")]
    Print { ty: &'static str, reason: String },
}

/// Decodes a sample (encapsulation header + CDR body) as `M`.
pub fn decode<M: RosMessage>(sample: &[u8]) -> Result<M, DecodeError> {
    decode_as::<M>(sample).map_err(|e| match e {
        DecodeError::Body { reason, .. } => DecodeError::Body {
            ty: M::NAME,
            reason,
        },
        other => other,
    })
}

/// Decodes a sample as any serde type laid out like its CDR body.
pub fn decode_as<T: serde::de::DeserializeOwned>(sample: &[u8]) -> Result<T, DecodeError> {
    if sample.len() < 4 {
        return Err(DecodeError::NoHeader { len: sample.len() });
    }
    let rep = [sample[0], sample[1]];
    let encoding = if rep == RepresentationIdentifier::CDR_LE.to_bytes() {
        RepresentationIdentifier::CDR_LE
    } else if rep == RepresentationIdentifier::CDR_BE.to_bytes() {
        RepresentationIdentifier::CDR_BE
    } else {
        return Err(DecodeError::Encapsulation(rep));
    };
    deserialize_from_cdr_with_rep_id::<T>(&sample[4..], encoding)
        .map(|(msg, _)| msg)
        .map_err(|e| DecodeError::Body {
            ty: std::any::type_name::<T>(),
            reason: e.to_string(),
        })
}

/// Encodes `msg` as a little-endian CDR sample with its encapsulation header (what a ROS 2
/// publisher sends and rosbag2 stores).
pub fn encode<M: RosMessage>(msg: &M) -> Vec<u8> {
    let mut bytes = Vec::new();
    gmah_nodes::tap::encode_into(msg, &mut bytes);
    bytes
}

fn yaml<M: RosMessage>(sample: &[u8]) -> Result<String, DecodeError> {
    let msg = decode::<M>(sample)?;
    serde_yaml::to_string(&msg).map_err(|e| DecodeError::Print {
        ty: M::NAME,
        reason: e.to_string(),
    })
}

fn json<M: RosMessage>(sample: &[u8]) -> Result<String, DecodeError> {
    let msg = decode::<M>(sample)?;
    serde_json::to_string(&msg).map_err(|e| DecodeError::Print {
        ty: M::NAME,
        reason: e.to_string(),
    })
}

macro_rules! kind {
    ($ty:ty) => {
        MessageKind {
            name: <$ty as RosMessage>::NAME,
            definition: <$ty as RosMessage>::DEFINITION,
            to_yaml: yaml::<$ty>,
            to_json: json::<$ty>,
        }
    };
}

/// Every message type of `gmah_msgs`.
pub static KINDS: [MessageKind; 7] = [
    kind!(GridState),
    kind!(Observation),
    kind!(Action),
    kind!(SubgoalStatus),
    kind!(SubgoalCommand),
    kind!(EpisodeStats),
    kind!(JointGoalValue),
];

/// The kind for a type name in DDS form (`gmah_msgs::msg::dds_::GridState_`) or ROS form
/// (`gmah_msgs/msg/GridState`).
pub fn lookup(type_name: &str) -> Option<&'static MessageKind> {
    let ros = ros_type_name(type_name);
    KINDS.iter().find(|k| k.ros_type_name() == ros)
}

/// A DDS type name in ROS form: `gmah_msgs::msg::dds_::GridState_` -> `gmah_msgs/msg/GridState`.
/// Names not following the ROS 2 DDS convention are returned unchanged.
pub fn ros_type_name(dds: &str) -> String {
    let parts: Vec<&str> = dds.split("::").collect();
    match parts.as_slice() {
        [package, kind, "dds_", name] if name.ends_with('_') => {
            format!("{package}/{kind}/{}", &name[..name.len() - 1])
        }
        _ => dds.to_string(),
    }
}

/// A DDS topic name in ROS form: `rt/sim/state` -> `/sim/state`; `None` for DDS topics that are
/// not ROS topics (no `rt/` prefix: discovery info, services' `rq/`/`rr/`), as `ros2 topic` hides
/// them.
pub fn ros_topic_name(dds: &str) -> Option<String> {
    dds.strip_prefix("rt/").map(|rest| format!("/{rest}"))
}

/// A ROS topic name in DDS form: `/sim/state` -> `rt/sim/state`.
pub fn dds_topic_name(ros: &str) -> String {
    format!("rt/{}", ros.trim_start_matches('/'))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_convert_both_ways() {
        assert_eq!(
            ros_type_name("gmah_msgs::msg::dds_::GridState_"),
            "gmah_msgs/msg/GridState"
        );
        assert_eq!(ros_type_name("weird"), "weird");
        assert_eq!(
            ros_topic_name("rt/robot_0/action").as_deref(),
            Some("/robot_0/action")
        );
        assert_eq!(ros_topic_name("ros_discovery_info"), None);
        assert_eq!(dds_topic_name("/sim/state"), "rt/sim/state");
        assert_eq!(
            lookup("gmah_msgs/msg/Action").map(|k| k.name),
            Some("Action")
        );
        assert_eq!(
            lookup("gmah_msgs::msg::dds_::EpisodeStats_").map(|k| k.name),
            Some("EpisodeStats")
        );
        assert!(lookup("std_msgs/msg/String").is_none());
        for kind in &KINDS {
            assert_eq!(
                lookup(&kind.dds_type_name()).map(|k| k.name),
                Some(kind.name)
            );
        }
    }

    #[test]
    fn decodes_samples_in_field_order() {
        let cmd = SubgoalCommand {
            episode: 3,
            step: 17,
            agent_id: 1,
            subgoal: 2,
            reason: 4,
        };
        let bytes = encode(&cmd);
        assert_eq!(decode::<SubgoalCommand>(&bytes).expect("decodes"), cmd);
        let kind = lookup("gmah_msgs/msg/SubgoalCommand").expect("known");
        assert_eq!(
            kind.to_json(&bytes).expect("json"),
            r#"{"episode":3,"step":17,"agent_id":1,"subgoal":2,"reason":4}"#
        );
        assert_eq!(
            kind.to_yaml(&bytes).expect("yaml"),
            "episode: 3\nstep: 17\nagent_id: 1\nsubgoal: 2\nreason: 4\n"
        );
    }

    #[test]
    fn bad_samples_are_errors() {
        assert!(matches!(
            decode::<Action>(&[0, 1]),
            Err(DecodeError::NoHeader { len: 2 })
        ));
        assert!(matches!(
            decode::<Action>(&[0, 0x11, 0, 0, 1, 2, 3, 4]),
            Err(DecodeError::Encapsulation(_))
        ));
        // An Action needs 10 bytes of body; 4 is a truncated sample.
        assert!(matches!(
            decode::<Action>(&[0, 1, 0, 0, 1, 0, 0, 0]),
            Err(DecodeError::Body { .. })
        ));
    }
}
