//! The recorder: subscribes to every topic of the graph (the SPEC 4.2 table for `robots` robots
//! and the sim's standard visualization topics, subscribed before the graph starts so nothing is
//! missed, plus any other `gmah_msgs` topic discovery reveals later, like `ros2 bag record -a`)
//! with raw readers, and writes each sample
//! as it came off the wire into an MCAP file. Stops on SIGINT/SIGTERM, after `duration`, or
//! once `episodes` `/sim/episode_stats` samples are in (then lingers a little for the last
//! samples of other topics), and always finishes the file so readers see a complete summary.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context as _;
use gmah_nodes::node::Shutdown;
use gmah_nodes::transport::{lockstep_qos, stats_qos, tools_qos, topics};
use ros2_client::dds::rustdds::QosPolicies;

use super::bag::{schema_text, BagWriter};
use crate::topic::discovery::snapshot;
use crate::topic::raw::{
    raw_reader, reader_qos, reader_qos_with_depth, timestamp_ns, RawChange, RawReader,
};
use crate::topic::registry::{dds_topic_name, lookup, MessageKind};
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
    /// Per topic, samples its writers sent that the recorder never got (sequence gaps).
    pub lost: BTreeMap<String, u64>,
    pub undecodable_types: Vec<String>,
}

/// One subscribed topic.
struct Recorded {
    topic: String,
    /// `pkg/msg/Type` and its `ros2msg` schema, for the topic's channel.
    ros_type: String,
    schema: String,
    reader: RawReader,
    /// Last sequence number seen from each writer, to count samples that never arrived.
    last_seq: std::cell::RefCell<BTreeMap<ros2_client::dds::rustdds::GUID, i64>>,
    lost: std::cell::Cell<u64>,
}

impl Recorded {
    /// Notes `change`'s sequence number; a jump from the writer's previous one is a loss.
    fn track(&self, change: &RawChange) {
        let seq = i64::from(change.sequence_number);
        let mut last = self.last_seq.borrow_mut();
        if let Some(prev) = last.insert(change.writer_guid, seq) {
            if seq > prev + 1 {
                self.lost.set(self.lost.get() + (seq - prev - 1) as u64);
            }
        }
    }
}

/// The recorder's reader QoS: best effort (volatile, keep-last [`RECORD_DEPTH`]) on every
/// topic. A reliable reader would make each writer of the lockstep track the recorder's
/// acknowledgements and answer its repair requests on the critical path: measured with
/// scripts/bench_record.py, reliable readers slowed the graph about twice as much as best-effort
/// ones (and a lagging reliable reader still loses samples once they leave the writer's 64-deep
/// history). On loopback a best-effort sample is lost only if the recorder cannot keep up; the
/// recorder counts such losses from the writers' sequence numbers and reports them.
fn recorder_qos() -> QosPolicies {
    reader_qos_with_depth(false, false, RECORD_DEPTH)
}

/// The sim's standard visualization topics and their types.
const VIZ_TOPICS: [(&str, &str); 3] = [
    (topics::MAP, gmah_nodes::viz::OCCUPANCY_GRID),
    (topics::MARKERS, gmah_nodes::viz::MARKER_ARRAY),
    (topics::ROBOT_POSES, gmah_nodes::viz::POSE_ARRAY),
];

/// The recorder's reader QoS on a visualization topic: best effort as on every topic, except
/// the map, which the sim publishes once per episode (transient-local): reliable and
/// transient-local there, so a recorder started mid-episode still gets the current map, at no
/// cost to the lockstep.
fn viz_recorder_qos(topic: &str) -> QosPolicies {
    if topic == topics::MAP {
        reader_qos(true, true)
    } else {
        recorder_qos()
    }
}

/// Reader history of the recorder: a recorder that falls behind for a while (it runs at a
/// lower priority than the graph, see `--nice`) catches up from its readers' history instead
/// of losing samples; ~4000 steps of one topic.
const RECORD_DEPTH: i32 = 4096;

/// The QoS the graph's publisher of `topic` uses.
pub fn graph_profile(topic: &str) -> ros2_client::QosProfile {
    match topic {
        topics::EPISODE_STATS => stats_qos(),
        topics::Q_TOT => tools_qos(),
        topics::MAP | topics::MARKERS | topics::ROBOT_POSES => gmah_nodes::transport::viz_qos(),
        _ => lockstep_qos(),
    }
}

/// How often the readers are drained. Polling all readers on a tick instead of waking a task
/// per sample keeps the recorder's CPU use (which competes with the lockstep on 2 cores) low;
/// log times come from the DDS receive timestamps, so they stay exact. At the graph's ~1500
/// steps/s a 5 ms tick finds ~8 samples per topic, far below the readers' history depth.
const POLL: Duration = Duration::from_millis(5);

/// Records until a stop condition; returns what was written.
pub async fn record(cfg: RecordConfig) -> anyhow::Result<RecordSummary> {
    let mut shutdown = Shutdown::register()?;
    let tool = Tool::join()?;
    let file =
        File::create(&cfg.output).with_context(|| format!("creating {}", cfg.output.display()))?;
    let mut bag = BagWriter::new(BufWriter::with_capacity(1 << 20, file))?;
    let mut recorded: Vec<Recorded> = Vec::new();
    let subscribe_as = |topic: &str, ros_type: &str, schema: String, qos: QosPolicies| {
        let dds_type = gmah_nodes::ros_types::dds_type_name(ros_type);
        let reader = raw_reader(
            &tool.participant,
            &tool.subscriber,
            &dds_topic_name(topic),
            &dds_type,
            &qos,
        )?;
        log::debug!("recording {topic} ({ros_type})");
        anyhow::Ok(Recorded {
            topic: topic.to_string(),
            ros_type: ros_type.to_string(),
            schema,
            reader,
            last_seq: Default::default(),
            lost: Default::default(),
        })
    };
    let subscribe = |topic: &str, kind: &'static MessageKind, qos: QosPolicies| {
        subscribe_as(topic, &kind.ros_type_name(), schema_text(kind), qos)
    };
    for (topic, ty) in topics::all(&cfg.robot_prefix, cfg.robots) {
        let kind = lookup(&format!("gmah_msgs/msg/{ty}"))
            .with_context(|| format!("the topic table names an unknown type {ty}"))?;
        recorded.push(subscribe(&topic, kind, recorder_qos())?);
    }
    // The standard visualization topics (as `gmah-launch --record` has them), with the schemas
    // of gmah_nodes::ros_types.
    for (topic, ros_type) in VIZ_TOPICS {
        let schema = gmah_nodes::ros_types::ros2msg_schema(ros_type)
            .with_context(|| format!("no definition of {ros_type}"))?;
        recorded.push(subscribe_as(
            topic,
            ros_type,
            schema,
            viz_recorder_qos(topic),
        )?);
    }
    log::info!(
        "recording {} topics on ROS_DOMAIN_ID {} into {}",
        recorded.len(),
        tool.domain,
        cfg.output.display()
    );

    let started = tokio::time::Instant::now();
    let mut poll = tokio::time::interval(POLL);
    poll.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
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
                    if recorded.iter().any(|r| r.topic == name) || info.publishers.is_empty() {
                        continue;
                    }
                    let ty = info.dds_types.first().cloned().unwrap_or_default();
                    match lookup(&ty) {
                        Some(kind) => recorded.push(subscribe(&name, kind, recorder_qos())?),
                        None => {
                            if undecodable.insert(format!("{name} [{}]", info.ros_types().join(", "))) {
                                log::info!("not recording {name}: {} is not a gmah_msgs type", info.ros_types().join(", "));
                            }
                        }
                    }
                }
            }
            _ = poll.tick() => {
                let stats = drain(&mut bag, &tool, &recorded)?;
                if stats > 0 {
                    episodes += stats;
                    if cfg.episodes.is_some_and(|n| episodes >= n) {
                        let linger = tokio::time::Instant::now() + cfg.linger;
                        if stop_at.is_none_or(|t| t > linger) {
                            stop_at = Some(linger);
                        }
                    }
                }
            }
        }
    }
    // Samples already received are written too.
    episodes += drain(&mut bag, &tool, &recorded)?;
    let messages = bag.counts();
    bag.finish()?;
    let lost: BTreeMap<String, u64> = recorded
        .iter()
        .filter(|r| r.lost.get() > 0)
        .map(|r| (r.topic.clone(), r.lost.get()))
        .collect();
    if !lost.is_empty() {
        log::warn!("samples published but not recorded (the recorder fell behind): {lost:?}");
    }
    drop(recorded);
    drop(tool);
    Ok(RecordSummary {
        output: cfg.output.display().to_string(),
        messages,
        episodes,
        lost,
        undecodable_types: undecodable.into_iter().collect(),
    })
}

/// Takes every sample the readers hold and writes it; returns how many were episode stats.
fn drain<W: std::io::Write + std::io::Seek>(
    bag: &mut BagWriter<W>,
    tool: &Tool,
    recorded: &[Recorded],
) -> anyhow::Result<u32> {
    let mut stats = 0;
    for r in recorded {
        r.reader.drain_read_notifications();
        loop {
            match r.reader.try_take_one() {
                Ok(Some(change)) => {
                    r.track(&change);
                    store(bag, tool, r, &change)?;
                    stats += u32::from(r.topic == topics::EPISODE_STATS);
                }
                Ok(None) => break,
                Err(e) => {
                    log::warn!("reading {}: {e:?}", r.topic);
                    break;
                }
            }
        }
    }
    Ok(stats)
}

/// Writes one sample, adding its topic's channel first if this is the topic's first sample
/// (the publishers are matched by then, so their offered QoS is known).
fn store<W: std::io::Write + std::io::Seek>(
    bag: &mut BagWriter<W>,
    tool: &Tool,
    r: &Recorded,
    change: &RawChange,
) -> anyhow::Result<()> {
    if !bag.has_channel(&r.topic) {
        let mut offered: Vec<QosPolicies> = snapshot(&tool.participant)
            .get(&r.topic)
            .map(|t| t.publishers.iter().map(|p| p.qos.clone()).collect())
            .unwrap_or_default();
        if offered.is_empty() {
            offered.push((&graph_profile(&r.topic)).into());
        }
        bag.add_channel_with_schema(&r.topic, &r.ros_type, &r.schema, &offered)?;
    }
    bag.write(
        &r.topic,
        timestamp_ns(change.receive_instant),
        change
            .write_options
            .source_timestamp()
            .map_or(0, timestamp_ns),
        &change.sample.bytes,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use ros2_client::dds::rustdds::policy::{Durability, Reliability};

    #[test]
    fn recorder_reads_best_effort_and_deep() {
        let q = recorder_qos();
        assert_eq!(q.reliability(), Some(Reliability::BestEffort));
        assert_eq!(q.durability(), Some(Durability::Volatile));
        assert_eq!(
            q.history(),
            Some(ros2_client::dds::rustdds::policy::History::KeepLast {
                depth: RECORD_DEPTH
            })
        );
        // The graph's topics all have a publisher QoS the recorder can match.
        for topic in [topics::STATE, topics::EPISODE_STATS, topics::Q_TOT] {
            let offered: QosPolicies = (&graph_profile(topic)).into();
            assert_eq!(offered.compliance_failure_wrt(&q), None, "{topic}");
        }
    }
}
