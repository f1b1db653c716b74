//! Which ROS node owns which DDS endpoint: ROS 2 participants publish `ros_discovery_info`
//! (`rmw_dds_common/msg/ParticipantEntitiesInfo`, transient-local) listing their nodes and the
//! GIDs of each node's readers and writers. `ros2 topic info -v` names nodes from it; so do we.
//! Peers that are not ROS 2 (a plain Cyclone DDS application) publish nothing and stay unnamed.

use std::collections::HashMap;

use ros2_client::dds::rustdds::{DomainParticipant, Subscriber, GUID};
use serde::Deserialize;

use super::raw::{raw_reader, reader_qos, RawReader};

const TOPIC: &str = "ros_discovery_info";
const TYPE: &str = "rmw_dds_common::msg::dds_::ParticipantEntitiesInfo_";

/// `rmw_dds_common/msg/Gid` since Iron: `char[16] data` (the DDS GUID).
#[derive(Debug, Deserialize)]
struct Gid {
    data: [u8; 16],
}

#[derive(Debug, Deserialize)]
struct NodeEntitiesInfo {
    node_namespace: String,
    node_name: String,
    reader_gid_seq: Vec<Gid>,
    writer_gid_seq: Vec<Gid>,
}

#[derive(Debug, Deserialize)]
struct ParticipantEntitiesInfo {
    gid: Gid,
    node_entities_info_seq: Vec<NodeEntitiesInfo>,
}

/// A node's namespace and name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeName {
    pub namespace: String,
    pub name: String,
}

/// Listens to `ros_discovery_info`.
pub struct NodeDirectory {
    reader: RawReader,
    /// Latest info per participant GID.
    participants: HashMap<[u8; 16], ParticipantEntitiesInfo>,
}

impl NodeDirectory {
    pub fn new(participant: &DomainParticipant, subscriber: &Subscriber) -> anyhow::Result<Self> {
        Ok(NodeDirectory {
            reader: raw_reader(
                participant,
                subscriber,
                TOPIC,
                TYPE,
                &reader_qos(true, true),
            )?,
            participants: HashMap::new(),
        })
    }

    /// Takes every update received so far (undecodable ones are skipped: an older ROS 2 with
    /// 24-byte GIDs, say).
    pub fn update(&mut self) {
        while let Ok(Some(change)) = self.reader.try_take_one() {
            match super::registry::decode_as::<ParticipantEntitiesInfo>(&change.sample.bytes) {
                Ok(info) => {
                    log::debug!(
                        "ros_discovery_info: {} nodes of participant {:02x?}",
                        info.node_entities_info_seq.len(),
                        &info.gid.data[..4]
                    );
                    self.participants.insert(info.gid.data, info);
                }
                Err(e) => log::debug!("ignoring a ros_discovery_info sample: {e}"),
            }
        }
    }

    /// The node owning endpoint `guid`, if its participant said.
    pub fn owner(&self, guid: GUID) -> Option<NodeName> {
        let bytes = guid.to_bytes();
        self.participants
            .values()
            .flat_map(|p| &p.node_entities_info_seq)
            .find(|n| {
                n.reader_gid_seq
                    .iter()
                    .chain(&n.writer_gid_seq)
                    .any(|g| g.data == bytes)
            })
            .map(|n| NodeName {
                namespace: n.node_namespace.clone(),
                name: n.node_name.clone(),
            })
    }
}
