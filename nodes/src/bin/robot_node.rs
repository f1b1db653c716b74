//! `robot_node`: one robot of the team (SPEC 4.2). Subscribes only to its own
//! `/robot_<i>/observation` and `/robot_<i>/subgoal`; publishes `/robot_<i>/subgoal_status` and
//! `/robot_<i>/action`. At each step it reports its subgoal, waits for the coordinator's command
//! up to `subgoal_timeout_ms` (keeping its current subgoal when the coordinator is silent), and
//! acts with its low-level policy.
//!
//! Parameters: `agent_id` (default: the number at the end of the namespace, `/robot_2` -> 2),
//! `policy` (`random`, or `gmah` with `checkpoint`: a trained pipeline folder), `seed`, `subgoal_timeout_ms`, `env_config`, `robot_prefix`,
//! `network_interfaces`. Start it under its namespace: `robot_node --ros-args -r __ns:=/robot_0`.

use std::process::ExitCode;
use std::time::Instant;

use anyhow::{bail, Context as _};
use gmah_msgs::{Action, Observation, Rejection, Stamp, SubgoalCommand, SubgoalStatus};
use gmah_nodes::decision_stats::{self, Histogram, Role};
use gmah_nodes::duration;
use gmah_nodes::gmah;
use gmah_nodes::graph::{GraphConfig, GRAPH_PARAMS};
use gmah_nodes::lockstep::{RobotCore, RobotStep};
use gmah_nodes::node::{median_p99, node_main, publish, NodeSetup, Received, RosNode, Shutdown};
use gmah_nodes::policy::{PolicyKind, RandomRobot, RobotPolicy};
use gmah_nodes::step_trace::{self, Event};
use gmah_nodes::transport::{lockstep_qos, topics};
use tokio::sync::mpsc;

const KNOWN: &[&str] = &["agent_id", "policy", "checkpoint", "subgoal_timeout_ms"];

fn main() -> ExitCode {
    node_main("/robot_0", "robot", run)
}

enum Inbound {
    Observation(Received<Observation>),
    Command(Received<SubgoalCommand>),
}

/// The agent id: the `agent_id` parameter, or the number ending the namespace.
fn agent_id(setup: &NodeSetup, graph: &GraphConfig) -> anyhow::Result<u8> {
    let id = match setup.params.get::<u8>("agent_id")? {
        Some(id) => id,
        None => {
            let digits: String = setup
                .namespace
                .chars()
                .rev()
                .take_while(char::is_ascii_digit)
                .collect::<Vec<_>>()
                .into_iter()
                .rev()
                .collect();
            digits.parse().with_context(|| {
                format!(
                    "no `agent_id` parameter and the namespace `{}` does not end in a number",
                    setup.namespace
                )
            })?
        }
    };
    if id >= graph.limits.n_agents {
        bail!(
            "agent_id {id} is outside 0..{} (the env_config's agents)",
            graph.limits.n_agents
        );
    }
    let expected = topics::robot_namespace(&graph.robot_prefix, usize::from(id));
    if setup.namespace != expected {
        log::warn!(
            "robot {id} runs in namespace {} but the sim talks to it on {expected}",
            setup.namespace
        );
    }
    Ok(id)
}

/// Per-episode counters, logged at the end of each episode.
#[derive(Default)]
struct Counters {
    actions: u32,
    commands: u32,
    subgoal_timeouts: u32,
    abandoned: u32,
    rejected: u32,
    inference_us: Vec<f32>,
}

async fn run(setup: NodeSetup, mut shutdown: Shutdown) -> anyhow::Result<()> {
    let graph = GraphConfig::from_params(&setup.params)?;
    let known: Vec<&str> = KNOWN.iter().chain(GRAPH_PARAMS).copied().collect();
    setup.warn_unknown_params(&known);
    let agent = agent_id(&setup, &graph)?;
    let seed: u64 = setup.params.get_or("seed", 0)?;
    let kind: PolicyKind = setup
        .params
        .get_or("policy", "random".to_string())?
        .parse()
        .map_err(anyhow::Error::msg)?;
    let subgoal_timeout = duration::from_millis(
        "parameter `subgoal_timeout_ms`",
        setup.params.get_or("subgoal_timeout_ms", 50.0)?,
        duration::PARAM_MS,
    )?;
    let mut policy: Box<dyn RobotPolicy> = match kind {
        PolicyKind::Random => Box::new(RandomRobot::new(
            seed,
            usize::from(agent),
            graph.limits.n_actions,
        )),
        PolicyKind::Gmah => {
            let path: String = setup.params.require("checkpoint")?;
            let pipeline = gmah::load_pipeline(std::path::Path::new(&path), &graph.limits)?;
            Box::new(gmah::GmahRobot::new(pipeline, seed, usize::from(agent)))
        }
    };

    let mut node = RosNode::start(setup)?;
    {
        use gmah_nodes::param_server::Value;
        let p = &node.params;
        p.declare(
            "agent_id",
            Value::Integer(i64::from(agent)),
            "which robot this is (its observation, action and subgoal topics)",
            Some((0.0, f64::from(graph.limits.n_agents) - 1.0)),
            false,
        );
        p.declare(
            "seed",
            Value::Integer(seed as i64),
            "seed of the policy's sampling",
            Some((0.0, i64::MAX as f64)),
            false,
        );
        p.declare(
            "policy",
            Value::String(format!("{kind:?}").to_lowercase()),
            "low-level policy: random or gmah (with `checkpoint`)",
            None,
            false,
        );
        p.declare(
            "subgoal_timeout_ms",
            Value::Double(subgoal_timeout.as_secs_f64() * 1000.0),
            "how long the robot waits for the coordinator's command before keeping its subgoal",
            Some((0.0, 60_000.0)),
            false,
        );
    }
    // Relative names: this robot's own topics under its namespace, nothing else.
    let (tx, mut inbox) = mpsc::unbounded_channel();
    let obs_topic = node.subscribe(
        topics::OBSERVATION,
        lockstep_qos(),
        tx.clone(),
        Inbound::Observation,
    )?;
    let cmd_topic = node.subscribe(topics::SUBGOAL, lockstep_qos(), tx, Inbound::Command)?;
    let status_topic = node.setup.topic(topics::SUBGOAL_STATUS);
    let status_pub = node.publisher::<SubgoalStatus>(topics::SUBGOAL_STATUS, lockstep_qos())?;
    let action_topic = node.setup.topic(topics::ACTION);
    let action_pub = node.publisher::<Action>(topics::ACTION, lockstep_qos())?;
    node.log.info(&format!(
        "robot {agent} ({kind:?} policy, seed {seed}) on {obs_topic}, {cmd_topic} -> {status_topic}, {action_topic}"
    ));

    let mut core = RobotCore::new(agent, graph.limits);
    let mut counters = Counters::default();
    // Every decision of the node's life, for `gmah-launch --json` (decision_stats).
    let mut decisions = Histogram::default();
    let mut episode: Option<u32> = None;
    // One timer for the node's life, moved at each report and armed while the robot waits for
    // its command. A new `sleep_until` a step registers a timer earlier than any the runtime
    // has, and tokio then wakes its own driver (an eventfd write and one more epoll_wait a
    // step); moving a registered timer later costs no system call (issue 18).
    let subgoal_timer = tokio::time::sleep(subgoal_timeout);
    tokio::pin!(subgoal_timer);
    let mut awaiting_command = false;
    let reject = |node: &RosNode, counters: &mut Counters, topic: &str, r: Rejection| {
        counters.rejected += 1;
        node.log.warn(&format!(
            "rejected a sample on {topic} ({}): {r} [rejected this episode: {}]",
            r.kind(),
            counters.rejected
        ));
    };
    let act = |core: &mut RobotCore,
               counters: &mut Counters,
               decisions: &mut Histogram,
               policy: &mut dyn RobotPolicy| {
        let started = Instant::now();
        let action = core.act(policy);
        let elapsed = started.elapsed();
        if let Some(action) = action {
            let stamp = Stamp::new(action.episode, action.step);
            step_trace::mark(Event::RobotDecided, action.agent_id, stamp);
            counters.inference_us.push(elapsed.as_secs_f32() * 1e6);
            decisions.record(elapsed);
            counters.actions += 1;
            let agent = action.agent_id;
            publish(&action_pub, &action_topic, action);
            step_trace::mark(Event::RobotAction, agent, stamp);
        }
    };
    let signal = loop {
        tokio::select! {
            signal = shutdown.recv() => break signal,
            _ = &mut subgoal_timer, if awaiting_command => {
                awaiting_command = false;
                counters.subgoal_timeouts += 1;
                log::debug!("subgoal timeout at {:?}: keeping subgoal {:?}", core.pending(), core.subgoal());
                act(&mut core, &mut counters, &mut decisions, policy.as_mut());
            }
            msg = inbox.recv() => match msg {
                None => bail!("the subscription readers stopped"),
                Some(Inbound::Observation(Err(e))) => reject(&node, &mut counters, &obs_topic, Rejection::Malformed(e)),
                Some(Inbound::Command(Err(e))) => reject(&node, &mut counters, &cmd_topic, Rejection::Malformed(e)),
                Some(Inbound::Observation(Ok((msg, _)))) => {
                    step_trace::mark(Event::RobotObs, agent, Stamp::new(msg.episode, msg.step));
                    match core.on_observation(&msg, policy.as_mut()) {
                        Err(r) => reject(&node, &mut counters, &obs_topic, r),
                        Ok((step, abandoned)) => {
                            if episode.is_some_and(|e| e != msg.episode) {
                                // The previous episode's last observation never came.
                                log_episode(&node, agent, episode, &mut counters);
                            }
                            episode = Some(msg.episode);
                            if let Some(stamp) = abandoned {
                                counters.abandoned += 1;
                                log::debug!("the sim moved on before robot {agent} acted on {stamp}");
                            }
                            match step {
                                RobotStep::Report(status) => {
                                    let stamp = Stamp::new(status.episode, status.step);
                                    publish(&status_pub, &status_topic, status);
                                    step_trace::mark(Event::RobotStatus, agent, stamp);
                                    subgoal_timer
                                        .as_mut()
                                        .reset(tokio::time::Instant::now() + subgoal_timeout);
                                    awaiting_command = true;
                                }
                                RobotStep::EpisodeOver => {
                                    awaiting_command = false;
                                    log_episode(&node, agent, episode, &mut counters);
                                    episode = None;
                                }
                            }
                        }
                    }
                }
                Some(Inbound::Command(Ok((msg, _)))) => {
                    step_trace::mark(Event::RobotCommand, agent, Stamp::new(msg.episode, msg.step));
                    match core.on_command(&msg) {
                        Err(r) => reject(&node, &mut counters, &cmd_topic, r),
                        Ok(_reason) => {
                            counters.commands += 1;
                            awaiting_command = false;
                            act(&mut core, &mut counters, &mut decisions, policy.as_mut());
                        }
                    }
                }
            }
        }
    };
    node.log.info(&format!("{signal}: shutting down"));
    log_episode(&node, agent, episode, &mut counters);
    if let Err(e) = step_trace::write_at_exit(&format!("robot_{agent}")) {
        node.log.warn(&format!("the step trace is lost: {e:#}"));
    }
    if let Err(e) =
        decision_stats::write_at_exit(Role::Robot, &format!("robot {agent}"), &decisions)
    {
        node.log
            .warn(&format!("the decision times are lost: {e:#}"));
    }
    drop(status_pub);
    drop(action_pub);
    node.shutdown().await;
    Ok(())
}

fn log_episode(node: &RosNode, agent: u8, episode: Option<u32>, c: &mut Counters) {
    if c.actions == 0 && c.rejected == 0 && c.subgoal_timeouts == 0 {
        return;
    }
    let (median, p99) = median_p99(&mut c.inference_us);
    node.log.info(&format!(
        "robot {agent} episode {}: {} actions, {} commands, {} subgoal timeouts, {} steps abandoned, {} rejected, inference median {median:.2} us p99 {p99:.2} us",
        episode.map_or("-".to_string(), |e| e.to_string()),
        c.actions,
        c.commands,
        c.subgoal_timeouts,
        c.abandoned,
        c.rejected,
    ));
    *c = Counters::default();
}
