//! `sim_node`: owns the Trash-Grid world and drives the lockstep (SPEC 4.2). Publishes
//! `/sim/state` and `/robot_<i>/observation` for each step, collects `/robot_<i>/action` until
//! all are in or `action_timeout_ms` passes (a missing robot does nothing that step: logged and
//! counted), steps, and publishes `/sim/episode_stats` after each episode.
//!
//! For viewers (RViz2, Foxglove) it also publishes the world in standard types each step
//! (`/sim/map`, `/sim/markers`, `/sim/robot_poses`, see `gmah_nodes::viz`); the markers name
//! each robot's subgoal, read best-effort from `/robot_<i>/subgoal` (never waited for).
//!
//! Parameters: `seed` (episode e uses seed + e), `episodes` (0 = until stopped),
//! `action_timeout_ms`, `startup_timeout_s`, `startup_grace_ms`, `expect_coordinator`,
//! `wait_for_stats_subscriber`, `linger_ms`, `env_config`, `robot_prefix`, `network_interfaces`.

use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use gmah_env::trash_grid::{TrashGrid, TrashInfo, PICKUP, PUTDOWN, SPLIT};
use gmah_env::{Action as EnvAction, ParallelEnv};
use gmah_msgs::{Action, EpisodeStats, GridState, Observation, Stamp, SubgoalCommand};
use gmah_nodes::duration;
use gmah_nodes::graph::{GraphConfig, GRAPH_PARAMS};
use gmah_nodes::lockstep::{grid_state, observation_msg, ActionCollector, ActionDigest};
use gmah_nodes::node::{
    median_p99, node_main, publish, NodeSetup, Reader, ReaderWatch, Received, RosNode, Shutdown,
};
use gmah_nodes::param_server::Value;
use gmah_nodes::step_trace::{self, Event};
use gmah_nodes::transport::{lockstep_qos, stats_qos, tools_qos, topics, viz_qos};
use gmah_nodes::viz::{self, MarkerArray, OccupancyGrid, PoseArray, WorldView};
use ros2_client::Publisher;
use tokio::sync::mpsc;

const KNOWN: &[&str] = &[
    "episodes",
    "action_timeout_ms",
    "startup_timeout_s",
    "startup_grace_ms",
    "expect_coordinator",
    "wait_for_stats_subscriber",
    "linger_ms",
];

fn main() -> ExitCode {
    node_main("/", "sim", run)
}

struct SimConfig {
    seed: u64,
    episodes: u32,
    action_timeout: Duration,
    startup_timeout: Duration,
    startup_grace: Duration,
    expect_coordinator: bool,
    wait_for_stats_subscriber: bool,
    linger: Duration,
}

impl SimConfig {
    fn from_setup(setup: &NodeSetup) -> anyhow::Result<SimConfig> {
        let p = &setup.params;
        let ms = |name: &str, default: f64| -> anyhow::Result<Duration> {
            let v: f64 = p.get_or(name, default)?;
            Ok(duration::from_millis(
                &format!("parameter `{name}`"),
                v,
                duration::PARAM_MS,
            )?)
        };
        Ok(SimConfig {
            seed: p.get_or("seed", 0u64)?,
            episodes: p.get_or("episodes", 0u32)?,
            action_timeout: ms("action_timeout_ms", 250.0)?,
            startup_timeout: duration::from_secs(
                "parameter `startup_timeout_s`",
                p.get_or("startup_timeout_s", 20.0)?,
                0.0..=86_400.0,
            )?,
            startup_grace: ms("startup_grace_ms", 300.0)?,
            expect_coordinator: p.get_or("expect_coordinator", true)?,
            wait_for_stats_subscriber: p.get_or("wait_for_stats_subscriber", false)?,
            linger: ms("linger_ms", 300.0)?,
        })
    }
}

enum Inbound {
    Action(u8, Received<Action>),
    /// A robot's subgoal, for the markers only.
    Subgoal(u8, Received<SubgoalCommand>),
}

/// The sim's readers of the robots' subgoal commands, which only the markers show: they exist
/// while the markers have a reader (or the node records), so that otherwise the coordinator
/// sends each command to its robot alone and the sim is not woken three more times a step
/// (issue 18). Best-effort: the coordinator's reliable writer never waits for them.
struct SubgoalReaders {
    tx: mpsc::UnboundedSender<Inbound>,
    topics: Vec<String>,
    readers: Vec<Reader>,
}

impl SubgoalReaders {
    fn sync(&mut self, node: &mut RosNode, wanted: bool) {
        if !wanted {
            self.readers.clear();
            return;
        }
        if !self.readers.is_empty() {
            return;
        }
        for (i, topic) in self.topics.iter().enumerate() {
            let agent = i as u8;
            let wrap = move |r| Inbound::Subgoal(agent, r);
            match node.subscribe_until_dropped(topic, tools_qos(), self.tx.clone(), wrap) {
                Ok((_, reader)) => self.readers.push(reader),
                Err(e) => {
                    log::warn!("the markers show no subgoals: {e:#}");
                    self.readers.clear();
                    return;
                }
            }
        }
    }
}

/// The sim's publishers.
struct Outputs {
    state: Publisher<GridState>,
    stats: Publisher<EpisodeStats>,
    observations: Vec<(String, Publisher<Observation>)>,
    map: Publisher<OccupancyGrid>,
    markers: Publisher<MarkerArray>,
    poses: Publisher<PoseArray>,
    view: WorldView,
}

async fn run(setup: NodeSetup, mut shutdown: Shutdown) -> anyhow::Result<()> {
    let graph = GraphConfig::from_params(&setup.params)?;
    let cfg = SimConfig::from_setup(&setup)?;
    let known: Vec<&str> = KNOWN.iter().chain(GRAPH_PARAMS).copied().collect();
    setup.warn_unknown_params(&known);
    let mut env = TrashGrid::new(graph.env.clone()).context("building the Trash-Grid")?;
    let n = graph.n_robots();

    let mut node = RosNode::start(setup)?;
    let (tx, mut inbox) = mpsc::unbounded_channel();
    let mut observations = Vec::with_capacity(n);
    let mut action_topics = Vec::with_capacity(n);
    for i in 0..n {
        let obs_topic = topics::robot_topic(&graph.robot_prefix, i, topics::OBSERVATION);
        observations.push((
            obs_topic.clone(),
            node.publisher(&obs_topic, lockstep_qos())?,
        ));
        let action_topic = topics::robot_topic(&graph.robot_prefix, i, topics::ACTION);
        let agent = i as u8;
        node.subscribe(&action_topic, lockstep_qos(), tx.clone(), move |r| {
            Inbound::Action(agent, r)
        })?;
        action_topics.push(action_topic);
    }
    let mut subgoal_readers = SubgoalReaders {
        tx: tx.clone(),
        topics: (0..n)
            .map(|i| topics::robot_topic(&graph.robot_prefix, i, topics::SUBGOAL))
            .collect(),
        readers: Vec::new(),
    };
    let env_cfg = &graph.env;
    let station: Vec<usize> = (0..env_cfg.rows)
        .flat_map(|r| (0..env_cfg.cols).map(move |c| (r, c)))
        .filter(|&(r, c)| env_cfg.is_station(r, c))
        .map(|(r, c)| usize::from(r) * usize::from(env_cfg.cols) + usize::from(c))
        .collect();
    let out = Outputs {
        state: node.publisher(topics::STATE, lockstep_qos())?,
        stats: node.publisher(topics::EPISODE_STATS, stats_qos())?,
        observations,
        map: node.publisher_ros(topics::MAP, viz::OCCUPANCY_GRID, viz_qos())?,
        markers: node.publisher_ros(topics::MARKERS, viz::MARKER_ARRAY, viz_qos())?,
        poses: node.publisher_ros(topics::ROBOT_POSES, viz::POSE_ARRAY, viz_qos())?,
        view: WorldView::new(
            usize::from(env_cfg.rows),
            usize::from(env_cfg.cols),
            station,
        ),
    };
    declare_params(&node, &cfg);

    let result = tokio::select! {
        r = simulate(&mut node, &out, &action_topics, &graph, &cfg, &mut env, &mut inbox, &mut subgoal_readers) => r,
        signal = shutdown.recv() => {
            node.log.info(&format!("{signal}: shutting down"));
            Ok(())
        }
    };
    drop(out);
    drop(subgoal_readers);
    if let Err(e) = step_trace::write_at_exit("sim") {
        node.log.warn(&format!("the step trace is lost: {e:#}"));
    }
    node.shutdown().await;
    result
}

/// The agent field of the sim's own step-trace marks.
const SIM: u8 = 255;

/// The sim's parameters for its parameter services. Only the action timeout can change while
/// running (the lockstep reads it at every step); the rest shape the run and are read once.
fn declare_params(node: &RosNode, cfg: &SimConfig) {
    let p = &node.params;
    let ms = |d: Duration| Value::Double(d.as_secs_f64() * 1000.0);
    p.declare(
        "seed",
        Value::Integer(cfg.seed as i64),
        "episode e's layout is generated from seed + e",
        Some((0.0, i64::MAX as f64)),
        false,
    );
    p.declare(
        "episodes",
        Value::Integer(i64::from(cfg.episodes)),
        "episodes to run, then exit (0: until stopped)",
        Some((0.0, f64::from(u32::MAX))),
        false,
    );
    p.declare(
        "action_timeout_ms",
        ms(cfg.action_timeout),
        "how long the sim waits for a step's actions; a robot that misses it does nothing that step",
        Some((0.0, 60_000.0)),
        true,
    );
    p.declare(
        "startup_timeout_s",
        Value::Double(cfg.startup_timeout.as_secs_f64()),
        "how long the sim waits for its peers before starting anyway",
        Some((0.0, 3600.0)),
        false,
    );
    p.declare(
        "startup_grace_ms",
        ms(cfg.startup_grace),
        "pause after discovery, so the first samples are not lost to matching",
        Some((0.0, 60_000.0)),
        false,
    );
    p.declare(
        "expect_coordinator",
        Value::Bool(cfg.expect_coordinator),
        "wait for the coordinator's readers before the first step",
        None,
        false,
    );
    p.declare(
        "wait_for_stats_subscriber",
        Value::Bool(cfg.wait_for_stats_subscriber),
        "wait for a reader of /sim/episode_stats before the first step",
        None,
        false,
    );
    p.declare(
        "linger_ms",
        ms(cfg.linger),
        "time left for reliable delivery after the last episode",
        Some((0.0, 60_000.0)),
        false,
    );
}

/// Waits until every robot (and the coordinator, the launcher) is discovered, or the start-up
/// timeout passes, then lets endpoint matching settle: the first sample published right after
/// matching can be lost with volatile durability (SPEC 4.4).
async fn wait_for_peers(node: &RosNode, out: &Outputs, action_topics: &[String], cfg: &SimConfig) {
    let obs_readers = if cfg.expect_coordinator { 2 } else { 1 };
    let start = Instant::now();
    loop {
        let missing: Vec<String> = out
            .observations
            .iter()
            .filter(|(topic, _)| node.topic_subscription_count(topic) < obs_readers)
            .map(|(topic, _)| topic.clone())
            .chain(
                action_topics
                    .iter()
                    .filter(|topic| node.topic_publisher_count(topic) < 1)
                    .cloned(),
            )
            .chain(
                (cfg.expect_coordinator && node.topic_subscription_count(topics::STATE) < 1)
                    .then(|| topics::STATE.to_string()),
            )
            .chain(
                (cfg.wait_for_stats_subscriber
                    && node.topic_subscription_count(topics::EPISODE_STATS) < 1)
                    .then(|| topics::EPISODE_STATS.to_string()),
            )
            .collect();
        if missing.is_empty() {
            node.log.info(&format!(
                "all peers discovered after {:.0} ms",
                start.elapsed().as_secs_f64() * 1000.0
            ));
            break;
        }
        if start.elapsed() > cfg.startup_timeout {
            node.log.warn(&format!(
                "starting without peers on {} after {:.1} s",
                missing.join(", "),
                cfg.startup_timeout.as_secs_f64()
            ));
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    tokio::time::sleep(cfg.startup_grace).await;
}

/// What the robot that did not answer in time "does": an action that changes nothing (the
/// Trash-Grid has no no-op action). Putdown, Pickup or Split whose action mask is false does
/// nothing (SPEC 2.1 rule 8); Pickup and Split cannot both be valid (one cell holds one trash),
/// so one of the three always qualifies.
fn idle_action(env: &TrashGrid, agent: usize, mask: &mut [bool]) -> EnvAction {
    env.write_action_mask(agent, mask);
    [PUTDOWN, PICKUP, SPLIT]
        .into_iter()
        .find(|&a| !mask[usize::from(a)])
        .expect("Pickup and Split cannot both do something")
}

/// Publishes a visualization sample (`ros_type` as `pkg/msg/Type`), and taps it when recording.
fn publish_viz<M: serde::Serialize + std::fmt::Debug + Clone + Send + 'static>(
    publisher: &Publisher<M>,
    topic: &str,
    ros_type: &'static str,
    msg: M,
) {
    let recorded = gmah_nodes::tap::is_on().then(|| msg.clone());
    if let Err(e) = publisher.publish(msg) {
        log::warn!("publishing on {topic} failed: {e:?}");
    }
    if let Some(msg) = recorded {
        gmah_nodes::tap::tap_standard(topic, ros_type, msg);
    }
}

/// Which per-step visualization samples anyone reads: a topic with no reader is not built nor
/// written (issue 18: they were a tenth of a step), unless recording, which keeps everything
/// the node publishes.
#[derive(Debug, Clone, Copy)]
struct VizWanted {
    poses: bool,
    markers: bool,
}

/// The readers of the visualization topics, as [`VizWanted`] asks for them each step.
struct VizReaders {
    poses: ReaderWatch,
    markers: ReaderWatch,
}

impl VizReaders {
    fn new(node: &RosNode) -> Self {
        VizReaders {
            poses: ReaderWatch::new(node.setup.topic(topics::ROBOT_POSES)),
            markers: ReaderWatch::new(node.setup.topic(topics::MARKERS)),
        }
    }

    fn wanted(&mut self, node: &RosNode) -> VizWanted {
        let rec = gmah_nodes::tap::is_on();
        VizWanted {
            poses: rec || self.poses.has_readers(node),
            markers: rec || self.markers.has_readers(node),
        }
    }
}

/// Publishes step `stamp`: the lockstep samples (state, then each robot's observation) first,
/// the visualization after them, off the lockstep's critical path.
#[allow(clippy::too_many_arguments)]
fn publish_step(
    out: &Outputs,
    env: &TrashGrid,
    stamp: Stamp,
    rewards: &[f32],
    infos: &[TrashInfo],
    state: &mut [f32],
    subgoals: &[Option<u8>],
    wanted: VizWanted,
) {
    let grid = grid_state(env, stamp, state);
    let viz_grid = (wanted.poses || wanted.markers).then(|| grid.clone());
    publish(&out.state, topics::STATE, grid);
    for (agent, (topic, publisher)) in out.observations.iter().enumerate() {
        publish(
            publisher,
            topic,
            observation_msg(env, stamp, agent, rewards[agent], &infos[agent]),
        );
    }
    step_trace::mark(Event::SimPublished, SIM, stamp);
    let now = viz::Time::now();
    if stamp.step == 0 {
        // Transient-local keeps it for late viewers; once per episode is enough.
        publish_viz(
            &out.map,
            topics::MAP,
            viz::OCCUPANCY_GRID,
            out.view.map(now),
        );
    }
    if let Some(grid) = viz_grid {
        if wanted.poses {
            publish_viz(
                &out.poses,
                topics::ROBOT_POSES,
                viz::POSE_ARRAY,
                out.view.poses(&grid, now),
            );
        }
        if wanted.markers {
            publish_viz(
                &out.markers,
                topics::MARKERS,
                viz::MARKER_ARRAY,
                out.view.markers(&grid, subgoals, now),
            );
        }
    }
    step_trace::mark(Event::SimViz, SIM, stamp);
}

// The node's pieces, each borrowed as it is used (no struct would own them all).
#[allow(clippy::too_many_arguments)]
async fn simulate(
    node: &mut RosNode,
    out: &Outputs,
    action_topics: &[String],
    graph: &GraphConfig,
    cfg: &SimConfig,
    env: &mut TrashGrid,
    inbox: &mut mpsc::UnboundedReceiver<Inbound>,
    subgoal_readers: &mut SubgoalReaders,
) -> anyhow::Result<()> {
    wait_for_peers(node, out, action_topics, cfg).await;
    let n = graph.n_robots();
    let mut viz_readers = VizReaders::new(node);
    let mut collector = ActionCollector::new(graph.limits);
    let mut rewards = vec![0.0f32; n];
    let mut infos = vec![TrashInfo::default(); n];
    let mut actions: Vec<EnvAction> = vec![0; n];
    let mut mask = vec![false; env.n_actions()];
    let mut state = vec![0.0f32; env.spec().state_dim];
    let mut episode: u32 = 0;
    let mut rejected_total: u64 = 0;
    // Each robot's latest subgoal in the current episode, for the markers.
    let mut subgoals: Vec<Option<u8>> = vec![None; n];
    while cfg.episodes == 0 || episode < cfg.episodes {
        let seed = cfg.seed.wrapping_add(u64::from(episode));
        env.reset_in_place(seed);
        rewards.iter_mut().for_each(|r| *r = 0.0);
        infos.iter_mut().for_each(|i| *i = TrashInfo::default());
        let mut stats = EpisodeStats {
            episode,
            seed,
            trash_total: graph.env.n_trash() as u32,
            agent_returns: vec![0.0; n],
            action_timeouts: vec![0; n],
            ..Default::default()
        };
        let started = Instant::now();
        subgoals.iter_mut().for_each(|g| *g = None);
        let mut digest = ActionDigest::default();
        let mut step: u32 = 0;
        loop {
            let stamp = Stamp::new(episode, step);
            collector.begin(stamp);
            step_trace::mark(Event::SimBegin, SIM, stamp);
            let published = Instant::now();
            let wanted = viz_readers.wanted(node);
            subgoal_readers.sync(node, wanted.markers);
            publish_step(
                out, env, stamp, &rewards, &infos, &mut state, &subgoals, wanted,
            );
            // Read at every step: `action_timeout_ms` may be set while running.
            let timeout = Duration::from_secs_f64(
                node.params.f64_or(
                    "action_timeout_ms",
                    cfg.action_timeout.as_secs_f64() * 1000.0,
                ) / 1000.0,
            );
            let deadline = tokio::time::Instant::now() + timeout;
            while !collector.complete() {
                tokio::select! {
                    msg = inbox.recv() => {
                        let (agent, received) = match msg {
                            Some(Inbound::Action(agent, received)) => (agent, received),
                            Some(Inbound::Subgoal(agent, Ok((cmd, _)))) => {
                                // Display only: a command of this episode for a known subgoal.
                                if cmd.episode == episode && cmd.agent_id == agent && cmd.subgoal < 4 {
                                    subgoals[usize::from(agent)] = Some(cmd.subgoal);
                                }
                                continue;
                            }
                            Some(Inbound::Subgoal(_, Err(_))) => continue,
                            None => anyhow::bail!("all action readers stopped"),
                        };
                        let topic = &action_topics[usize::from(agent)];
                        let result = received
                            .map_err(gmah_msgs::Rejection::Malformed)
                            .and_then(|(msg, _)| collector.offer(agent, &msg).map(|_| ()));
                        if result.is_ok() {
                            step_trace::mark(Event::SimAction, agent, stamp);
                        }
                        if let Err(rejection) = result {
                            stats.rejected_messages += 1;
                            rejected_total += 1;
                            node.log.warn(&format!(
                                "rejected a sample on {topic} ({}): {rejection} [rejected total: {rejected_total}]",
                                rejection.kind()
                            ));
                        }
                    }
                    _ = tokio::time::sleep_until(deadline) => break,
                }
            }
            stats
                .step_latency_us
                .push(published.elapsed().as_secs_f32() * 1e6);
            for (agent, action) in collector.actions().iter().enumerate() {
                actions[agent] = match action {
                    Some(a) => *a,
                    None => {
                        stats.action_timeouts[agent] += 1;
                        node.log.warn(&format!(
                            "action timeout: no action from robot {agent} for {stamp} within {:.0} ms; it does nothing this step [timeouts this episode: {}]",
                            timeout.as_secs_f64() * 1000.0,
                            stats.action_timeouts[agent]
                        ));
                        idle_action(env, agent, &mut mask)
                    }
                };
            }
            digest.push(step, &actions);
            let status = env
                .step_in_place(&actions, &mut rewards, &mut infos)
                .context("stepping the Trash-Grid")?;
            step += 1;
            for agent in 0..n {
                stats.agent_returns[agent] += rewards[agent];
                stats.collisions += u32::from(infos[agent].collided);
                stats.trash_delivered += u32::from(infos[agent].delivered);
            }
            if status.done() {
                publish_step(
                    out,
                    env,
                    Stamp::new(episode, step),
                    &rewards,
                    &infos,
                    &mut state,
                    &subgoals,
                    viz_readers.wanted(node),
                );
                stats.terminated = status.terminated;
                stats.truncated = status.truncated;
                break;
            }
        }
        stats.steps = step;
        stats.action_hash = digest.value();
        stats.team_return = stats.agent_returns.iter().sum();
        stats.full_clear = stats.trash_delivered == stats.trash_total;
        stats.wall_time_s = started.elapsed().as_secs_f64();
        let mut latencies = stats.step_latency_us.clone();
        let (median, p99) = median_p99(&mut latencies);
        node.log.info(&format!(
            "episode {episode} (seed {seed}): {} steps, team return {:.3}, delivered {}/{}, collisions {}, action timeouts {:?}, rejected {}, {:.0} steps/s, step latency median {median:.0} us p99 {p99:.0} us",
            stats.steps,
            stats.team_return,
            stats.trash_delivered,
            stats.trash_total,
            stats.collisions,
            stats.action_timeouts,
            stats.rejected_messages,
            f64::from(stats.steps) / stats.wall_time_s.max(1e-9),
        ));
        publish(&out.stats, topics::EPISODE_STATS, stats);
        episode = episode.wrapping_add(1);
    }
    node.log.info(&format!("{episode} episodes done"));
    // Let reliable delivery of the last samples finish before the participant goes away.
    tokio::time::sleep(cfg.linger).await;
    Ok(())
}
