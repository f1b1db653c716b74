//! `coordinator_node`: the high level and the goal mixer (SPEC 4.2). Runs one high-level policy
//! per robot, each fed only its robot's `/robot_<i>/observation`; answers each
//! `/robot_<i>/subgoal_status` with a `/robot_<i>/subgoal` command (initial / achieved /
//! interval / adaptive / continue); mixes the chosen subgoals' values with the global state of
//! `/sim/state` into `/coordinator/q_tot`.
//!
//! Parameters: `policy` (`random`, or `gmah` with `checkpoint`: a trained pipeline folder, whose
//! own C and adaptive setting then apply), `seed`, `subgoal_interval` (C, 16), `adaptive` (false),
//! `env_config`, `robot_prefix`, `network_interfaces`.

use std::process::ExitCode;
use std::time::Instant;

use anyhow::bail;
use gmah_msgs::{
    GridState, JointGoalValue, Observation, Rejection, Stamp, SubgoalCommand, SubgoalReason,
    SubgoalStatus,
};
use gmah_nodes::decision_stats::{self, Role, StepTimer};
use gmah_nodes::gmah;
use gmah_nodes::graph::{GraphConfig, GRAPH_PARAMS};
use gmah_nodes::lockstep::CoordinatorCore;
use gmah_nodes::node::{node_main, publish, NodeSetup, ReaderWatch, Received, RosNode, Shutdown};
use gmah_nodes::policy::{
    GoalMixer, PolicyKind, RandomSubgoals, Schedule, SubgoalPolicy, SumMixer,
};
use gmah_nodes::step_trace::{self, Event};
use gmah_nodes::transport::{lockstep_qos, tools_qos, topics};
use ros2_client::Publisher;
use tokio::sync::mpsc;

const KNOWN: &[&str] = &["policy", "checkpoint", "subgoal_interval", "adaptive"];

fn main() -> ExitCode {
    node_main("/", "coordinator", run)
}

enum Inbound {
    Observation(u8, Received<Observation>),
    Status(u8, Received<SubgoalStatus>),
    State(Received<GridState>),
}

#[derive(Default)]
struct Counters {
    commands: [u64; 5],
    rejected: u64,
}

async fn run(setup: NodeSetup, mut shutdown: Shutdown) -> anyhow::Result<()> {
    let graph = GraphConfig::from_params(&setup.params)?;
    let known: Vec<&str> = KNOWN.iter().chain(GRAPH_PARAMS).copied().collect();
    setup.warn_unknown_params(&known);
    let n = graph.n_robots();
    let seed: u64 = setup.params.get_or("seed", 0)?;
    let kind: PolicyKind = setup
        .params
        .get_or("policy", "random".to_string())?
        .parse()
        .map_err(anyhow::Error::msg)?;
    let mut schedule = Schedule {
        max_interval: setup.params.get_or("subgoal_interval", 16u32)?,
        adaptive: setup.params.get_or("adaptive", false)?,
    };
    let (mut policy, mut mixer): (Box<dyn SubgoalPolicy>, Box<dyn GoalMixer>) = match kind {
        PolicyKind::Random => (
            Box::new(RandomSubgoals::new(seed, n, graph.limits.n_subgoals)),
            Box::new(SumMixer),
        ),
        PolicyKind::Gmah => {
            let path: String = setup.params.require("checkpoint")?;
            let pipeline = gmah::load_pipeline(std::path::Path::new(&path), &graph.limits)?;
            // The schedule the high level was trained with, not the random policy's.
            schedule = gmah::schedule_of(&pipeline);
            (
                Box::new(gmah::GmahSubgoals::new(pipeline.clone(), seed)),
                Box::new(gmah::GmahMixer::new(pipeline)),
            )
        }
    };
    anyhow::ensure!(schedule.max_interval >= 1, "subgoal_interval must be >= 1");

    let mut node = RosNode::start(setup)?;
    {
        use gmah_nodes::param_server::Value;
        let p = &node.params;
        p.declare(
            "seed",
            Value::Integer(seed as i64),
            "seed of the high-level policies' sampling",
            Some((0.0, i64::MAX as f64)),
            false,
        );
        p.declare(
            "policy",
            Value::String(format!("{kind:?}").to_lowercase()),
            "high-level policy and mixer: random or gmah (with `checkpoint`)",
            None,
            false,
        );
        p.declare(
            "subgoal_interval",
            Value::Integer(i64::from(schedule.max_interval)),
            "C: steps after which a subgoal is replaced (the checkpoint's when policy is gmah)",
            Some((1.0, f64::from(u32::MAX))),
            false,
        );
        p.declare(
            "adaptive",
            Value::Bool(schedule.adaptive),
            "the adaptive trigger (paper Algorithm 1) replaces subgoals",
            None,
            false,
        );
    }
    let (tx, mut inbox) = mpsc::unbounded_channel();
    let mut commands: Vec<(String, Publisher<SubgoalCommand>)> = Vec::with_capacity(n);
    let mut obs_topics = Vec::with_capacity(n);
    let mut status_topics = Vec::with_capacity(n);
    for i in 0..n {
        let agent = i as u8;
        let prefix = &graph.robot_prefix;
        obs_topics.push(node.subscribe(
            &topics::robot_topic(prefix, i, topics::OBSERVATION),
            lockstep_qos(),
            tx.clone(),
            move |r| Inbound::Observation(agent, r),
        )?);
        status_topics.push(node.subscribe(
            &topics::robot_topic(prefix, i, topics::SUBGOAL_STATUS),
            lockstep_qos(),
            tx.clone(),
            move |r| Inbound::Status(agent, r),
        )?);
        let cmd_topic = topics::robot_topic(prefix, i, topics::SUBGOAL);
        commands.push((
            cmd_topic.clone(),
            node.publisher(&cmd_topic, lockstep_qos())?,
        ));
    }
    node.subscribe(topics::STATE, lockstep_qos(), tx, Inbound::State)?;
    let q_pub: Publisher<JointGoalValue> = node.publisher(topics::Q_TOT, tools_qos())?;
    let mut q_readers = ReaderWatch::new(node.setup.topic(topics::Q_TOT));
    node.log.info(&format!(
        "coordinator for {n} robots ({kind:?} policy, seed {seed}, C = {}, adaptive {})",
        schedule.max_interval, schedule.adaptive
    ));

    let mut core = CoordinatorCore::new(graph.limits, schedule);
    let mut counters = Counters::default();
    // The time of every core call, summed per step (decision_stats).
    let mut timer = StepTimer::default();
    let signal = loop {
        let msg = tokio::select! {
            signal = shutdown.recv() => break signal,
            msg = inbox.recv() => msg,
        };
        let started = Instant::now();
        let mut stamp = None;
        let (topic, result) = match msg {
            None => bail!("the subscription readers stopped"),
            Some(Inbound::Observation(i, r)) => (
                &obs_topics[usize::from(i)],
                r.map_err(Rejection::Malformed).and_then(|(m, _)| {
                    stamp = Some(Stamp::new(m.episode, m.step));
                    step_trace::mark(Event::CoordObs, i, Stamp::new(m.episode, m.step));
                    core.on_observation(i, &m, policy.as_mut())
                }),
            ),
            Some(Inbound::Status(i, r)) => (
                &status_topics[usize::from(i)],
                r.map_err(Rejection::Malformed).and_then(|(m, _)| {
                    stamp = Some(Stamp::new(m.episode, m.step));
                    step_trace::mark(Event::CoordStatus, i, Stamp::new(m.episode, m.step));
                    core.on_status(i, &m, policy.as_mut())
                }),
            ),
            Some(Inbound::State(r)) => (
                &topics::STATE.to_string(),
                r.map_err(Rejection::Malformed).and_then(|(m, _)| {
                    stamp = Some(Stamp::new(m.episode, m.step));
                    core.on_state(&m).map(|()| None)
                }),
            ),
        };
        let mut decided = started.elapsed();
        let made_command = matches!(result, Ok(Some(_)));
        match result {
            Err(r) => {
                counters.rejected += 1;
                node.log.warn(&format!(
                    "rejected a sample on {topic} ({}): {r} [rejected total: {}]",
                    r.kind(),
                    counters.rejected
                ));
            }
            Ok(Some(cmd)) => {
                if let Some(reason) = SubgoalReason::from_code(cmd.reason) {
                    counters.commands[usize::from(reason.code())] += 1;
                }
                let (topic, publisher) = &commands[usize::from(cmd.agent_id)];
                let (agent, cmd_stamp) = (cmd.agent_id, Stamp::new(cmd.episode, cmd.step));
                step_trace::mark(Event::CoordDecided, agent, cmd_stamp);
                publish(publisher, topic, cmd);
                step_trace::mark(Event::CoordCommand, agent, cmd_stamp);
            }
            Ok(None) => {}
        }
        let mixing = Instant::now();
        let joint = core.joint_value(mixer.as_mut());
        decided += mixing.elapsed();
        if let Some(stamp) = stamp {
            timer.add(stamp, decided, made_command);
        }
        // A tools topic: written only when someone reads it (or the node records), so a run
        // without viewers does not pay the write and the DDS thread's wake-up (issue 18).
        if let Some(joint) = joint {
            if gmah_nodes::tap::is_on() || q_readers.has_readers(&node) {
                publish(&q_pub, topics::Q_TOT, joint);
            }
        }
    };
    timer.flush();
    if let Err(e) = step_trace::write_at_exit("coordinator") {
        node.log.warn(&format!("the step trace is lost: {e:#}"));
    }
    if let Err(e) =
        decision_stats::write_at_exit(Role::Coordinator, "coordinator", &timer.histogram)
    {
        node.log
            .warn(&format!("the decision times are lost: {e:#}"));
    }
    let summary: Vec<String> = SubgoalReason::ALL
        .iter()
        .map(|r| {
            format!(
                "{} {}",
                r.as_str(),
                counters.commands[usize::from(r.code())]
            )
        })
        .collect();
    node.log.info(&format!(
        "{signal}: shutting down; commands: {}; rejected {}",
        summary.join(", "),
        counters.rejected
    ));
    drop(commands);
    drop(q_pub);
    node.shutdown().await;
    Ok(())
}
