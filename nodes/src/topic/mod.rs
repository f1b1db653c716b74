//! `gmah-topic`: the `ros2 topic` verbs over DDS discovery, for users without a ROS 2 install
//! (SPEC 4.3). Names and types are shown the ROS way (`/sim/state`, `gmah_msgs/msg/GridState`),
//! not as DDS has them (`rt/sim/state`, `gmah_msgs::msg::dds_::GridState_`).
//!
//! | verb | like | prints |
//! |---|---|---|
//! | `list [-t]` | `ros2 topic list` | every topic (with its type) |
//! | `info TOPIC [-v]` | `ros2 topic info` | type, publisher and subscription counts; with `-v` each endpoint's node, GID and QoS |
//! | `echo TOPIC [--once] [--json]` | `ros2 topic echo` | each sample as YAML and `---` (or one JSON line) |
//! | `hz TOPIC [--window N]` | `ros2 topic hz` | once a second: rate, min/max/std dev of the period, window |
//!
//! The tool is a plain participant on `ROS_DOMAIN_ID`, on loopback like every node here; its
//! readers pick their QoS from the writers they find (reliable/transient-local only if every
//! writer offers it), as `ros2 topic echo` does.

pub mod discovery;
pub mod nodes;
pub mod raw;
pub mod registry;
mod stats;

use std::collections::BTreeMap;
use std::io::Write as _;
use std::time::{Duration, Instant};

use anyhow::{bail, Context as _};
use clap::{Parser, Subcommand};
use futures::StreamExt as _;
use ros2_client::dds::rustdds::{DomainParticipant, QosPolicies, Subscriber};

use discovery::{describe_qos, TopicInfo};
use gmah_nodes::node::Shutdown;
use gmah_nodes::transport::{domain_id_from_env, make_context, NetworkScope};
use raw::{adapted_qos, raw_reader, RawReader};
use registry::{dds_topic_name, lookup, MessageKind};
pub use stats::PeriodStats;

/// `gmah-topic`'s command line.
#[derive(Debug, Parser)]
#[command(
    name = "gmah-topic",
    about = "Inspect the topics of a running GMAH-ROS graph (like `ros2 topic`), over DDS discovery on ROS_DOMAIN_ID"
)]
pub struct Cli {
    #[command(subcommand)]
    pub verb: Verb,
}

#[derive(Debug, Subcommand)]
pub enum Verb {
    /// Print every topic.
    List {
        /// Show each topic's type.
        #[arg(short = 't', long = "show-types")]
        show_types: bool,
        /// How long to listen for discovery before printing, in seconds (longer while
        /// endpoints are still being discovered, up to 3x).
        #[arg(long, default_value_t = 2.0)]
        spin_time: f64,
    },
    /// Print a topic's type, publisher and subscription counts.
    Info {
        topic: String,
        /// Every endpoint: node, GID and QoS profile.
        #[arg(short, long)]
        verbose: bool,
        /// As for `list`.
        #[arg(long, default_value_t = 2.0)]
        spin_time: f64,
    },
    /// Print the samples published on a topic.
    Echo {
        topic: String,
        /// The message type (`gmah_msgs/msg/GridState`); discovered when left out.
        message_type: Option<String>,
        /// Print one sample and exit.
        #[arg(long)]
        once: bool,
        /// One JSON object per line instead of YAML documents.
        #[arg(long)]
        json: bool,
        /// How long to wait for a publisher to learn the type and QoS, in seconds.
        #[arg(long, default_value_t = 5.0)]
        spin_time: f64,
    },
    /// Print the publishing rate of a topic.
    Hz {
        topic: String,
        /// Number of periods in the moving window.
        #[arg(short, long, default_value_t = 10_000)]
        window: usize,
        /// Stop after this many seconds (default: until Ctrl-C).
        #[arg(long)]
        duration: Option<f64>,
        /// One JSON object per report line.
        #[arg(long)]
        json: bool,
        #[arg(long, default_value_t = 5.0)]
        spin_time: f64,
    },
}

/// Runs one verb to completion.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    // Check the durations before joining the domain: a bad flag is an instant error.
    let (spin_time, duration) = match &cli.verb {
        Verb::List { spin_time, .. }
        | Verb::Info { spin_time, .. }
        | Verb::Echo { spin_time, .. } => (*spin_time, None),
        Verb::Hz {
            spin_time,
            duration,
            ..
        } => (*spin_time, *duration),
    };
    seconds(spin_time, "--spin-time")?;
    if let Some(d) = duration {
        seconds(d, "--duration")?;
    }
    let tool = Tool::join()?;
    match cli.verb {
        Verb::List {
            show_types,
            spin_time,
        } => {
            discovery::wait_settled(&tool.participant, seconds(spin_time, "--spin-time")?);
            let out = list(&discovery::snapshot(&tool.participant), show_types);
            print!("{out}");
            Ok(())
        }
        Verb::Info {
            topic,
            verbose,
            spin_time,
        } => {
            let topic = absolute(&topic)?;
            let mut directory = nodes::NodeDirectory::new(&tool.participant, &tool.subscriber)?;
            discovery::wait_settled(&tool.participant, seconds(spin_time, "--spin-time")?);
            directory.update();
            let topics = discovery::snapshot(&tool.participant);
            let Some(found) = topics.get(&topic) else {
                bail!("Unknown topic '{topic}' (no publisher or subscription discovered on ROS_DOMAIN_ID {} within the spin time)", tool.domain);
            };
            print!("{}", info(found, verbose, &directory));
            Ok(())
        }
        Verb::Echo {
            topic,
            message_type,
            once,
            json,
            spin_time,
        } => {
            let topic = absolute(&topic)?;
            let (kind, qos) = match (message_type.as_deref(), graph_topic(&topic)) {
                // A topic of the graph: subscribe at once, without waiting to discover its
                // publisher, so a tool started with the graph misses none of its first samples.
                (None, Some(known)) => known,
                _ => tool.resolve(
                    &topic,
                    message_type.as_deref(),
                    seconds(spin_time, "--spin-time")?,
                )?,
            };
            let reader = tool.reader(&topic, kind, &qos)?;
            runtime()?.block_on(echo(reader, kind, once, json))
        }
        Verb::Hz {
            topic,
            window,
            duration,
            json,
            spin_time,
        } => {
            let topic = absolute(&topic)?;
            anyhow::ensure!(window >= 1, "--window must be at least 1");
            let duration = duration.map(|d| seconds(d, "--duration")).transpose()?;
            let (kind, qos) = match graph_topic(&topic) {
                Some(known) => known,
                None => tool.resolve(&topic, None, seconds(spin_time, "--spin-time")?)?,
            };
            let reader = tool.reader(&topic, kind, &qos)?;
            runtime()?.block_on(hz(reader, &topic, window, duration, json))
        }
    }
}

/// A topic of the graph's table (SPEC 4.2; robots under the default `robot_` prefix): its type
/// and the reader QoS that matches the graph's publisher, known without discovery.
pub fn graph_topic(topic: &str) -> Option<(&'static MessageKind, QosPolicies)> {
    use gmah_nodes::transport::{lockstep_qos, stats_qos, tools_qos, topics};
    let ty = match topic {
        topics::STATE => "GridState",
        topics::EPISODE_STATS => "EpisodeStats",
        topics::Q_TOT => "JointGoalValue",
        _ => {
            let (index, leaf) = topic.strip_prefix("/robot_")?.split_once('/')?;
            if index.is_empty() || !index.bytes().all(|b| b.is_ascii_digit()) {
                return None;
            }
            match leaf {
                topics::OBSERVATION => "Observation",
                topics::ACTION => "Action",
                topics::SUBGOAL_STATUS => "SubgoalStatus",
                topics::SUBGOAL => "SubgoalCommand",
                _ => return None,
            }
        }
    };
    let profile = match topic {
        topics::EPISODE_STATS => stats_qos(),
        topics::Q_TOT => tools_qos(),
        _ => lockstep_qos(),
    };
    let kind = lookup(&format!("gmah_msgs/msg/{ty}"))?;
    Some((kind, adapted_qos(&[(&profile).into()])))
}

fn seconds(value: f64, flag: &str) -> anyhow::Result<Duration> {
    Ok(gmah_nodes::duration::from_secs(
        flag,
        value,
        gmah_nodes::duration::FLAG_SECONDS,
    )?)
}

/// Topic names are absolute (the tool has no namespace); `sim/state` means `/sim/state`.
fn absolute(topic: &str) -> anyhow::Result<String> {
    let t = format!("/{}", topic.trim_start_matches('/'));
    if t.len() < 2
        || t.ends_with('/')
        || !t
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '/')
    {
        bail!("`{topic}` is not a valid ROS topic name");
    }
    Ok(t)
}

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the tokio runtime")
}

/// The tool's DDS participant (loopback, `ROS_DOMAIN_ID`).
pub struct Tool {
    pub domain: u16,
    // Kept alive for the participant.
    _context: ros2_client::Context,
    pub participant: DomainParticipant,
    pub subscriber: Subscriber,
}

impl Tool {
    pub fn join() -> anyhow::Result<Tool> {
        let domain = domain_id_from_env()?;
        let context = make_context(domain, &NetworkScope::Localhost)?;
        let participant = context.domain_participant();
        let subscriber = participant
            .create_subscriber(&QosPolicies::qos_none())
            .map_err(|e| anyhow::anyhow!("creating a DDS subscriber: {e:?}"))?;
        Ok(Tool {
            domain,
            _context: context,
            participant,
            subscriber,
        })
    }

    /// Waits up to `spin` for a publisher on `topic` and returns its message kind and the reader
    /// QoS adapted to the publishers found. With `message_type` given, a topic without
    /// publishers yet is subscribed to anyway (reliable, volatile).
    pub fn resolve(
        &self,
        topic: &str,
        message_type: Option<&str>,
        spin: Duration,
    ) -> anyhow::Result<(&'static MessageKind, QosPolicies)> {
        let given = match message_type {
            Some(t) => Some(lookup(t).with_context(|| {
                format!("`{t}` is not a gmah_msgs type (this tool decodes gmah_msgs/msg/* only)")
            })?),
            None => None,
        };
        let started = Instant::now();
        loop {
            let topics = discovery::snapshot(&self.participant);
            if let Some(found) = topics.get(topic).filter(|t| !t.publishers.is_empty()) {
                let kind = match given {
                    Some(kind) => kind,
                    None => {
                        let ty = found.dds_types.first().cloned().unwrap_or_default();
                        lookup(&ty).with_context(|| {
                            format!(
                                "{topic} has type {} which this tool cannot decode (gmah_msgs/msg/* only)",
                                registry::ros_type_name(&ty)
                            )
                        })?
                    }
                };
                let offered: Vec<QosPolicies> =
                    found.publishers.iter().map(|p| p.qos.clone()).collect();
                return Ok((kind, adapted_qos(&offered)));
            }
            if started.elapsed() >= spin {
                return match given {
                    Some(kind) => Ok((kind, adapted_qos(&[]))),
                    None => bail!(
                        "no publisher on {topic} discovered on ROS_DOMAIN_ID {} within {:.1} s; pass the message type to subscribe anyway",
                        self.domain,
                        spin.as_secs_f64()
                    ),
                };
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// A raw reader on the ROS topic `topic`.
    pub fn reader(
        &self,
        topic: &str,
        kind: &MessageKind,
        qos: &QosPolicies,
    ) -> anyhow::Result<RawReader> {
        raw_reader(
            &self.participant,
            &self.subscriber,
            &dds_topic_name(topic),
            &kind.dds_type_name(),
            qos,
        )
    }
}

/// `list` output: one topic per line, with `[type]` when `show_types`.
pub fn list(topics: &BTreeMap<String, TopicInfo>, show_types: bool) -> String {
    let mut out = String::new();
    for t in topics.values() {
        if show_types {
            out.push_str(&format!("{} [{}]\n", t.name, t.ros_types().join(", ")));
        } else {
            out.push_str(&format!("{}\n", t.name));
        }
    }
    out
}

/// `info` output, like `ros2 topic info [-v]`.
pub fn info(t: &TopicInfo, verbose: bool, directory: &nodes::NodeDirectory) -> String {
    let mut out = format!(
        "Type: {}\n\nPublisher count: {}\n\n",
        t.ros_types().join(", "),
        t.publishers.len()
    );
    if verbose {
        for p in &t.publishers {
            out.push_str(&endpoint(t, p, "PUBLISHER", directory));
        }
    }
    out.push_str(&format!("Subscription count: {}\n", t.subscribers.len()));
    if verbose {
        out.push('\n');
        for s in &t.subscribers {
            out.push_str(&endpoint(t, s, "SUBSCRIPTION", directory));
        }
    }
    out
}

fn endpoint(
    t: &TopicInfo,
    e: &discovery::Endpoint,
    kind: &str,
    directory: &nodes::NodeDirectory,
) -> String {
    let (namespace, name) = match directory.owner(e.guid) {
        Some(n) => (n.namespace, n.name),
        None => (
            "_NODE_NAMESPACE_UNKNOWN_".to_string(),
            "_NODE_NAME_UNKNOWN_".to_string(),
        ),
    };
    let gid: Vec<String> = e
        .guid
        .to_bytes()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    let mut out = format!(
        "Node name: {name}\nNode namespace: {namespace}\nTopic type: {}\nEndpoint type: {kind}\nGID: {}\nQoS profile:\n",
        t.ros_types().join(", "),
        gid.join(".")
    );
    for (key, value) in describe_qos(&e.qos) {
        out.push_str(&format!("  {key}: {value}\n"));
    }
    out.push('\n');
    out
}

async fn echo(reader: RawReader, kind: &MessageKind, once: bool, json: bool) -> anyhow::Result<()> {
    let mut shutdown = Shutdown::register()?;
    let stream = reader.as_async_stream();
    futures::pin_mut!(stream);
    let stdout = std::io::stdout();
    loop {
        let change = tokio::select! {
            _ = shutdown.recv() => return Ok(()),
            c = stream.next() => c,
        };
        let Some(change) = change else {
            bail!("the DDS reader stopped");
        };
        let change = change.map_err(|e| anyhow::anyhow!("reading a sample: {e:?}"))?;
        let printed = if json {
            kind.to_json(&change.sample.bytes).map(|s| format!("{s}\n"))
        } else {
            kind.to_yaml(&change.sample.bytes)
                .map(|s| format!("{s}---\n"))
        };
        match printed {
            Ok(text) => {
                let mut lock = stdout.lock();
                // A closed pipe (`| head`) ends the tool quietly, as `ros2 topic echo` does.
                if lock
                    .write_all(text.as_bytes())
                    .and_then(|_| lock.flush())
                    .is_err()
                {
                    return Ok(());
                }
                if once {
                    return Ok(());
                }
            }
            Err(e) => eprintln!(
                "[WARN] cannot decode a {} sample ({} bytes): {e}",
                kind.ros_type_name(),
                change.sample.bytes.len()
            ),
        }
    }
}

async fn hz(
    reader: RawReader,
    topic: &str,
    window: usize,
    duration: Option<Duration>,
    json: bool,
) -> anyhow::Result<()> {
    let mut shutdown = Shutdown::register()?;
    let stream = reader.as_async_stream();
    futures::pin_mut!(stream);
    let mut stats = PeriodStats::new(window);
    let started = tokio::time::Instant::now();
    let end = duration.map(|d| started + d);
    let mut tick =
        tokio::time::interval_at(started + Duration::from_secs(1), Duration::from_secs(1));
    let report = |stats: &PeriodStats| {
        let line = match (stats.summary(), json) {
            (Some(s), true) => serde_json::to_string(&s).expect("plain numbers serialise"),
            (Some(s), false) => format!(
                "average rate: {:.3}\n\tmin: {:.3}s max: {:.3}s std dev: {:.5}s window: {}",
                s.rate_hz, s.min_s, s.max_s, s.std_dev_s, s.window
            ),
            (None, true) => format!("{{\"topic\":{:?},\"samples\":{}}}", topic, stats.samples()),
            (None, false) => format!("no new messages on {topic}"),
        };
        println!("{line}");
    };
    loop {
        let deadline = async {
            match end {
                Some(end) => tokio::time::sleep_until(end).await,
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            _ = shutdown.recv() => return Ok(()),
            _ = deadline => {
                report(&stats);
                return Ok(());
            }
            _ = tick.tick() => report(&stats),
            c = stream.next() => match c {
                None => bail!("the DDS reader stopped"),
                Some(Err(e)) => eprintln!("[WARN] reading a sample on {topic}: {e:?}"),
                Some(Ok(_)) => stats.record(Instant::now()),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::graph_topic;
    use ros2_client::dds::rustdds::policy::{Durability, Reliability};

    #[test]
    fn graph_topics_are_known_without_discovery() {
        let (kind, qos) = graph_topic("/sim/state").expect("the state topic");
        assert_eq!(kind.name, "GridState");
        assert!(matches!(
            qos.reliability(),
            Some(Reliability::Reliable { .. })
        ));
        let (kind, qos) = graph_topic("/sim/episode_stats").expect("the stats topic");
        assert_eq!(kind.name, "EpisodeStats");
        assert_eq!(qos.durability(), Some(Durability::TransientLocal));
        let (_, qos) = graph_topic("/coordinator/q_tot").expect("q_tot");
        assert_eq!(qos.reliability(), Some(Reliability::BestEffort));
        assert_eq!(
            graph_topic("/robot_12/subgoal")
                .expect("a robot topic")
                .0
                .name,
            "SubgoalCommand"
        );
        for other in [
            "/robot_x/action",
            "/robot_/action",
            "/robot_1/nope",
            "/other",
            "/robot_1",
        ] {
            assert!(graph_topic(other).is_none(), "{other}");
        }
    }
}
