//! The command-line tools against a live graph (SPEC 4.3), in their own network namespace and
//! domain: `gmah-topic echo` started together with the graph sees the run from its first sample.

#[path = "support/launch_harness.rs"]
mod harness;

use std::io::Read as _;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use harness::{bin_dir, in_netns, Launch};
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;

/// Ends the tool when the test ends, also when an assertion fails first.
struct Tool(Child);

impl Drop for Tool {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `gmah-topic echo /sim/state` started at the same moment as the graph prints every state of
/// the episode, from step 0 on: it subscribes at once (type and QoS from the topic table) rather
/// than after discovering the sim. (The earlier discover-first path also passes at this timing,
/// since the sim waits for its robots; this guards the behaviour, the gain is measured in the
/// README: ~0.25 s to ~0.21 s from start to first sample on a running graph.)
#[test]
fn echo_started_with_the_graph_misses_no_sample() {
    if !in_netns(
        "echo_started_with_the_graph_misses_no_sample",
        181,
        Duration::from_secs(180),
    ) {
        return;
    }
    let mut echo = Tool(
        Command::new(bin_dir().join("gmah-topic"))
            .args(["echo", "/sim/state", "--json"])
            .env("RUST_LOG", "error,rustdds=off")
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("start gmah-topic"),
    );
    let mut launch = Launch::start(&["--episodes", "1", "--seed", "4"]);
    let episode = launch.next_episode(Duration::from_secs(90));
    let steps = episode["steps"].as_u64().expect("the episode's steps");
    let code = launch.wait(Duration::from_secs(60));
    assert_eq!(code, 0, "the launch ends normally: {}", launch.log_tail(20));
    // The last state was published before the launch ended; give the tool a moment to print it.
    std::thread::sleep(Duration::from_millis(500));
    let _ = kill(Pid::from_raw(echo.0.id() as i32), Signal::SIGINT);
    let mut out = String::new();
    echo.0
        .stdout
        .take()
        .expect("piped stdout")
        .read_to_string(&mut out)
        .expect("read gmah-topic's output");
    let _ = echo.0.wait();
    let states: Vec<(u64, u64)> = out
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).expect("one JSON state per line");
            (
                v["episode"].as_u64().expect("episode"),
                v["step"].as_u64().expect("step"),
            )
        })
        .collect();
    let want: Vec<(u64, u64)> = (0..=steps).map(|s| (0, s)).collect();
    assert_eq!(
        states.first(),
        Some(&(0, 0)),
        "the first state echoed is step 0 ({} states echoed)",
        states.len()
    );
    assert_eq!(states, want, "every state of the episode, in order");
}
