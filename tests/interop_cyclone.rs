//! Interop with an independent DDS (Eclipse Cyclone DDS, SPEC 4.3), each check a Python script
//! in tests/interop/ run in its own network namespace and domain: Cyclone decodes the graph's
//! topics live, commands a robot (which also rejects malformed samples), and its `ls`/`ps`
//! tools list our participants and topics; our `gmah-topic` inspects a graph with a Cyclone peer.

#[path = "interop/harness.rs"]
mod harness;

use std::time::Duration;

use harness::run_check;

#[test]
fn cyclone_subscriber_decodes_state_and_observations_live() {
    let out = run_check(
        "cyclone_subscriber.py",
        171,
        &["--episodes", "2"],
        Duration::from_secs(120),
    );
    assert!(out.contains("all 12 checks passed"), "{out}");
}

#[test]
fn cyclone_publisher_commands_a_robot_and_malformed_samples_are_rejected() {
    let out = run_check(
        "cyclone_publisher.py",
        172,
        &["--episodes", "2"],
        Duration::from_secs(150),
    );
    assert!(out.contains("checks passed"), "{out}");
}

#[test]
fn cyclone_tools_and_gmah_topic_inspect_the_graph() {
    let out = run_check("inspect_graph.py", 173, &[], Duration::from_secs(180));
    assert!(out.contains("checks passed"), "{out}");
}

#[test]
fn idl_is_generated_from_every_msg_file() {
    let out = std::process::Command::new("python3")
        .arg(harness::repo().join("scripts/gen_idl.py"))
        .output()
        .expect("python3 runs scripts/gen_idl.py");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let idl = String::from_utf8(out.stdout).expect("IDL is UTF-8");
    assert!(idl.contains("module gmah_msgs {") && idl.contains("module dds_ {"));
    let mut n = 0;
    for entry in std::fs::read_dir(harness::repo().join("msgs/msg")).expect("msgs/msg") {
        let path = entry.expect("entry").path();
        let name = path
            .file_stem()
            .expect("stem")
            .to_string_lossy()
            .to_string();
        assert!(
            idl.contains(&format!("struct {name}_ {{")),
            "no struct {name}_ in the IDL"
        );
        n += 1;
    }
    assert_eq!(n, 7);
    assert!(idl.contains("uint8 cells[100];"));
    assert!(idl.contains("sequence<float> obs;"));
    assert!(idl.contains("module SubgoalCommand_Constants {"));
    assert!(idl.contains("const uint8 REASON_ADAPTIVE = 4;"));
}
