//! The recorder: subscribes to every topic of the graph (the SPEC 4.2 table for `robots` robots,
//! subscribed before the graph starts so nothing is missed, plus any other `gmah_msgs` topic
//! discovery reveals later, like `ros2 bag record -a`) with raw readers, and writes each sample
//! as it came off the wire into an MCAP file. Stops on SIGINT/SIGTERM, after `duration`, or
//! once `episodes` `/sim/episode_stats` samples are in (then lingers a little for the last
//! samples of other topics), and always finishes the file so readers see a complete summary.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;
use std::time::{Duration, SystemTime};

use anyhow::Context as _;
use futures::StreamExt as _;
use gmah_nodes::node::Shutdown;
use gmah_nodes::transport::{lockstep_qos, stats_qos, tools_qos, topics};
use ros2_client::dds::rustdds::QosPolicies;
use tokio::sync::mpsc;

use super::bag::BagWriter;
use crate::topic::discovery::snapshot;
use crate::topic::raw::{adapted_qos, timestamp_ns};
use crate::topic::registry::{lookup, MessageKind};
use crate::topic::Tool;

/// What to record and when to stop.
#[derive(Debug, Clone)]
pub struct RecordConfig {
    pub output: PathBuf,
    /// Robots of the graph whose topics are subscribed up front.
    pub robots: usize,
    pub robot_prefix: String,
    /// Stop after this many `/sim/episode_stats` samples.
    pub episodes: Option<u32>,
    /// Stop after this long.
    pub duration: Option<Duration>,
    /// After the last episode, keep recording this long.
    pub linger: Duration,
}

/// What was recorded.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RecordSummary {
    pub output: String,
    pub messages: BTreeMap<String, u32>,
    pub episodes: u32,
    pub undecodable_types: Vec<String>,
}

struct Sample {
    topic: String,
    log_time_ns: u64,
    publish_time_ns: u64,
    bytes: Vec<u8>,
}

/// The reader QoS of a graph topic, from the QoS its publisher uses (transport.rs): a reliable
/// reader on reliable topics, best effort on `/coordinator/q_tot`, transient-local on
/// `/sim/episode_stats`.
fn graph_reader_qos(topic: &str) -> QosPolicies {
    let offered: QosPolicies = (&graph_profile(topic)).into();
    adapted_qos(&[offered])
}

/// The QoS the graph's publisher of `topic` uses.
fn graph_profile(topic: &str) -> ros2_client::QosProfile {
    match topic {
        topics::EPISODE_STATS => stats_qos(),
        topics::Q_TOT => tools_qos(),
        _ => lockstep_qos(),
    }
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Records until a stop condition; returns what was written.
pub async fn record(cfg: RecordConfig) -> anyhow::Result<RecordSummary> {
    let mut shutdown = Shutdown::register()?;
    let tool = Tool::join()?;
    let file =
        File::create(&cfg.output).with_context(|| format!("creating {}", cfg.output.display()))?;
    let mut bag = BagWriter::new(BufWriter::new(file))?;
    let (tx, mut rx) = mpsc::unbounded_channel::<Sample>();
    let mut subscribed: BTreeMap<String, &'static MessageKind> = BTreeMap::new();
    let mut readers = Vec::new();
    let mut subscribe = |topic: &str,
                         kind: &'static MessageKind,
                         qos: QosPolicies,
                         subscribed: &mut BTreeMap<String, &'static MessageKind>|
     -> anyhow::Result<()> {
        let reader = tool.reader(topic, kind, &qos)?;
        let tx = tx.clone();
        let name = topic.to_string();
        readers.push(tokio::spawn(async move {
            let stream = reader.as_async_stream();
            futures::pin_mut!(stream);
            while let Some(change) = stream.next().await {
                match change {
                    Ok(c) => {
                        let sample = Sample {
                            topic: name.clone(),
                            log_time_ns: now_ns(),
                            publish_time_ns: c
                                .write_options
                                .source_timestamp()
                                .map_or(0, timestamp_ns),
                            bytes: c.sample.bytes,
                        };
                        if tx.send(sample).is_err() {
                            break;
                        }
                    }
                    Err(e) => log::warn!("reading {name}: {e:?}"),
                }
            }
        }));
        subscribed.insert(topic.to_string(), kind);
        log::debug!("recording {topic} ({})", kind.ros_type_name());
        Ok(())
    };
    for (topic, ty) in topics::all(&cfg.robot_prefix, cfg.robots) {
        let kind = lookup(&format!("gmah_msgs/msg/{ty}"))
            .with_context(|| format!("the topic table names an unknown type {ty}"))?;
        subscribe(&topic, kind, graph_reader_qos(&topic), &mut subscribed)?;
    }
    log::info!(
        "recording {} topics on ROS_DOMAIN_ID {} into {}",
        subscribed.len(),
        tool.domain,
        cfg.output.display()
    );

    let started = tokio::time::Instant::now();
    let mut discover = tokio::time::interval(Duration::from_millis(200));
    let mut undecodable: BTreeSet<String> = BTreeSet::new();
    let mut episodes = 0u32;
    let mut stop_at: Option<tokio::time::Instant> = cfg.duration.map(|d| started + d);
    loop {
        let stop = async {
            match stop_at {
                Some(t) => tokio::time::sleep_until(t).await,
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            signal = shutdown.recv() => {
                log::info!("{signal}: finishing {}", cfg.output.display());
                break;
            }
            _ = stop => break,
            _ = discover.tick() => {
                for (name, info) in snapshot(&tool.participant) {
                    if subscribed.contains_key(&name) || info.publishers.is_empty() {
                        continue;
                    }
                    let ty = info.dds_types.first().cloned().unwrap_or_default();
                    match lookup(&ty) {
                        Some(kind) => {
                            let offered: Vec<QosPolicies> =
                                info.publishers.iter().map(|p| p.qos.clone()).collect();
                            subscribe(&name, kind, adapted_qos(&offered), &mut subscribed)?;
                        }
                        None => {
                            if undecodable.insert(format!("{name} [{}]", info.ros_types().join(", "))) {
                                log::info!("not recording {name}: {} is not a gmah_msgs type", info.ros_types().join(", "));
                            }
                        }
                    }
                }
            }
            sample = rx.recv() => {
                let Some(sample) = sample else { break };
                store(&mut bag, &tool, &subscribed, &sample)?;
                if sample.topic == topics::EPISODE_STATS {
                    episodes += 1;
                    if cfg.episodes.is_some_and(|n| episodes >= n) && stop_at.is_none_or(|t| t > tokio::time::Instant::now() + cfg.linger) {
                        stop_at = Some(tokio::time::Instant::now() + cfg.linger);
                    }
                }
            }
        }
    }
    for reader in readers {
        reader.abort();
    }
    // Samples already received are written too.
    while let Ok(sample) = rx.try_recv() {
        store(&mut bag, &tool, &subscribed, &sample)?;
    }
    let messages = bag.counts();
    bag.finish()?;
    drop(tool);
    Ok(RecordSummary {
        output: cfg.output.display().to_string(),
        messages,
        episodes,
        undecodable_types: undecodable.into_iter().collect(),
    })
}

/// Writes one sample, adding its topic's channel first if this is the topic's first sample
/// (the publishers are matched by then, so their offered QoS is known).
fn store<W: std::io::Write + std::io::Seek>(
    bag: &mut BagWriter<W>,
    tool: &Tool,
    subscribed: &BTreeMap<String, &'static MessageKind>,
    sample: &Sample,
) -> anyhow::Result<()> {
    if !bag.has_channel(&sample.topic) {
        let kind = subscribed
            .get(&sample.topic)
            .with_context(|| format!("a sample on {} which is not subscribed", sample.topic))?;
        let mut offered: Vec<QosPolicies> = snapshot(&tool.participant)
            .get(&sample.topic)
            .map(|t| t.publishers.iter().map(|p| p.qos.clone()).collect())
            .unwrap_or_default();
        if offered.is_empty() {
            offered.push((&graph_profile(&sample.topic)).into());
        }
        bag.add_channel(&sample.topic, kind, &offered)?;
    }
    bag.write(
        &sample.topic,
        sample.log_time_ns,
        sample.publish_time_ns,
        &sample.bytes,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use ros2_client::dds::rustdds::policy::{Durability, Reliability};

    #[test]
    fn reader_qos_follows_the_topic_table() {
        let q = graph_reader_qos(topics::Q_TOT);
        assert_eq!(q.reliability(), Some(Reliability::BestEffort));
        let q = graph_reader_qos(topics::EPISODE_STATS);
        assert_eq!(q.durability(), Some(Durability::TransientLocal));
        let q = graph_reader_qos("/robot_0/action");
        assert!(matches!(
            q.reliability(),
            Some(Reliability::Reliable { .. })
        ));
        assert_eq!(q.durability(), Some(Durability::Volatile));
    }
}
