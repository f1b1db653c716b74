//! Fault injection on the node graph (issue 17), each test inside its own network namespace on
//! its own ROS_DOMAIN_ID (140..=159): paused nodes, a SIGKILLed launcher, a dying recorder, and
//! absurd values, each with the error and exit code it must give.
//!
//! The binaries must be built first: `cargo build --release --workspace --bins`.

#[path = "support/launch_harness.rs"]
mod harness;

use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use harness::{assert_no_panics, bin_dir, in_netns, repo, Launch};
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use serde_json::Value;

/// Median of the episodes' `steps_per_s`.
fn median_rate(episodes: &[Value]) -> f64 {
    let mut rates: Vec<f64> = episodes
        .iter()
        .map(|e| e["steps_per_s"].as_f64().expect("steps_per_s"))
        .collect();
    assert!(!rates.is_empty(), "no episodes to take a rate of");
    rates.sort_by(f64::total_cmp);
    rates[rates.len() / 2]
}

/// Pauses `label` (SIGSTOP) for 1 s, then for 3 s, in a running graph: every episode must still
/// be reported, the launch must end normally, and the last episodes must run at a rate near the
/// one before the pauses (a wedged node, the bug of issue 17, drops the graph to a few
/// steps/s: every step waits out the action timeout).
fn pause_and_recover(label: &str) {
    const EPISODES: usize = 24;
    let mut launch = Launch::start(&[
        "--episodes",
        &EPISODES.to_string(),
        "--seed",
        "5",
        "--timeout",
        "300",
        "policy:=random",
    ]);
    let pid = Pid::from_raw(launch.pid_of(label, 1));
    let mut episodes: Vec<Value> = Vec::new();
    for _ in 0..3 {
        episodes.push(launch.next_episode(Duration::from_secs(60)));
    }
    let before = median_rate(&episodes[1..]);
    let mut resumed_after = 0;
    for pause in [1, 3] {
        kill(pid, Signal::SIGSTOP).expect("SIGSTOP");
        std::thread::sleep(Duration::from_secs(pause));
        kill(pid, Signal::SIGCONT).expect("SIGCONT");
        // The episode in flight is slow by design; take the next one too.
        for _ in 0..2 {
            episodes.push(launch.next_episode(Duration::from_secs(120)));
        }
        resumed_after = episodes.len();
    }
    while episodes.len() < EPISODES {
        episodes.push(launch.next_episode(Duration::from_secs(120)));
    }
    let code = launch.wait(Duration::from_secs(60));
    let log = launch.log_lines();
    assert_eq!(
        code,
        0,
        "the launch failed after pausing {label}:\n{}",
        log.join("\n")
    );
    let mut seen: Vec<u64> = episodes
        .iter()
        .map(|e| e["episode"].as_u64().expect("episode"))
        .collect();
    seen.sort_unstable();
    assert_eq!(seen, (0..EPISODES as u64).collect::<Vec<_>>());
    // The last five: after a paused sim, the graph takes a few episodes (about 2 s) to get
    // back to speed while DDS resends what the pause held up.
    assert!(
        resumed_after + 5 <= EPISODES,
        "too few episodes after the pauses"
    );
    let after = median_rate(&episodes[EPISODES - 5..]);
    // A wedged graph runs at a few steps/s (every step waits out the 250 ms action timeout):
    // far below this bound, which leaves room for a busy machine.
    assert!(
        after > 0.15 * before,
        "after pausing {label} the graph ran at {after:.0} steps/s, before at {before:.0}"
    );
    assert!(
        !log.iter().any(|l| l.contains("thread is gone")),
        "the DDS watchdog fired:\n{}",
        log.join("\n")
    );
    assert_no_panics(&log);
    eprintln!("{label}: {before:.0} steps/s before the pauses, {after:.0} after");
}

#[test]
fn pausing_the_sim_loses_no_episode() {
    if !in_netns(
        "pausing_the_sim_loses_no_episode",
        140,
        Duration::from_secs(300),
    ) {
        return;
    }
    pause_and_recover("sim_node-1");
}

#[test]
fn pausing_the_coordinator_loses_no_episode() {
    if !in_netns(
        "pausing_the_coordinator_loses_no_episode",
        141,
        Duration::from_secs(300),
    ) {
        return;
    }
    pause_and_recover("coordinator_node-2");
}

#[test]
fn pausing_a_robot_loses_no_episode() {
    if !in_netns(
        "pausing_a_robot_loses_no_episode",
        142,
        Duration::from_secs(300),
    ) {
        return;
    }
    // robot_1, as in the repro.
    pause_and_recover("robot_node-4");
}

/// Whether `pid` is gone: no such process, or a zombie (dead, waiting to be reaped; it is reaped
/// here, since this test process is the subreaper of the orphans).
fn is_gone(pid: i32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Err(_) => true,
        Ok(stat) => {
            // `pid (comm) S ...`: the state follows the last `)`.
            let state = stat
                .rsplit(')')
                .next()
                .and_then(|s| s.trim().chars().next());
            if state == Some('Z') {
                let _ = nix::sys::wait::waitpid(Pid::from_raw(pid), None);
                true
            } else {
                false
            }
        }
    }
}

/// SIGKILL of `gmah-launch` (it cannot stop anything itself then) must still end every process
/// it started, the `--record-wire` recorder included.
#[test]
fn sigkill_of_the_launcher_leaves_no_process() {
    if !in_netns(
        "sigkill_of_the_launcher_leaves_no_process",
        143,
        Duration::from_secs(120),
    ) {
        return;
    }
    // Orphans are re-parented to this process, so they can be seen and reaped here.
    nix::sys::prctl::set_child_subreaper(true).expect("PR_SET_CHILD_SUBREAPER");
    let bag = std::env::temp_dir().join(format!("gmah-faults-kill-{}.mcap", std::process::id()));
    let mut launch = Launch::start(&[
        "--episodes",
        "0",
        "--timeout",
        "100",
        "policy:=random",
        "--record-wire",
        bag.to_str().expect("utf-8 temp path"),
    ]);
    launch.next_episode(Duration::from_secs(60));
    let labels = [
        "gmah-record-1",
        "sim_node-2",
        "coordinator_node-3",
        "robot_node-4",
        "robot_node-5",
        "robot_node-6",
    ];
    let pids: Vec<i32> = labels.iter().map(|l| launch.pid_of(l, 1)).collect();
    assert!(pids.iter().all(|&p| !is_gone(p)), "a node is not running");
    kill(Pid::from_raw(launch.child.id() as i32), Signal::SIGKILL).expect("SIGKILL");
    let _ = launch.child.wait();
    let start = Instant::now();
    while !pids.iter().all(|&p| is_gone(p)) {
        if start.elapsed() > Duration::from_secs(15) {
            let left: Vec<String> = labels
                .iter()
                .zip(&pids)
                .filter(|(_, &p)| !is_gone(p))
                .map(|(l, p)| format!("{l} (pid {p})"))
                .collect();
            // They are this test's to end (the launcher that would have is gone).
            for &p in &pids {
                let _ = kill(Pid::from_raw(p), Signal::SIGKILL);
            }
            panic!("still running 15 s after the launcher was SIGKILLed: {left:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = std::fs::remove_file(&bag);
}

/// Writes a launch file into a temporary folder and returns its path.
fn launch_file(name: &str, body: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("gmah-faults-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join(name);
    std::fs::write(&path, body).expect("write the launch file");
    path
}

/// Runs a command to its end, with the node log filter; returns (exit code, stdout + stderr).
fn output(cmd: &mut Command) -> (i32, String) {
    let out = cmd
        .env(
            "RUST_LOG",
            "warn,rustdds=off,ros2_client=error,gmah_nodes=info",
        )
        .output()
        .expect("the command runs");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.code().unwrap_or(-1), text)
}

fn gmah_launch(args: &[&str]) -> (i32, String) {
    output(Command::new(bin_dir().join("gmah-launch")).args(args))
}

/// Everything that can be found wrong before a node starts fails at once with exit code 2 and a
/// message naming it (it used to hang until `--timeout`, or panic).
#[test]
fn bad_launches_and_absurd_flags_fail_fast() {
    if !in_netns(
        "bad_launches_and_absurd_flags_fail_fast",
        144,
        Duration::from_secs(120),
    ) {
        return;
    }
    let default = repo().join("launch_configs/default.yaml");
    let default = default.to_str().expect("utf-8 path");
    let missing = launch_file(
        "missing.yaml",
        "launch:\n- node: {pkg: gmah_nodes, exec: sim_node, name: sim, on_exit: shutdown}\n- node: {pkg: gmah_nodes, exec: no_such_node_exe, name: x}\n",
    );
    let no_sim = launch_file(
        "no_sim.yaml",
        "launch:\n- node: {pkg: gmah_nodes, exec: robot_node, name: robot, namespace: /robot_0}\n",
    );
    let cases: Vec<(Vec<&str>, Vec<&str>)> = vec![
        (
            vec![missing.to_str().expect("utf-8"), "--timeout", "60"],
            vec!["no_such_node_exe", "not found"],
        ),
        (
            vec![no_sim.to_str().expect("utf-8"), "--timeout", "60"],
            vec!["no `sim_node`"],
        ),
        (
            vec![default, "--timeout", "1e300"],
            vec!["--timeout = 1e300 is out of range", "0..=10000000"],
        ),
        (
            vec![default, "--timeout", "NaN"],
            vec!["--timeout = NaN is out of range"],
        ),
        (
            vec![default, "--sigterm-timeout", "1e300"],
            vec!["--sigterm-timeout = 1e300 is out of range"],
        ),
        (
            vec![default, "--sigterm-timeout=-1"],
            vec!["--sigterm-timeout = -1.0 is out of range"],
        ),
    ];
    for (args, needles) in cases {
        let start = Instant::now();
        let (code, text) = gmah_launch(&args);
        assert_eq!(code, 2, "gmah-launch {args:?}:\n{text}");
        for needle in needles {
            assert!(
                text.contains(needle),
                "gmah-launch {args:?}: no `{needle}` in:\n{text}"
            );
        }
        assert!(!text.contains("panicked"), "{text}");
        assert!(
            !text.contains("process started"),
            "gmah-launch {args:?} started a node:\n{text}"
        );
        eprintln!("gmah-launch {args:?}: exit 2 after {:?}", start.elapsed());
    }
    // The tools' durations, checked before they join the domain.
    for (tool, args, needle) in [
        (
            "gmah-topic",
            vec!["list", "--spin-time", "1e300"],
            "--spin-time = 1e300 is out of range",
        ),
        (
            "gmah-topic",
            vec!["hz", "/sim/state", "--duration", "NaN"],
            "--duration = NaN is out of range",
        ),
        (
            "gmah-record",
            vec!["record", "-o", "/tmp/never.mcap", "--duration", "1e300"],
            "--duration = 1e300 is out of range",
        ),
    ] {
        let (code, text) = output(Command::new(bin_dir().join(tool)).args(&args));
        assert_eq!(code, 1, "{tool} {args:?}:\n{text}");
        assert!(
            text.contains(needle),
            "{tool} {args:?}: no `{needle}` in:\n{text}"
        );
        assert!(!text.contains("panicked"), "{text}");
    }
}

/// A robot that fails at every start (an absurd `subgoal_timeout_ms`) is respawned with a
/// growing delay, then fails the launch with its error; an absurd `action_timeout_ms` fails the
/// required sim. Both exit 1 long before `--timeout`, and nothing panics.
#[test]
fn absurd_parameters_fail_the_launch_with_their_error() {
    if !in_netns(
        "absurd_parameters_fail_the_launch_with_their_error",
        145,
        Duration::from_secs(200),
    ) {
        return;
    }
    let mut launch = Launch::start(&[
        "--episodes",
        "2",
        "--timeout",
        "90",
        "--respawn-limit",
        "3",
        "policy:=random",
        "subgoal_timeout_ms:=1e300",
    ]);
    let code = launch.wait(Duration::from_secs(100));
    let log = launch.log_lines();
    let text = log.join("\n");
    assert_eq!(code, 1, "{text}");
    assert!(
        text.contains("parameter `subgoal_timeout_ms` = 1e300 is out of range"),
        "{text}"
    );
    assert!(text.contains("3 times in a row"), "{text}");
    assert!(text.contains("respawning in 2.00 s"), "no backoff:\n{text}");
    assert!(!text.contains("--timeout 90.0 s passed"), "{text}");
    assert_no_panics(&log);

    let mut launch = Launch::start(&[
        "--episodes",
        "2",
        "--timeout",
        "90",
        "policy:=random",
        "action_timeout_ms:=1e300",
    ]);
    let code = launch.wait(Duration::from_secs(100));
    let log = launch.log_lines();
    let text = log.join("\n");
    assert_eq!(code, 1, "{text}");
    assert!(
        text.contains("parameter `action_timeout_ms` = 1e300 is out of range"),
        "{text}"
    );
    assert!(text.contains("a required node failed"), "{text}");
    assert_no_panics(&log);
}

/// `--record-wire`: a recorder that cannot write (an unwritable path, a full disk: /dev/full)
/// or that is killed mid-run fails the launch, saying the recording is lost.
#[test]
fn a_lost_wire_recording_fails_the_launch() {
    if !in_netns(
        "a_lost_wire_recording_fails_the_launch",
        146,
        Duration::from_secs(300),
    ) {
        return;
    }
    for target in ["/nonexistent-gmah-dir/run.mcap", "/dev/full"] {
        let mut launch = Launch::start(&[
            "--episodes",
            "3",
            "--timeout",
            "90",
            "policy:=random",
            "--record-wire",
            target,
        ]);
        let code = launch.wait(Duration::from_secs(100));
        let log = launch.log_lines();
        let text = log.join("\n");
        assert_eq!(code, 1, "--record-wire {target}:\n{text}");
        assert!(text.contains("recording of this run"), "{target}:\n{text}");
        assert_no_panics(&log);
    }
    let bag = std::env::temp_dir().join(format!("gmah-faults-rec-{}.mcap", std::process::id()));
    let mut launch = Launch::start(&[
        "--episodes",
        "0",
        "--timeout",
        "90",
        "policy:=random",
        "--record-wire",
        bag.to_str().expect("utf-8 temp path"),
    ]);
    launch.next_episode(Duration::from_secs(60));
    let recorder = launch.pid_of("gmah-record-1", 1);
    kill(Pid::from_raw(recorder), Signal::SIGKILL).expect("SIGKILL the recorder");
    let code = launch.wait(Duration::from_secs(60));
    let text = launch.log_lines().join("\n");
    assert_eq!(code, 1, "{text}");
    assert!(
        text.contains("the wire recorder ended before the run"),
        "{text}"
    );
    let _ = std::fs::remove_file(&bag);
}

/// The watchdog of every node looks for RustDDS's two threads by name; check that a real node
/// has them under exactly those names (else the watchdog would fire at once, or never).
#[test]
fn nodes_run_the_dds_threads_the_watchdog_watches() {
    if !in_netns(
        "nodes_run_the_dds_threads_the_watchdog_watches",
        147,
        Duration::from_secs(120),
    ) {
        return;
    }
    let launch = Launch::start(&["--episodes", "0", "--timeout", "60", "policy:=random"]);
    launch.next_episode(Duration::from_secs(60));
    for label in ["sim_node-1", "coordinator_node-2", "robot_node-3"] {
        let pid = launch.pid_of(label, 1);
        let names: Vec<String> = std::fs::read_dir(format!("/proc/{pid}/task"))
            .expect("the node's threads")
            .filter_map(|t| std::fs::read_to_string(t.ok()?.path().join("comm")).ok())
            .map(|n| n.trim_end().to_string())
            .collect();
        let counts = [
            names
                .iter()
                .filter(|n| n.starts_with("RustDDS discove"))
                .count(),
            names
                .iter()
                .filter(|n| n.starts_with("RustDDS Partici"))
                .count(),
        ];
        assert!(
            gmah_nodes::node::check_dds_threads(counts, 1).is_ok(),
            "{label}: threads {names:?}"
        );
    }
    let (code, log) = launch.interrupt(Duration::from_secs(30));
    assert_eq!(code, 130, "{}", log.join("\n"));
}
