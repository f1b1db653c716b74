//! `gmah-launch --hosts` (issue 16): the graph on network-namespace hosts joined by a bridge, each
//! test inside its own network namespace on its own ROS_DOMAIN_ID (160..=166): two hosts give the
//! one-host results, a 10%-loss run finishes every episode, a host whose link is down for 2 s
//! rejoins, and no namespace or process outlives the launcher (normal end, Ctrl-C, a failure,
//! SIGKILL), launch-file `host:`/`link` entries place and impair nodes, bad input is refused.
//! Needs root, iproute2 and nftables.
//!
//! The binaries must be built first: `cargo build --release --workspace --bins`.

#[path = "support/launch_harness.rs"]
mod harness;

use std::collections::BTreeSet;
use std::process::Command;
use std::time::{Duration, Instant};

use harness::{assert_no_panics, bin_dir, in_netns, repo, Launch};
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use serde_json::Value;

/// What a --hosts launch printed about its hosts: (name, holder pid, `net:[inode]`).
fn hosts_of(launch: &Launch, n: usize) -> Vec<(String, i32, String)> {
    launch.wait_log("holder pid", n, Duration::from_secs(30));
    launch
        .log_lines()
        .iter()
        .filter(|l| l.contains("[launch]: host ") && l.contains("holder pid"))
        .map(|l| {
            let rest = l.split("[launch]: host ").nth(1).expect("host line");
            let name = rest.split(' ').next().expect("name").to_string();
            let ns = rest
                .split("namespace ")
                .nth(1)
                .and_then(|s| s.split(',').next())
                .expect("namespace")
                .to_string();
            let pid = rest
                .split("holder pid ")
                .nth(1)
                .and_then(|s| s.split(')').next())
                .and_then(|s| s.parse().ok())
                .expect("holder pid");
            (name, pid, ns)
        })
        .collect()
}

/// The pids of every node the launch started (from its "process started" lines).
fn node_pids(log: &[String]) -> Vec<i32> {
    log.iter()
        .filter(|l| l.contains("process started with pid ["))
        .filter_map(|l| l.rsplit('[').next()?.trim_end_matches(']').parse().ok())
        .collect()
}

/// Network namespaces (`net:[inode]`) some process is in now.
fn live_namespaces() -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    for entry in std::fs::read_dir("/proc").expect("read /proc").flatten() {
        if let Ok(link) = std::fs::read_link(entry.path().join("ns/net")) {
            out.insert(link.display().to_string());
        }
    }
    out
}

fn alive(pid: i32) -> bool {
    // A zombie still answers kill(0); it holds no namespace (ns links are gone) and no CPU.
    kill(Pid::from_raw(pid), None).is_ok()
        && std::fs::read_link(format!("/proc/{pid}/ns/net")).is_ok()
}

/// Waits (generously) until none of `pids` runs and none of `namespaces` exists.
fn assert_all_gone(pids: &[i32], namespaces: &[String], what: &str) {
    let start = Instant::now();
    loop {
        let left_pids: Vec<i32> = pids.iter().copied().filter(|&p| alive(p)).collect();
        let live = live_namespaces();
        let left_ns: Vec<&String> = namespaces.iter().filter(|n| live.contains(*n)).collect();
        if left_pids.is_empty() && left_ns.is_empty() {
            return;
        }
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "{what}: still there after 30 s: processes {left_pids:?}, namespaces {left_ns:?}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The launcher's own namespace (where the bridge is).
fn ns_of(pid: u32) -> String {
    std::fs::read_link(format!("/proc/{pid}/ns/net"))
        .expect("launcher namespace")
        .display()
        .to_string()
}

fn run_all(args: &[&str], episodes: usize) -> (Vec<Value>, Value, Vec<String>) {
    let mut launch = Launch::start(args);
    let eps: Vec<Value> = (0..episodes)
        .map(|_| launch.next_episode(Duration::from_secs(180)))
        .collect();
    let code = launch.wait(Duration::from_secs(60));
    let log = launch.log_lines();
    assert_eq!(code, 0, "launch {args:?} failed:\n{}", log.join("\n"));
    assert_no_panics(&log);
    (eps, launch.summary_line(), log)
}

/// The episode fields that must not depend on the network.
fn outcome(e: &Value) -> (u64, String, u64, String) {
    (
        e["episode"].as_u64().expect("episode"),
        e["action_hash"].as_str().expect("hash").to_string(),
        e["steps"].as_u64().expect("steps"),
        format!("{:.4}", e["team_return"].as_f64().expect("return")),
    )
}

#[test]
fn two_hosts_give_the_one_host_results() {
    if !in_netns(
        "two_hosts_give_the_one_host_results",
        160,
        Duration::from_secs(300),
    ) {
        return;
    }
    // The committed GMAH team: the policies' random streams are seeded, so equal seeds must give
    // equal episodes whatever carries the messages.
    let common = ["--episodes", "3", "--seed", "11", "--timeout", "240"];
    let (one, _, _) = run_all(&common, 3);
    let mut two_args = common.to_vec();
    two_args.extend([
        "--hosts",
        "--host",
        "sim=base",
        "--host",
        "coordinator=base",
        "--host",
        "robot_*=robots",
    ]);
    let (two, sum, log) = run_all(&two_args, 3);
    let a: Vec<_> = one.iter().map(outcome).collect();
    let b: Vec<_> = two.iter().map(outcome).collect();
    assert_eq!(a, b, "two hosts changed the episodes");
    assert!(two.iter().all(|e| e["action_timeouts"] == 0), "{two:?}");
    let hosts = sum["hosts"].as_array().expect("summary hosts");
    let names: Vec<(&str, &str, usize)> = hosts
        .iter()
        .map(|h| {
            (
                h["name"].as_str().expect("name"),
                h["address"].as_str().expect("address"),
                h["nodes"].as_array().expect("nodes").len(),
            )
        })
        .collect();
    assert_eq!(
        names,
        [("base", "10.77.0.1", 2), ("robots", "10.77.0.2", 3)],
        "{sum}"
    );
    assert_eq!(sum["failed_episodes"], 0);
    assert_eq!(sum["episode_failures"].as_array().map(Vec::len), Some(3));
    // Nodes in different namespaces can only have met over the bridge: loopback is per
    // namespace, so the episodes above ran on the hosts' interfaces.
    let _ = log;
}

#[test]
fn ten_percent_loss_finishes_every_episode() {
    if !in_netns(
        "ten_percent_loss_finishes_every_episode",
        161,
        Duration::from_secs(400),
    ) {
        return;
    }
    const EPISODES: usize = 2;
    let mut launch = Launch::start(&[
        "--episodes",
        "2",
        "--seed",
        "4",
        "--timeout",
        "300",
        "--hosts",
        "--link",
        "robot_*:loss=10%,rate=50mbit",
        "policy:=random",
    ]);
    // The impairment is in place on a robot's host: nftables drops 1000 in 10000 each way, tbf
    // limits the rate.
    let hosts = hosts_of(&launch, 5);
    let (_, robot_holder, _) = hosts
        .iter()
        .find(|(n, _, _)| n == "robot_1")
        .expect("host robot_1")
        .clone();
    let nsenter = |args: &[&str]| {
        let out = Command::new("nsenter")
            .args(["-t", &robot_holder.to_string(), "-n"])
            .args(args)
            .output()
            .expect("run nsenter");
        String::from_utf8_lossy(&out.stdout).to_string()
    };
    let rules = nsenter(&["nft", "list", "ruleset"]);
    assert!(
        rules.matches("numgen random mod 10000 < 1000 drop").count() == 2,
        "{rules}"
    );
    let qdisc = nsenter(&["tc", "qdisc", "show", "dev", "eth0"]);
    assert!(qdisc.contains("tbf") && qdisc.contains("50Mbit"), "{qdisc}");
    let (_, sim_holder, _) = hosts[0].clone();
    let sim_rules = Command::new("nsenter")
        .args([
            "-t",
            &sim_holder.to_string(),
            "-n",
            "nft",
            "list",
            "ruleset",
        ])
        .output()
        .expect("nsenter");
    assert!(
        !String::from_utf8_lossy(&sim_rules.stdout).contains("numgen"),
        "the sim's link is not a robot link"
    );

    let eps: Vec<Value> = (0..EPISODES)
        .map(|_| launch.next_episode(Duration::from_secs(300)))
        .collect();
    let code = launch.wait(Duration::from_secs(60));
    let log = launch.log_lines();
    assert_eq!(code, 0, "the lossy launch failed:\n{}", launch.log_tail(60));
    assert_no_panics(&log);
    let sum = launch.summary_line();
    assert_eq!(sum["failed_episodes"], 0, "{sum}");
    assert_eq!(sum["episodes"], EPISODES as u64);
    for e in &eps {
        let steps = e["steps"].as_u64().expect("steps");
        assert!(steps > 0 && steps <= 128, "{e}");
        assert!(
            e["trash_delivered"].as_u64() <= e["trash_total"].as_u64(),
            "{e}"
        );
    }
    let links = sum["links"].as_array().expect("links");
    assert_eq!(links.len(), 1);
    assert_eq!(links[0]["loss_pct"], 10.0);
    assert_eq!(links[0]["rate_bit_s"], 50_000_000);
    assert_eq!(
        links[0]["hosts"],
        serde_json::json!(["robot_0", "robot_1", "robot_2"])
    );
}

#[test]
fn a_host_whose_link_is_down_for_2_s_rejoins() {
    if !in_netns(
        "a_host_whose_link_is_down_for_2_s_rejoins",
        162,
        Duration::from_secs(400),
    ) {
        return;
    }
    const EPISODES: usize = 8;
    let mut launch = Launch::start(&[
        "--episodes",
        &EPISODES.to_string(),
        "--seed",
        "2",
        "--timeout",
        "300",
        "--hosts",
        "policy:=random",
    ]);
    let launcher = launch.child.id();
    let mut eps = vec![launch.next_episode(Duration::from_secs(120))];
    // robot_1 is the fourth host: bridge port vh3 in the launcher's namespace.
    let ip = |state: &str| {
        let ok = Command::new("nsenter")
            .args([
                "-t",
                &launcher.to_string(),
                "-n",
                "ip",
                "link",
                "set",
                "vh3",
                state,
            ])
            .status()
            .expect("nsenter ip")
            .success();
        assert!(ok, "ip link set vh3 {state}");
    };
    ip("down");
    std::thread::sleep(Duration::from_secs(2));
    ip("up");
    while eps.len() < EPISODES {
        eps.push(launch.next_episode(Duration::from_secs(180)));
    }
    let code = launch.wait(Duration::from_secs(60));
    let log = launch.log_lines();
    assert_eq!(code, 0, "the launch failed:\n{}", launch.log_tail(60));
    assert_no_panics(&log);
    // The outage cost robot 1 steps (the sim waited out its action timeout at each)...
    let robot1: Vec<u64> = eps
        .iter()
        .map(|e| {
            e["action_timeouts_per_robot"][1]
                .as_u64()
                .expect("timeouts")
        })
        .collect();
    assert!(
        robot1.iter().sum::<u64>() > 0,
        "a 2 s outage should cost robot 1 some steps: {robot1:?}"
    );
    // ...and then it was back: the last two episodes ran without a timeout for it.
    assert_eq!(
        &robot1[EPISODES - 2..],
        &[0, 0],
        "robot 1 did not rejoin: {robot1:?}"
    );
}

#[test]
fn no_namespace_or_process_outlives_the_launcher() {
    if !in_netns(
        "no_namespace_or_process_outlives_the_launcher",
        163,
        Duration::from_secs(400),
    ) {
        return;
    }
    let before = live_namespaces();
    // Each way a launch can end: normally, Ctrl-C, SIGKILL of the launcher, a failing node.
    for how in ["end", "sigint", "sigkill", "failure"] {
        let mut args = vec![
            "--episodes",
            "2",
            "--seed",
            "1",
            "--timeout",
            "200",
            "--hosts",
            "--link",
            "robot_0:loss=1%,rate=20mbit",
            "policy:=random",
        ];
        if how == "failure" {
            // The coordinator cannot load this checkpoint: a start-up failure fails the launch.
            args.extend(["policy:=gmah", "checkpoint:=/nonexistent"]);
        } else if how != "end" {
            args[1] = "0"; // until stopped
        }
        let mut launch = Launch::start(&args);
        let hosts = hosts_of(&launch, 5);
        let switch_ns = ns_of(launch.child.id());
        let mut namespaces: Vec<String> = hosts.iter().map(|h| h.2.clone()).collect();
        namespaces.push(switch_ns);
        assert!(
            namespaces.iter().all(|n| !before.contains(n)),
            "{how}: a host namespace already existed"
        );
        let code = match how {
            "end" => {
                for _ in 0..2 {
                    launch.next_episode(Duration::from_secs(120));
                }
                launch.wait(Duration::from_secs(60))
            }
            "sigint" | "sigkill" => {
                launch.next_episode(Duration::from_secs(120));
                let sig = if how == "sigint" {
                    Signal::SIGINT
                } else {
                    Signal::SIGKILL
                };
                kill(Pid::from_raw(launch.child.id() as i32), sig).expect("signal");
                launch.wait(Duration::from_secs(60))
            }
            _ => launch.wait(Duration::from_secs(120)),
        };
        let log = launch.log_lines();
        let expected = match how {
            "end" => 0,
            "sigint" => 130,
            "sigkill" => -1,
            _ => 1,
        };
        assert_eq!(code, expected, "{how}:\n{}", launch.log_tail(40));
        let mut pids = node_pids(&log);
        assert!(pids.len() >= 5, "{how}: nodes started: {pids:?}");
        pids.extend(hosts.iter().map(|h| h.1));
        // Not dropping `launch` yet: its Drop would kill the process group, hiding a leak.
        assert_all_gone(&pids, &namespaces, how);
        drop(launch);
    }
}

#[test]
fn hosts_refuses_bad_input_and_no_root_clearly() {
    if !in_netns(
        "hosts_refuses_bad_input_and_no_root_clearly",
        164,
        Duration::from_secs(120),
    ) {
        return;
    }
    let file = repo().join("launch_configs/default.yaml");
    let launch = |pre: &[&str], args: &[&str]| {
        let mut cmd = Command::new(pre.first().copied().unwrap_or("env"));
        cmd.args(pre.iter().skip(1))
            .arg(bin_dir().join("gmah-launch"))
            .arg(&file)
            .args(args);
        let out = cmd.output().expect("run gmah-launch");
        (
            out.status.code().unwrap_or(-1),
            String::from_utf8_lossy(&out.stderr).to_string(),
        )
    };
    // Without root.
    let (code, err) = launch(
        &[
            "setpriv",
            "--reuid=65534",
            "--regid=65534",
            "--clear-groups",
        ],
        &["--hosts", "--episodes", "1"],
    );
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--hosts needs root"), "{err}");
    for (args, needle) in [
        (
            &["--hosts", "--link", "robt_*:loss=5%"][..],
            "matches no host",
        ),
        (&["--hosts", "--link", "robot_*:loss=150%"][..], "0..=100"),
        (
            &["--hosts", "--link", "robot_*:speed=1"][..],
            "unknown setting",
        ),
        (&["--link", "robot_*:loss=5%"][..], "--hosts"),
        (&["--hosts", "--host", "nobody=x"][..], "matches no node"),
    ] {
        let (code, err) = launch(&[], args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: `{needle}` not in: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    // Delay needs netem: where the kernel lacks it, a clear refusal before any node starts.
    let netem = Command::new("unshare")
        .args(["-n", "sh", "-c", "tc qdisc add dev lo root netem delay 1ms"])
        .output()
        .expect("probe netem");
    if !netem.status.success() {
        let (code, err) = launch(
            &[],
            &["--hosts", "--link", "robot_*:delay=20ms", "--episodes", "1"],
        );
        assert_eq!(code, 2, "{err}");
        assert!(err.contains("sch_netem"), "{err}");
        assert!(!err.contains("process started"), "{err}");
    }
}

#[test]
fn launch_file_host_fields_and_links_place_and_impair_nodes() {
    if !in_netns(
        "launch_file_host_fields_and_links_place_and_impair_nodes",
        165,
        Duration::from_secs(200),
    ) {
        return;
    }
    // The default graph with sim and coordinator grouped by `host:` fields and a `link` entry.
    let text = std::fs::read_to_string(repo().join("launch_configs/default.yaml"))
        .expect("default launch file")
        .replace(
            "$(dirname)",
            &repo().join("launch_configs").display().to_string(),
        )
        .replace("    name: sim\n", "    name: sim\n    host: base\n")
        .replace(
            "    name: coordinator\n",
            "    name: coordinator\n    host: base\n",
        )
        .replacen(
            "\n- node:",
            "\n- link: {match: \"robot_2\", rate: 30mbit}\n- node:",
            1,
        );
    let dir = std::env::temp_dir().join(format!("gmah_fleet_{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let file = dir.join("fleet.yaml");
    std::fs::write(&file, text).expect("write launch file");
    let mut launch = Launch::start_file(
        &file,
        &[
            "--episodes",
            "1",
            "--timeout",
            "120",
            "--hosts",
            "policy:=random",
        ],
    );
    launch.next_episode(Duration::from_secs(120));
    let code = launch.wait(Duration::from_secs(60));
    assert_eq!(code, 0, "{}", launch.log_tail(40));
    let sum = launch.summary_line();
    let hosts: Vec<(String, Vec<String>)> = sum["hosts"]
        .as_array()
        .expect("hosts")
        .iter()
        .map(|h| {
            (
                h["name"].as_str().expect("name").to_string(),
                h["nodes"]
                    .as_array()
                    .expect("nodes")
                    .iter()
                    .map(|n| n.as_str().expect("node").to_string())
                    .collect(),
            )
        })
        .collect();
    assert_eq!(hosts.len(), 4, "{sum}");
    assert_eq!(
        hosts[0],
        ("base".into(), vec!["sim".into(), "coordinator".into()])
    );
    assert_eq!(sum["links"].as_array().map(Vec::len), Some(1), "{sum}");
    assert_eq!(sum["links"][0]["hosts"], serde_json::json!(["robot_2"]));
    assert_eq!(sum["hosts"][3]["link"]["rate_bit_s"], 30_000_000);
    assert!(sum["hosts"][1]["link"]["rate_bit_s"].is_null(), "{sum}");
    let _ = std::fs::remove_dir_all(&dir);
}
