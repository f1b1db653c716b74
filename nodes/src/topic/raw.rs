//! Type-agnostic DDS readers: samples arrive as their serialized bytes (encapsulation header +
//! CDR body, exactly what the writer sent), so one reader serves `echo`, `hz` and the MCAP
//! recorder without decoding on the hot path. Also the reader QoS a tool picks for a topic,
//! adapted to the writers it discovered the way `ros2 topic echo` and `ros2 bag record` do.

use std::convert::Infallible;

use ros2_client::dds::rustdds::no_key::{
    Decode, DefaultDecoder, DeserializedCacheChange, DeserializerAdapter, SimpleDataReader,
};
use ros2_client::dds::rustdds::policy::{Durability, History, Reliability};
use ros2_client::dds::rustdds::{
    DomainParticipant, QosPolicies, QosPolicyBuilder, RepresentationIdentifier, Subscriber,
    TopicKind,
};

/// A sample as received: encapsulation header + CDR body.
#[derive(Debug, Clone)]
pub struct RawSample {
    pub bytes: Vec<u8>,
}

/// Keeps the bytes as they are (re-adding the 4-byte encapsulation header RustDDS strips).
pub struct RawAdapter;

/// The decoder of [`RawAdapter`]: a copy.
#[derive(Clone, Copy)]
pub struct RawDecoder;

const ENCODINGS: [RepresentationIdentifier; 2] = [
    RepresentationIdentifier::CDR_LE,
    RepresentationIdentifier::CDR_BE,
];

impl DeserializerAdapter<RawSample> for RawAdapter {
    type Error = Infallible;
    type Decoded = RawSample;

    fn supported_encodings() -> &'static [RepresentationIdentifier] {
        &ENCODINGS
    }

    fn transform_decoded(decoded: RawSample) -> RawSample {
        decoded
    }
}

impl<'de> Decode<'de, RawSample> for RawDecoder {
    type Error = Infallible;

    fn decode_bytes(
        self,
        input: &'de [u8],
        encoding: RepresentationIdentifier,
    ) -> Result<RawSample, Infallible> {
        let rep = encoding.to_bytes();
        let mut bytes = Vec::with_capacity(input.len() + 4);
        bytes.extend_from_slice(&[rep[0], rep[1], 0, 0]);
        bytes.extend_from_slice(input);
        Ok(RawSample { bytes })
    }
}

impl DefaultDecoder<RawSample> for RawAdapter {
    type Decoder = RawDecoder;
    const DECODER: RawDecoder = RawDecoder;
}

/// A raw reader on one topic.
pub type RawReader = SimpleDataReader<RawSample, RawAdapter>;

/// A received raw sample with its DDS metadata.
pub type RawChange = DeserializedCacheChange<RawSample>;

/// Creates a raw reader on the DDS topic `dds_name` of type `dds_type` with reader QoS `qos`.
pub fn raw_reader(
    participant: &DomainParticipant,
    subscriber: &Subscriber,
    dds_name: &str,
    dds_type: &str,
    qos: &QosPolicies,
) -> anyhow::Result<RawReader> {
    let topic = participant
        .create_topic(
            dds_name.to_string(),
            dds_type.to_string(),
            qos,
            TopicKind::NoKey,
        )
        .map_err(|e| anyhow::anyhow!("creating topic {dds_name} ({dds_type}): {e:?}"))?;
    subscriber
        .create_simple_datareader_no_key::<RawSample, RawAdapter>(&topic, Some(qos.clone()))
        .map_err(|e| anyhow::anyhow!("creating a reader on {dds_name}: {e:?}"))
}

/// Reader history depth of tools: deep enough that a burst (an episode boundary, a slow
/// terminal) is not dropped before the tool takes it.
pub const TOOL_DEPTH: i32 = 256;

/// The reader QoS for a topic offered by writers with `offered` QoS: reliable only if every
/// writer is reliable (a reliable reader does not match a best-effort writer), transient-local
/// only if every writer is, keep-last [`TOOL_DEPTH`]. With no writer known yet: reliable,
/// volatile, which matches every reliable writer.
pub fn adapted_qos(offered: &[QosPolicies]) -> QosPolicies {
    adapted_qos_with_depth(offered, TOOL_DEPTH)
}

/// [`adapted_qos`] with keep-last `depth`.
pub fn adapted_qos_with_depth(offered: &[QosPolicies], depth: i32) -> QosPolicies {
    let reliable = offered
        .iter()
        .all(|q| !matches!(q.reliability(), Some(Reliability::BestEffort)));
    let transient = !offered.is_empty()
        && offered.iter().all(|q| {
            matches!(
                q.durability(),
                Some(Durability::TransientLocal | Durability::Transient | Durability::Persistent)
            )
        });
    reader_qos_with_depth(reliable, transient, depth)
}

/// A tool reader's QoS (keep-last [`TOOL_DEPTH`]).
pub fn reader_qos(reliable: bool, transient_local: bool) -> QosPolicies {
    reader_qos_with_depth(reliable, transient_local, TOOL_DEPTH)
}

/// A tool reader's QoS with keep-last `depth`.
pub fn reader_qos_with_depth(reliable: bool, transient_local: bool, depth: i32) -> QosPolicies {
    let reliability = if reliable {
        Reliability::Reliable {
            max_blocking_time: ros2_client::dds::rustdds::Duration::from_frac_seconds(0.1),
        }
    } else {
        Reliability::BestEffort
    };
    let durability = if transient_local {
        Durability::TransientLocal
    } else {
        Durability::Volatile
    };
    QosPolicyBuilder::new()
        .reliability(reliability)
        .durability(durability)
        .history(History::KeepLast { depth })
        .build()
}

/// Nanoseconds since the Unix epoch of a DDS timestamp.
pub fn timestamp_ns(t: ros2_client::dds::rustdds::Timestamp) -> u64 {
    let ticks = t.to_ticks();
    let seconds = ticks >> 32;
    let fraction = ticks & 0xFFFF_FFFF;
    seconds * 1_000_000_000 + ((fraction * 1_000_000_000) >> 32)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ros2_client::dds::rustdds::policy::Reliability;

    fn writer(reliable: bool, transient: bool) -> QosPolicies {
        reader_qos(reliable, transient)
    }

    #[test]
    fn qos_adapts_to_the_writers() {
        let q = adapted_qos(&[]);
        assert!(matches!(
            q.reliability(),
            Some(Reliability::Reliable { .. })
        ));
        assert_eq!(q.durability(), Some(Durability::Volatile));
        let q = adapted_qos(&[writer(true, true), writer(false, true)]);
        assert_eq!(q.reliability(), Some(Reliability::BestEffort));
        assert_eq!(q.durability(), Some(Durability::TransientLocal));
        let q = adapted_qos(&[writer(true, true), writer(true, false)]);
        assert!(matches!(
            q.reliability(),
            Some(Reliability::Reliable { .. })
        ));
        assert_eq!(q.durability(), Some(Durability::Volatile));
    }

    #[test]
    fn raw_decoder_restores_the_header() {
        let s = RawDecoder
            .decode_bytes(&[1, 2, 3], RepresentationIdentifier::CDR_LE)
            .expect("infallible");
        assert_eq!(s.bytes, vec![0, 1, 0, 0, 1, 2, 3]);
    }

    #[test]
    fn timestamps_to_nanoseconds() {
        let t = ros2_client::dds::rustdds::Timestamp::from_ticks((5u64 << 32) | (1u64 << 31));
        assert_eq!(timestamp_ns(t), 5_500_000_000);
    }
}
