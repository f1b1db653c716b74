//! Real ROS 2 in the loop (SPEC 4.3/4.4): rclpy on rmw_fastrtps_cpp from the Kilted PyPI wheels,
//! with gmah_msgs built from msgs/ by rosidl (`scripts/ros2-venv`, run by scripts/test-all). Each
//! check is a Python script in tests/interop/ run in its own network namespace and domain.

#[path = "interop/harness.rs"]
mod harness;

use std::collections::BTreeMap;
use std::time::Duration;

use harness::run_ros2_check;

/// rclpy sees what `ros2 node list`, `ros2 topic list -t`, `ros2 topic info -v` and `ros2 param`
/// would show, reads /rosout, and sees the graph leave after a clean shutdown.
#[test]
fn rclpy_inspects_the_graph_its_parameters_and_rosout() {
    let out = run_ros2_check("ros2_graph.py", 120, &[], Duration::from_secs(150));
    assert!(out.contains("checks passed"), "{out}");
}

/// rclpy runs before our graph starts: its node list, topic list and endpoint attribution are
/// as complete as when it joins a running graph, and the graph leaves it on a clean shutdown.
#[test]
fn rclpy_started_first_sees_the_whole_graph_and_its_leave() {
    let out = run_ros2_check("ros2_rclpy_first.py", 180, &[], Duration::from_secs(150));
    assert!(out.contains("checks passed"), "{out}");
}

/// rclpy decodes every topic (gmah_msgs and the standard visualization types), and what it
/// decoded equals what the nodes sent (their publication taps, merged to MCAP).
#[test]
fn rclpy_decodes_every_topic_as_sent() {
    let out = run_ros2_check("ros2_subscriber.py", 121, &[], Duration::from_secs(150));
    assert!(out.contains("checks passed"), "{out}");
}

/// An rclpy node plays the coordinator; our robots obey its commands.
#[test]
fn an_rclpy_coordinator_is_obeyed() {
    let out = run_ros2_check("ros2_coordinator.py", 122, &[], Duration::from_secs(150));
    assert!(out.contains("checks passed"), "{out}");
}

/// The RIHS01 hashes computed in Rust from the .msg files equal the ones rosidl wrote when the
/// wheels built msgs/ (share/<pkg>/msg/<Type>.json), for gmah_msgs and every standard type our
/// endpoints use.
#[test]
fn type_hashes_equal_rosidls() {
    let (_, env) = harness::ros2_python();
    let prefix = env
        .iter()
        .find(|(k, _)| *k == "AMENT_PREFIX_PATH")
        .map(|(_, v)| v.clone())
        .expect("the ROS 2 environment names its prefix");
    let ours = gmah_nodes::ros_types::type_hashes();
    let mut rosidl = BTreeMap::new();
    for ros_type in ours.keys() {
        let mut parts = ros_type.split('/');
        let (pkg, _, name) = (
            parts.next().expect("pkg"),
            parts.next(),
            parts.next().expect("name"),
        );
        let path = std::path::Path::new(&prefix)
            .join("share")
            .join(pkg)
            .join("msg")
            .join(format!("{name}.json"));
        let text = std::fs::read_to_string(&path)
            .unwrap_or_else(|e| panic!("{}: {e} (scripts/ros2-venv builds it)", path.display()));
        let json: serde_json::Value = serde_json::from_str(&text).expect("rosidl's JSON");
        let hash = json["type_hashes"]
            .as_array()
            .expect("type_hashes")
            .iter()
            .find(|h| h["type_name"] == ros_type.as_str())
            .and_then(|h| h["hash_string"].as_str())
            .unwrap_or_else(|| panic!("{} lists no hash of {ros_type}", path.display()));
        rosidl.insert(ros_type.clone(), hash.to_string());
    }
    assert_eq!(ours.len(), 13);
    assert_eq!(*ours, rosidl);
    // The parameter services' hashes (on their request and reply endpoints).
    for (service, hash) in gmah_nodes::ros_types::service_hashes() {
        let name = service.rsplit('/').next().expect("name");
        let path = std::path::Path::new(&prefix)
            .join("share/rcl_interfaces/srv")
            .join(format!("{name}.json"));
        let text =
            std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let json: serde_json::Value = serde_json::from_str(&text).expect("rosidl's JSON");
        let want = json["type_hashes"]
            .as_array()
            .expect("type_hashes")
            .iter()
            .find(|h| h["type_name"] == service.as_str())
            .and_then(|h| h["hash_string"].as_str())
            .expect("the service's own hash");
        assert_eq!(hash, want, "{service}");
    }
    assert_eq!(gmah_nodes::ros_types::service_hashes().len(), 6);
    // And every gmah_msgs type through the msgs crate's own entry point.
    for (name, _) in gmah_msgs::DEFINITIONS {
        assert_eq!(
            gmah_msgs::gmah_type_hash(name).expect("hash"),
            rosidl[&format!("gmah_msgs/msg/{name}")]
        );
    }
}
