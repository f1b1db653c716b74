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
