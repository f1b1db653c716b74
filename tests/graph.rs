//! Multi-process tests of the node graph (SPEC 4.4): each test re-runs itself inside a private
//! network namespace (loopback with multicast, nothing leaves the machine) on its own
//! ROS_DOMAIN_ID, starts the graph with `gmah-launch`, and ends every process it started by
//! process group. The tests serialise themselves (one graph at a time on the 2 cores).
//!
//! The binaries must be built first: `cargo build --release --workspace --bins`.

#[path = "support/launch_harness.rs"]
mod harness;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use harness::{assert_no_errors, assert_no_panics, in_netns, repo, Launch};

use gmah_env::trash_grid::TrashGridConfig;
use gmah_msgs::{Action, Observation, RosMessage, SubgoalCommand, SubgoalReason, SubgoalStatus};
use gmah_nodes::policy::{RandomRobot, RandomSubgoals, RobotPolicy, Schedule};
use gmah_nodes::reference::run_episode;
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use serde_json::Value;

fn timeouts_of(episode: &Value, robot: usize) -> u64 {
    episode["action_timeouts_per_robot"][robot]
        .as_u64()
        .expect("per-robot timeouts")
}

#[test]
fn full_launch_completes_episodes_and_matches_in_process() {
    if !in_netns(
        "full_launch_completes_episodes_and_matches_in_process",
        31,
        Duration::from_secs(90),
    ) {
        return;
    }
    let seed = 11u64;
    let mut launch = Launch::start(&[
        "--episodes",
        "3",
        "--seed",
        "11",
        "--timeout",
        "60",
        "policy:=random",
        // Generous timeouts: any timeout would change the actions and is itself a failure here.
        "action_timeout_ms:=10000",
        "subgoal_timeout_ms:=5000",
    ]);
    let episodes: Vec<Value> = (0..3)
        .map(|_| launch.next_episode(Duration::from_secs(40)))
        .collect();
    let code = launch.wait(Duration::from_secs(20));
    let log = launch.log_lines();
    assert_eq!(
        code,
        0,
        "gmah-launch failed; log tail:\n{}",
        launch.log_tail(40)
    );
    assert_no_panics(&log);
    assert_no_errors(&log);
    let summary = launch.summary_line();
    for key in [
        "trash_delivered",
        "team_return",
        "full_clear_rate",
        "steps_per_s",
        "action_timeouts",
    ] {
        assert!(
            summary.get(key).is_some(),
            "summary lacks `{key}`: {summary}"
        );
    }
    assert_eq!(summary["episodes"], 3);
    assert_eq!(summary["action_timeouts"], 0);

    // The in-process evaluation of the same policies and seeds.
    let config = TrashGridConfig::default();
    let mut robots: Vec<Box<dyn RobotPolicy>> = (0..3)
        .map(|i| Box::new(RandomRobot::new(seed, i, 6)) as Box<dyn RobotPolicy>)
        .collect();
    let mut high = RandomSubgoals::new(seed, 3, 4);
    for ep in &episodes {
        let e = ep["episode"].as_u64().expect("episode") as u32;
        let want = run_episode(
            &config,
            seed,
            e,
            &Schedule::default(),
            &mut robots,
            &mut high,
        )
        .expect("in-process episode");
        assert_eq!(ep["seed"].as_u64(), Some(want.seed));
        assert_eq!(
            ep["steps"].as_u64(),
            Some(u64::from(want.steps)),
            "episode {e}: {ep}"
        );
        assert_eq!(
            ep["action_hash"].as_str(),
            Some(format!("{:016x}", want.action_hash).as_str()),
            "episode {e}: different actions"
        );
        assert_eq!(
            ep["trash_delivered"].as_u64(),
            Some(u64::from(want.trash_delivered))
        );
        assert_eq!(ep["collisions"].as_u64(), Some(u64::from(want.collisions)));
        assert_eq!(
            ep["team_return"].as_f64().map(|v| v as f32),
            Some(want.team_return)
        );
        let returns: Vec<f32> = ep["agent_returns"]
            .as_array()
            .expect("agent returns")
            .iter()
            .map(|v| v.as_f64().expect("number") as f32)
            .collect();
        assert_eq!(returns, want.agent_returns);
        assert_eq!(ep["action_timeouts"], 0);
        assert_eq!(ep["rejected_messages"], 0);
    }
}

#[test]
fn robots_subscribe_only_to_their_own_topics() {
    if !in_netns(
        "robots_subscribe_only_to_their_own_topics",
        32,
        Duration::from_secs(60),
    ) {
        return;
    }
    let launch = Launch::start(&["--episodes", "0", "--timeout", "40", "policy:=random"]);
    launch.next_episode(Duration::from_secs(30));
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("tokio runtime");
    let expected: Vec<String> = [
        "/sim",
        "/coordinator",
        "/robot_0/robot",
        "/robot_1/robot",
        "/robot_2/robot",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let graph = runtime.block_on(discover_graph(&expected, Duration::from_secs(10)));
    for i in 0..3 {
        let fqn = format!("/robot_{i}/robot");
        let (readers, writers) = graph
            .get(&fqn)
            .unwrap_or_else(|| panic!("{fqn} not discovered; saw {:?}", graph.keys()));
        let user = |topics: &Vec<String>| -> Vec<String> {
            let mut t: Vec<String> = topics
                .iter()
                .filter(|t| {
                    t.starts_with("rt/")
                        && !["rt/rosout", "rt/parameter_events", "rt/clock"].contains(&t.as_str())
                })
                .cloned()
                .collect();
            t.sort();
            t.dedup();
            t
        };
        assert_eq!(
            user(readers),
            vec![
                format!("rt/robot_{i}/observation"),
                format!("rt/robot_{i}/subgoal")
            ],
            "{fqn} reads other topics than its own"
        );
        assert_eq!(
            user(writers),
            vec![
                format!("rt/robot_{i}/action"),
                format!("rt/robot_{i}/subgoal_status")
            ],
            "{fqn} writes other topics than its own"
        );
    }
    // The coordinator sees every robot's observation and status, and the state.
    let (readers, _) = graph.get("/coordinator").expect("coordinator discovered");
    for topic in [
        "rt/sim/state",
        "rt/robot_0/observation",
        "rt/robot_2/subgoal_status",
    ] {
        assert!(
            readers.iter().any(|t| t == topic),
            "coordinator does not read {topic}"
        );
    }
    let (code, log) = launch.interrupt(Duration::from_secs(20));
    assert_eq!(code, 130, "Ctrl-C should stop the launch with 130");
    assert_no_panics(&log);
}

/// Node name -> (topics it reads, topics it writes), from DDS discovery (SEDP endpoints grouped
/// by participant) and ROS 2's `ros_discovery_info` topic (participant -> node names), which is
/// what `ros2 node info` reads.
async fn discover_graph(
    expected: &[String],
    within: Duration,
) -> std::collections::BTreeMap<String, (Vec<String>, Vec<String>)> {
    use ros2_client::entities_info::ParticipantEntitiesInfo;
    use ros2_client::qos::{Durability, History};
    use ros2_client::{MessageTypeName, NodeName, NodeOptions, QosProfile};
    type Graph = std::collections::BTreeMap<String, (Vec<String>, Vec<String>)>;
    let domain = gmah_nodes::transport::domain_id_from_env().expect("ROS_DOMAIN_ID");
    let context = gmah_nodes::transport::make_context(
        domain,
        &gmah_nodes::transport::NetworkScope::Localhost,
    )
    .expect("test participant");
    let mut node = context
        .new_node(
            NodeName::new("/", "graph_probe").expect("name"),
            NodeOptions::new().enable_rosout(false),
        )
        .expect("probe node");
    let qos = QosProfile::publisher_default()
        .durability(Durability::TransientLocal)
        .history(History::KeepLast { depth: 1 });
    let topic = context
        .create_topic(
            "ros_discovery_info".to_string(),
            MessageTypeName::new("rmw_dds_common", "ParticipantEntitiesInfo"),
            &qos,
        )
        .expect("ros_discovery_info topic");
    let infos = node
        .create_subscription::<ParticipantEntitiesInfo>(&topic, Some(qos))
        .expect("ros_discovery_info reader");
    let prefix_of = |gid: ros2_client::Gid| {
        let mut p = [0u8; 12];
        p.copy_from_slice(&gid.as_bytes()[..12]);
        p
    };
    let mut participants: std::collections::BTreeMap<[u8; 12], Vec<String>> = Default::default();
    let start = Instant::now();
    loop {
        while let Ok(Some((info, _))) = infos.take() {
            participants.insert(
                prefix_of(info.gid()),
                info.nodes()
                    .iter()
                    .map(|n| n.fully_qualified_name())
                    .collect(),
            );
        }
        let dp = context.domain_participant();
        let mut graph = Graph::new();
        for r in dp.discovered_readers() {
            let p = prefix_of(r.reader_proxy.remote_reader_guid.into());
            for name in participants.get(&p).into_iter().flatten() {
                graph
                    .entry(name.clone())
                    .or_default()
                    .0
                    .push(r.subscription_topic_data.topic_name.clone());
            }
        }
        for w in dp.discovered_writers() {
            let p = prefix_of(w.writer_proxy.remote_writer_guid.into());
            for name in participants.get(&p).into_iter().flatten() {
                graph
                    .entry(name.clone())
                    .or_default()
                    .1
                    .push(w.publication_topic_data.topic_name.clone());
            }
        }
        if expected.iter().all(|n| graph.contains_key(n)) || start.elapsed() > within {
            return graph;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

#[test]
fn killed_robot_times_out_and_rejoins_when_respawned() {
    if !in_netns(
        "killed_robot_times_out_and_rejoins_when_respawned",
        33,
        Duration::from_secs(90),
    ) {
        return;
    }
    let launch = Launch::start(&[
        "--episodes",
        "0",
        "--timeout",
        "70",
        "action_timeout_ms:=100",
        "subgoal_timeout_ms:=30",
        "policy:=random",
    ]);
    launch.next_episode(Duration::from_secs(30));
    // robot_node-4 is robot 1 (the launch file's 4th node).
    let pid = launch.pid_of("robot_node-4", 1);
    kill(Pid::from_raw(pid), Signal::SIGKILL).expect("kill robot 1");
    // The sim times robot 1 out and goes on.
    let start = Instant::now();
    loop {
        let ep = launch.next_episode(Duration::from_secs(20));
        if timeouts_of(&ep, 1) > 0 {
            assert!(ep["steps"].as_u64().expect("steps") > 0);
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "robot 1 never timed out"
        );
    }
    launch.wait_log(
        "[launch]: [robot_node-4]: respawning",
        1,
        Duration::from_secs(10),
    );
    launch.pid_of("robot_node-4", 2);
    // Respawned, it acts again: an episode where every robot answered every step.
    let start = Instant::now();
    loop {
        let ep = launch.next_episode(Duration::from_secs(30));
        if timeouts_of(&ep, 1) == 0 {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(40),
            "robot 1 never rejoined: {ep}"
        );
    }
    let (code, log) = launch.interrupt(Duration::from_secs(20));
    assert_eq!(code, 130);
    assert_no_panics(&log);
    assert!(log
        .iter()
        .any(|l| l.contains("action timeout: no action from robot 1")));
}

#[test]
fn killed_coordinator_robots_go_on_with_their_subgoals() {
    if !in_netns(
        "killed_coordinator_robots_go_on_with_their_subgoals",
        34,
        Duration::from_secs(90),
    ) {
        return;
    }
    let launch = Launch::start(&[
        "--episodes",
        "0",
        "--timeout",
        "70",
        "action_timeout_ms:=2000",
        "subgoal_timeout_ms:=5",
        "policy:=random",
    ]);
    launch.next_episode(Duration::from_secs(30));
    let pid = launch.pid_of("coordinator_node-2", 1);
    kill(Pid::from_raw(pid), Signal::SIGKILL).expect("kill the coordinator");
    launch.wait_log(
        "[launch]: [coordinator_node-2]: process has died",
        1,
        Duration::from_secs(10),
    );
    // Two whole episodes after the kill, every robot acting at every step on its own.
    let died_at = launch.log_lines().len();
    let mut full = 0;
    let start = Instant::now();
    while full < 2 {
        let ep = launch.next_episode(Duration::from_secs(30));
        assert_eq!(
            ep["action_timeouts"], 0,
            "a robot stopped acting without its coordinator: {ep}"
        );
        full += 1;
        assert!(start.elapsed() < Duration::from_secs(50));
    }
    let (code, log) = launch.interrupt(Duration::from_secs(20));
    assert_eq!(code, 130);
    assert_no_panics(&log);
    // The robots noticed: whole episodes of subgoal timeouts, no commands.
    let silent = log[died_at..]
        .iter()
        .filter(|l| l.contains("episode") && l.contains(" 0 commands, 128 subgoal timeouts"))
        .count();
    assert!(
        silent >= 3,
        "expected robots to report episodes without commands:\n{}",
        log[died_at..].join("\n")
    );
}

/// A sample whose bytes are not the type the topic says (a 1-byte struct on an Action topic).
#[derive(serde::Serialize, serde::Deserialize, Debug, Clone)]
struct Garbage {
    byte: u8,
}

#[test]
fn injected_malformed_and_out_of_range_samples_are_rejected() {
    if !in_netns(
        "injected_malformed_and_out_of_range_samples_are_rejected",
        35,
        Duration::from_secs(90),
    ) {
        return;
    }
    let launch = Launch::start(&["--episodes", "0", "--timeout", "60", "policy:=random"]);
    launch.next_episode(Duration::from_secs(30));
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("tokio runtime");
    runtime.block_on(inject());
    // The graph runs on, and the sim's episode stats count what it rejected.
    // (Episodes reported before the injection may still be queued: read on until the count
    // shows up, or a few more episodes have passed.)
    let mut rejected = 0;
    let start = Instant::now();
    while rejected < 4 && start.elapsed() < Duration::from_secs(15) {
        let ep = launch.next_episode(Duration::from_secs(20));
        rejected += ep["rejected_messages"].as_u64().expect("rejected count");
    }
    assert_eq!(
        rejected, 4,
        "the sim's episode stats count {rejected} rejections, expected 4"
    );
    launch.next_episode(Duration::from_secs(20));
    let (code, log) = launch.interrupt(Duration::from_secs(20));
    assert_eq!(code, 130);
    assert_no_panics(&log);
    let has = |topic: &str, kind: &str| {
        log.iter()
            .any(|l| l.contains(&format!("rejected a sample on {topic} ({kind})")))
    };
    // The sim: unknown agent, out-of-range action, a future step, undecodable bytes.
    for kind in [
        "unknown_agent",
        "action_out_of_range",
        "future",
        "malformed",
    ] {
        assert!(
            has("/robot_0/action", kind),
            "sim did not reject `{kind}` on /robot_0/action"
        );
    }
    // Robot 1: out-of-range subgoal, another robot's command, an unknown reason, garbage.
    for kind in [
        "subgoal_out_of_range",
        "agent_mismatch",
        "unknown_reason",
        "malformed",
    ] {
        assert!(
            has("/robot_1/subgoal", kind),
            "robot 1 did not reject `{kind}`"
        );
    }
    // Robot 2 and the coordinator: an observation of the wrong length.
    assert!(has("/robot_2/observation", "wrong_length"));
    // The coordinator: a status with an out-of-range subgoal.
    assert!(has("/robot_0/subgoal_status", "subgoal_out_of_range"));
}

async fn inject() {
    use gmah_nodes::node::{NodeSetup, RosNode};
    use gmah_nodes::transport::lockstep_qos;
    let setup = NodeSetup {
        args: Default::default(),
        namespace: "/".into(),
        name: "injector".into(),
        params: Default::default(),
        domain: gmah_nodes::transport::domain_id_from_env().expect("ROS_DOMAIN_ID"),
    };
    let mut node = RosNode::start(setup).expect("injector node");
    let action = node
        .publisher::<Action>("/robot_0/action", lockstep_qos())
        .expect("pub");
    let action_garbage = node
        .publisher_as::<Garbage>("/robot_0/action", Action::NAME, lockstep_qos())
        .expect("pub");
    let command = node
        .publisher::<SubgoalCommand>("/robot_1/subgoal", lockstep_qos())
        .expect("pub");
    let command_garbage = node
        .publisher_as::<Garbage>("/robot_1/subgoal", SubgoalCommand::NAME, lockstep_qos())
        .expect("pub");
    let observation = node
        .publisher::<Observation>("/robot_2/observation", lockstep_qos())
        .expect("pub");
    let status = node
        .publisher::<SubgoalStatus>("/robot_0/subgoal_status", lockstep_qos())
        .expect("pub");
    // Wait until every reader is matched, then a little more (SPEC 4.4).
    let start = Instant::now();
    while [
        node.subscription_count(&action),
        node.subscription_count(&command),
        node.subscription_count(&observation),
        node.subscription_count(&status),
    ]
    .contains(&0)
    {
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "the graph's readers never matched the injector"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    let bad_actions = [
        Action {
            episode: 0,
            step: 0,
            agent_id: 7,
            action: 0,
        },
        Action {
            episode: 0,
            step: 0,
            agent_id: 0,
            action: 99,
        },
        Action {
            episode: 1_000_000,
            step: 5,
            agent_id: 0,
            action: 1,
        },
    ];
    for a in bad_actions {
        action.publish(a).expect("publish");
    }
    action_garbage
        .publish(Garbage { byte: 1 })
        .expect("publish");
    let cmd = |agent_id, subgoal, reason| SubgoalCommand {
        episode: 1_000_000,
        step: 0,
        agent_id,
        subgoal,
        reason,
    };
    for c in [
        cmd(1, 9, SubgoalReason::Initial.code()),
        cmd(2, 0, SubgoalReason::Initial.code()),
        cmd(1, 0, 77),
    ] {
        command.publish(c).expect("publish");
    }
    command_garbage
        .publish(Garbage { byte: 2 })
        .expect("publish");
    observation
        .publish(Observation {
            episode: 1_000_000,
            agent_id: 2,
            obs: vec![0.0; 3],
            ..Default::default()
        })
        .expect("publish");
    status
        .publish(SubgoalStatus {
            episode: 1_000_000,
            agent_id: 0,
            subgoal: 42,
            ..Default::default()
        })
        .expect("publish");
    tokio::time::sleep(Duration::from_millis(500)).await;
    drop((
        action,
        action_garbage,
        command,
        command_garbage,
        observation,
        status,
    ));
    node.shutdown().await;
}

#[test]
fn failing_required_node_fails_the_launch() {
    if !in_netns(
        "failing_required_node_fails_the_launch",
        36,
        Duration::from_secs(60),
    ) {
        return;
    }
    // A negative timeout is refused by the sim at start-up: the required node fails, the
    // launcher stops the others and exits 1.
    let mut launch = Launch::start(&[
        "--episodes",
        "1",
        "--timeout",
        "30",
        "action_timeout_ms:=-5",
    ]);
    let code = launch.wait(Duration::from_secs(30));
    let log = launch.log_lines();
    assert_eq!(code, 1, "log:\n{}", log.join("\n"));
    assert!(log
        .iter()
        .any(|l| l.contains("action_timeout_ms") && l.contains("out of range")));
    assert!(log.iter().any(|l| l.contains("a required node failed")));
    assert_no_panics(&log);
}

/// The committed GMAH pipeline the default launch runs with `policy:=gmah`.
fn gmah_checkpoint() -> PathBuf {
    let path = repo().join("checkpoints/gmah_trash");
    assert!(
        path.join("low/meta.json").is_file(),
        "{} is missing: the GMAH-on-Trash-Grid checkpoints (gmah-train trash pipeline) must be committed",
        path.display()
    );
    path
}

#[test]
fn gmah_graph_reproduces_the_in_process_team_evaluator() {
    let checkpoint = gmah_checkpoint();
    if !in_netns(
        "gmah_graph_reproduces_the_in_process_team_evaluator",
        37,
        Duration::from_secs(120),
    ) {
        return;
    }
    use gmah_env::ParallelEnv;
    use gmah_nodes::lockstep::ActionDigest;
    use gmah_trainer::gmah::trash::deploy::{Pipeline, TeamEvaluator};
    let seed = 3u64;
    let cp = format!("checkpoint:={}", checkpoint.display());
    let mut launch = Launch::start(&[
        "--episodes",
        "3",
        "--seed",
        "3",
        "--timeout",
        "90",
        "policy:=gmah",
        &cp,
        "action_timeout_ms:=10000",
        "subgoal_timeout_ms:=5000",
    ]);
    let episodes: Vec<Value> = (0..3)
        .map(|_| launch.next_episode(Duration::from_secs(60)))
        .collect();
    let code = launch.wait(Duration::from_secs(30));
    assert_eq!(code, 0, "log tail:\n{}", launch.log_tail(40));
    assert_no_panics(&launch.log_lines());
    assert_no_errors(&launch.log_lines());

    // The nodes' decision times made it into the summary (issue 18): present, positive, ordered,
    // and counted once per robot and step (no robot was respawned here). No timed bound.
    let summary = launch.summary_line();
    let steps: u64 = episodes
        .iter()
        .map(|e| e["steps"].as_u64().expect("steps"))
        .sum();
    let field = |k: &str| {
        summary[k]
            .as_f64()
            .unwrap_or_else(|| panic!("summary lacks a number `{k}`: {summary}"))
    };
    let (median, p99) = (
        field("robot_decision_us_median"),
        field("robot_decision_us_p99"),
    );
    assert!(
        median > 0.0 && median.is_finite() && p99 >= median,
        "{summary}"
    );
    let coordinator = field("coordinator_decision_us_median");
    assert!(coordinator > 0.0 && coordinator.is_finite(), "{summary}");
    assert_eq!(
        summary["robot_decision_count"].as_u64(),
        Some(3 * steps),
        "{summary}"
    );
    assert_eq!(
        summary["coordinator_decision_count"].as_u64(),
        Some(steps),
        "{summary}"
    );

    let pipeline = Pipeline::load(&checkpoint).expect("load the pipeline");
    let team = TeamEvaluator::new(&pipeline, pipeline.default_mode(seed));
    let mut env = gmah_env::trash_grid::TrashGrid::new(pipeline.env.clone()).expect("env");
    for ep in &episodes {
        let e = ep["episode"].as_u64().expect("episode");
        env.reset_in_place(seed + e);
        let mut trace = Vec::new();
        let want = team
            .run_episode(&mut env, e, Some(&mut trace))
            .expect("in-process episode");
        let mut digest = ActionDigest::default();
        for step in &trace {
            digest.push(step.t - 1, &step.actions);
        }
        assert_eq!(
            ep["action_hash"].as_str(),
            Some(format!("{:016x}", digest.value()).as_str()),
            "episode {e}: the graph took other actions than the in-process team"
        );
        assert_eq!(ep["steps"].as_u64(), Some(u64::from(want.length)));
        assert_eq!(
            ep["trash_delivered"].as_u64(),
            Some(u64::from(want.delivered))
        );
        assert_eq!(ep["collisions"].as_u64(), Some(u64::from(want.collisions)));
        assert_eq!(ep["full_clear"].as_bool(), Some(want.cleared));
        let got = ep["team_return"].as_f64().expect("return");
        // Same rewards, summed per agent (f32) in the graph and per step (f64) in-process.
        assert!(
            (got - want.team_return).abs() < 1e-3,
            "episode {e}: {got} vs {}",
            want.team_return
        );
        assert_eq!(ep["action_timeouts"], 0);
    }
}

/// `scripts/rtps_census.py` listening on this namespace's loopback; ended (SIGTERM, then its
/// JSON read) by [`Census::finish`], or killed by pid if the test fails first.
struct Census {
    child: std::process::Child,
}

impl Census {
    fn start() -> Census {
        use std::io::{BufRead, BufReader};
        use std::process::{Command, Stdio};
        let mut child = Command::new("python3")
            .arg(repo().join("scripts/rtps_census.py"))
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start python3 scripts/rtps_census.py");
        // It says so on stderr once its raw socket is bound: only then may the graph start.
        let mut line = String::new();
        BufReader::new(child.stderr.take().expect("piped stderr"))
            .read_line(&mut line)
            .expect("read the census' first line");
        assert!(line.contains("listening"), "rtps_census.py: {line}");
        Census { child }
    }

    fn finish(mut self) -> Value {
        use std::io::Read;
        let pid = Pid::from_raw(self.child.id() as i32);
        kill(pid, Signal::SIGTERM).expect("stop the census");
        let mut out = String::new();
        self.child
            .stdout
            .take()
            .expect("piped stdout")
            .read_to_string(&mut out)
            .expect("read the census");
        let status = self.child.wait().expect("wait for the census");
        assert!(status.success(), "rtps_census.py: {status}");
        serde_json::from_str(&out).unwrap_or_else(|e| panic!("census output `{out}`: {e}"))
    }
}

impl Drop for Census {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// The lockstep's packet budget (issue 18, nodes/README.md "Where the CPU goes"): every sample of
/// SPEC 4.2's graph is one datagram, 16 a step (the state and 3 observations, each observation
/// to its robot and to the coordinator: 7; 3 statuses, 3 commands, 3 actions), and readers do not
/// answer each sample with an ACKNACK (the final-flag heartbeat patch, vendor/rustdds/PATCHES.md).
/// Counts, not times: what a regression of either would change by ~13 datagrams a step.
#[test]
fn each_lockstep_sample_is_one_datagram_and_draws_no_acknack() {
    if !in_netns(
        "each_lockstep_sample_is_one_datagram_and_draws_no_acknack",
        38,
        Duration::from_secs(90),
    ) {
        return;
    }
    let census = Census::start();
    let mut launch = Launch::start(&[
        "--episodes",
        "2",
        "--seed",
        "5",
        "--timeout",
        "60",
        "policy:=random",
        "action_timeout_ms:=10000",
        "subgoal_timeout_ms:=5000",
    ]);
    let steps: u64 = (0..2)
        .map(|_| {
            launch.next_episode(Duration::from_secs(40))["steps"]
                .as_u64()
                .expect("steps")
        })
        .sum();
    let code = launch.wait(Duration::from_secs(20));
    assert_eq!(code, 0, "log tail:\n{}", launch.log_tail(40));
    assert_no_panics(&launch.log_lines());
    // The last samples' datagrams are on loopback before the launcher has its summary.
    let census = census.finish();
    // A random team never clears the grid: both episodes are the 128-step limit, so the counts
    // below are per full-length step.
    assert_eq!(steps, 256, "{census}");
    let user_data = census["user_data_datagrams"]
        .as_u64()
        .expect("user_data_datagrams");
    let per_step = user_data as f64 / steps as f64;
    // About 16: at least 15 (the census saw the graph; a writer's repairs may share a datagram),
    // at most 16 plus what start-up sends (the map, parameter and /rosout histories, ~0.3 a step
    // over 2 episodes), episode stats and the odd repair. A second datagram per sample would
    // make it ~32.
    assert!(
        (15.0..=17.0).contains(&per_step),
        "{user_data} user DATA datagrams in {steps} steps ({per_step:.2} a step): {census}"
    );
    // The readers still answer the periodic heartbeats (every 100 ms per writer with
    // unacknowledged data, many of them at start-up in so short a run): 3% of the user DATA
    // datagrams measured (133 of 4,179 at most). Without the final flag every reliable sample
    // draws one: measured 4,302 ACKNACKs for 4,060 user DATA datagrams.
    let acknacks: u64 = census["by_kind"]
        .as_object()
        .expect("by_kind")
        .iter()
        .filter(|(kind, _)| kind.contains("ACKNACK:user"))
        .map(|(_, n)| n.as_u64().expect("a count"))
        .sum();
    assert!(
        (acknacks as f64) < 0.25 * user_data as f64,
        "{acknacks} user ACKNACKs for {user_data} user DATA datagrams: {census}"
    );
}

/// The voluntary context switches (sleeps) of the thread of process `pid` named `name`.
fn sleeps_of_thread(pid: i32, name: &str) -> u64 {
    let tasks = std::fs::read_dir(format!("/proc/{pid}/task")).expect("the process's threads");
    for task in tasks.map_while(Result::ok) {
        let path = task.path();
        let comm = std::fs::read_to_string(path.join("comm")).unwrap_or_default();
        if comm.trim_end() != name {
            continue;
        }
        let status = std::fs::read_to_string(path.join("status")).expect("thread status");
        return status
            .lines()
            .find_map(|l| l.strip_prefix("voluntary_ctxt_switches:"))
            .and_then(|v| v.trim().parse().ok())
            .expect("voluntary_ctxt_switches in the thread's status");
    }
    panic!("process {pid} has no thread named {name}");
}

/// Issue 18: a robot's RustDDS thread wakes to receive (its observation and its command each
/// step), not to send. Its status and action leave from the node's own thread (the vendored
/// RustDDS's direct send, `vendor/rustdds/PATCHES.md`); through the event loop each write woke
/// that thread too, four wake-ups a step instead of two. A count of sleeps, not a time.
#[test]
fn a_robots_dds_thread_wakes_only_to_receive() {
    if !in_netns(
        "a_robots_dds_thread_wakes_only_to_receive",
        39,
        Duration::from_secs(120),
    ) {
        return;
    }
    let mut launch = Launch::start(&[
        "--episodes",
        "8",
        "--seed",
        "7",
        "--timeout",
        "90",
        "policy:=random",
        "action_timeout_ms:=10000",
        "subgoal_timeout_ms:=5000",
    ]);
    let robot = launch.pid_of("robot_node-3", 1);
    const DDS_THREAD: &str = "RustDDS Partici"; // "RustDDS Participant thread", cut to 15 bytes
    launch.next_episode(Duration::from_secs(60));
    let before = sleeps_of_thread(robot, DDS_THREAD);
    let steps: u64 = (1..7)
        .map(|_| {
            launch.next_episode(Duration::from_secs(60))["steps"]
                .as_u64()
                .expect("steps")
        })
        .sum();
    let sleeps = sleeps_of_thread(robot, DDS_THREAD) - before;
    launch.next_episode(Duration::from_secs(60));
    let code = launch.wait(Duration::from_secs(20));
    assert_eq!(code, 0, "log tail:\n{}", launch.log_tail(40));
    assert_no_panics(&launch.log_lines());
    // A random team never clears the grid: 6 episodes of 128 steps.
    assert_eq!(steps, 768);
    let per_step = sleeps as f64 / steps as f64;
    eprintln!("robot_node-3's DDS thread: {sleeps} sleeps in {steps} steps ({per_step:.2} a step)");
    assert!(
        per_step < 3.0,
        "the robot's DDS thread slept {per_step:.2} times a step: it wakes to send again"
    );
}
