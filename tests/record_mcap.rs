//! Recording (SPEC 4.3): gmah-record writes a live run to MCAP in rosbag2's `ros2` profile, the
//! independent Python `mcap` + `mcap-ros2-support` readers check its schemas, counts and
//! contents, and `gmah-record render` draws it (tests/interop/mcap_check.py, in its own network
//! namespace and domain).

#[path = "interop/harness.rs"]
mod harness;

use std::time::Duration;

#[test]
fn recording_reads_back_with_an_independent_mcap_reader() {
    let out = harness::run_check(
        "mcap_check.py",
        174,
        &["--episodes", "3"],
        Duration::from_secs(150),
    );
    assert!(out.contains("checks passed"), "{out}");
}

/// `gmah-launch --record FILE` has every node tap what it publishes and merges the parts into
/// FILE at the end; the file holds every topic of every step: one state and observation per step
/// plus the initial one, one action, status and command per robot per step, the episode's stats,
/// and the parts folder is gone. (That the tap's bytes equal the wire's is checked in
/// mcap_check.py.)
#[test]
fn gmah_launch_record_writes_every_topic_of_the_run() {
    let _guard = harness::ONE_AT_A_TIME
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    let bin = harness::bin_dir();
    let bag = std::env::temp_dir().join(format!("gmah-launch-record-{}.mcap", std::process::id()));
    let _ = std::fs::remove_file(&bag);
    let launch = std::process::Command::new(bin.join("gmah-launch"))
        .arg(harness::repo().join("launch_configs/default.yaml"))
        .args([
            "--episodes",
            "1",
            "--seed",
            "3",
            "--json",
            "--netns",
            "--timeout",
            "90",
        ])
        .arg("--record")
        .arg(&bag)
        .env("ROS_DOMAIN_ID", "175")
        .output()
        .expect("gmah-launch runs");
    let stdout = String::from_utf8_lossy(&launch.stdout);
    assert!(
        launch.status.success(),
        "gmah-launch failed: {stdout}\n{}",
        String::from_utf8_lossy(&launch.stderr)
    );
    let episode: serde_json::Value =
        serde_json::from_str(stdout.lines().next().expect("an episode line")).expect("JSON");
    let steps = episode["steps"].as_u64().expect("steps");

    let info = std::process::Command::new(bin.join("gmah-record"))
        .arg("info")
        .arg(&bag)
        .arg("--json")
        .output()
        .expect("gmah-record info runs");
    assert!(
        info.status.success(),
        "{}",
        String::from_utf8_lossy(&info.stderr)
    );
    let info: serde_json::Value = serde_json::from_slice(&info.stdout).expect("info JSON");
    let count = |topic: &str| {
        info["topics"]
            .as_array()
            .expect("topics")
            .iter()
            .find(|t| t["topic"] == topic)
            .and_then(|t| t["count"].as_u64())
            .unwrap_or(0)
    };
    assert_eq!(count("/sim/state"), steps + 1);
    assert_eq!(count("/sim/episode_stats"), 1);
    for i in 0..3 {
        assert_eq!(count(&format!("/robot_{i}/observation")), steps + 1);
        assert_eq!(count(&format!("/robot_{i}/action")), steps);
        assert_eq!(count(&format!("/robot_{i}/subgoal_status")), steps);
        assert_eq!(count(&format!("/robot_{i}/subgoal")), steps);
    }
    assert_eq!(count("/coordinator/q_tot"), steps);
    let parts = std::path::PathBuf::from(format!("{}.parts", bag.display()));
    assert!(!parts.exists(), "{} was not removed", parts.display());
    let _ = std::fs::remove_file(&bag);
}
