//! The vendored RustDDS keeps only a writer's History depth when no reader is matched
//! (`vendor/rustdds/PATCHES.md`, "History of a writer nobody reads"). Upstream counted nothing
//! as acknowledged then and kept every sample up to its 8192-sample backstop: each node's
//! `rt/rosout` and the sim's `/sim/map`, one sample an episode, grew the processes by ~1.5 KB
//! an episode in the soak (nodes/README.md, "Soak"). Observable from outside as DDS semantics:
//! a TRANSIENT_LOCAL reader that joins late gets the writer's last `depth` samples, not all of
//! them. Runs in its own network namespace on its own ROS_DOMAIN_ID (SPEC 4.4).

#[path = "support/launch_harness.rs"]
mod harness;

use std::time::{Duration, Instant};

use gmah_msgs::Action;
use gmah_nodes::node::{NodeSetup, RosNode};
use harness::in_netns;
use ros2_client::qos::{Durability, History, WhenFull};
use ros2_client::QosProfile;

/// RustDDS cleans a writer's history every 6 s (`Writer::cache_cleaning_period`).
const CLEANING: Duration = Duration::from_secs(7);

fn node(name: &str) -> RosNode {
    RosNode::start(NodeSetup {
        args: Default::default(),
        namespace: "/".into(),
        name: name.into(),
        params: Default::default(),
        domain: gmah_nodes::transport::domain_id_from_env().expect("ROS_DOMAIN_ID"),
    })
    .expect("a node")
}

fn transient_local(history: History) -> QosProfile {
    QosProfile::publisher_default()
        .reliability_reliable(WhenFull::Wait(Duration::from_millis(200)))
        .durability(Durability::TransientLocal)
        .history(history)
}

#[test]
fn a_late_reader_of_a_writer_nobody_read_gets_only_its_history_depth() {
    if !in_netns(
        "a_late_reader_of_a_writer_nobody_read_gets_only_its_history_depth",
        40,
        Duration::from_secs(60),
    ) {
        return;
    }
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("tokio runtime");
    runtime.block_on(async {
        const TOPIC: &str = "/history_probe";
        const WRITTEN: u32 = 50;
        const DEPTH: usize = 3;
        let mut writer_node = node("history_writer");
        let writer = writer_node
            .publisher::<Action>(TOPIC, transient_local(History::KeepLast { depth: DEPTH }))
            .expect("publisher");
        for step in 0..WRITTEN {
            let sample = Action {
                episode: 0,
                step,
                agent_id: 0,
                action: 0,
            };
            writer.publish(sample).expect("publish");
        }
        // Let the writer clean its history with nobody matched.
        tokio::time::sleep(CLEANING).await;

        let mut reader_node = node("history_reader");
        let (tx, mut inbox) = tokio::sync::mpsc::unbounded_channel();
        reader_node
            .subscribe::<Action, _, _>(TOPIC, transient_local(History::KeepAll), tx, |r| r)
            .expect("subscription");
        let mut steps = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            match tokio::time::timeout(Duration::from_millis(500), inbox.recv()).await {
                Ok(Some(Ok((action, _)))) => steps.push(action.step),
                Ok(Some(Err(e))) => panic!("a malformed sample: {e}"),
                Ok(None) => break,
                // Quiet for 500 ms after the history came: nothing more is on its way.
                Err(_) if !steps.is_empty() => break,
                Err(_) => {}
            }
        }
        let want: Vec<u32> = (WRITTEN - DEPTH as u32..WRITTEN).collect();
        assert_eq!(
            steps, want,
            "a late TRANSIENT_LOCAL reader should get the last {DEPTH} of {WRITTEN} samples"
        );
        drop(writer);
        reader_node.shutdown().await;
        writer_node.shutdown().await;
    });
}
