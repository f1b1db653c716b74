//! The harness of the multi-process graph tests (tests/graph.rs, tests/faults.rs): each test
//! re-runs itself inside a private network namespace on its own ROS_DOMAIN_ID ([`in_netns`]),
//! starts the graph with `gmah-launch --json` in its own process group ([`Launch`]) and ends
//! every process it started by process group. Tests serialise themselves (2 cores).
#![allow(dead_code)] // each test binary uses a different part

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{channel, Receiver};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use serde_json::Value;

pub const INNER_ENV: &str = "GMAH_GRAPH_TEST_INNER";

/// One graph at a time in this process (the cases re-run themselves in child processes).
pub static SERIAL: Mutex<()> = Mutex::new(());

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `target/release`, where cargo puts the workspace's binaries next to `deps/<this test>`.
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("the test runs from target/<profile>/deps")
        .to_path_buf();
    for bin in ["gmah-launch", "sim_node", "robot_node", "coordinator_node"] {
        assert!(
            dir.join(bin).is_file(),
            "{} is missing: build the binaries first with `cargo build --release --workspace --bins`",
            dir.join(bin).display()
        );
    }
    dir
}

/// Runs test `name` in a fresh network namespace (re-executing this test binary) and returns
/// false; inside the namespace returns true so the caller runs the body.
pub fn in_netns(name: &str, domain: u16, limit: Duration) -> bool {
    if std::env::var_os(INNER_ENV).is_some() {
        return true;
    }
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let exe = std::env::current_exe().expect("test executable path");
    let flag = if nix::unistd::geteuid().is_root() {
        "-n"
    } else {
        "-rn"
    };
    let script = "ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo && exec \"$@\"";
    use std::os::unix::process::CommandExt;
    let mut child = Command::new("unshare")
        .args([flag, "sh", "-c", script, "sh"])
        .arg(&exe)
        .args(["--exact", name, "--nocapture", "--test-threads=1"])
        .env(INNER_ENV, "1")
        .env("ROS_DOMAIN_ID", domain.to_string())
        .env(
            "RUST_LOG",
            "warn,rustdds=off,ros2_client=error,gmah_nodes=info",
        )
        .process_group(0)
        .spawn()
        .expect("run unshare (needs root or user namespaces)");
    let start = Instant::now();
    loop {
        if let Some(status) = child.try_wait().expect("wait for the netns child") {
            assert!(
                status.success(),
                "{name} failed inside its network namespace: {status}"
            );
            return false;
        }
        if start.elapsed() > limit {
            let _ = kill(Pid::from_raw(-(child.id() as i32)), Signal::SIGKILL);
            let _ = child.wait();
            panic!("{name} took longer than {limit:?}; its process group was killed");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A running `gmah-launch --json` in its own process group.
pub struct Launch {
    pub child: Child,
    pub episodes: Receiver<Value>,
    log: Arc<Mutex<Vec<String>>>,
    pub summary: Arc<Mutex<Option<Value>>>,
}

impl Launch {
    pub fn start(args: &[&str]) -> Launch {
        Launch::start_file(&repo().join("launch_configs/default.yaml"), args)
    }

    /// `gmah-launch FILE --json ARGS...`.
    pub fn start_file(file: &Path, args: &[&str]) -> Launch {
        use std::os::unix::process::CommandExt;
        let mut child = Command::new(bin_dir().join("gmah-launch"))
            .arg(file)
            .arg("--json")
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .process_group(0)
            .spawn()
            .expect("start gmah-launch");
        let (tx, episodes) = channel();
        let summary = Arc::new(Mutex::new(None));
        let stdout = child.stdout.take().expect("piped stdout");
        let sum = summary.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                let v: Value = serde_json::from_str(&line).unwrap_or_else(|e| {
                    panic!("gmah-launch --json printed a non-JSON line `{line}`: {e}")
                });
                if v.get("summary").is_some() {
                    *sum.lock().expect("summary lock") = Some(v);
                } else if tx.send(v).is_err() {
                    break;
                }
            }
        });
        let log = Arc::new(Mutex::new(Vec::new()));
        let stderr = child.stderr.take().expect("piped stderr");
        let l = log.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if std::env::var_os("GMAH_TEST_ECHO").is_some() {
                    eprintln!("{line}");
                }
                l.lock().expect("log lock").push(line);
            }
        });
        Launch {
            child,
            episodes,
            log,
            summary,
        }
    }

    pub fn next_episode(&self, within: Duration) -> Value {
        self.episodes.recv_timeout(within).unwrap_or_else(|_| {
            panic!(
                "no episode within {within:?}; log tail:\n{}",
                self.log_tail(40)
            )
        })
    }

    pub fn log_lines(&self) -> Vec<String> {
        self.log.lock().expect("log lock").clone()
    }

    /// The launcher's `--json` summary line (panics if the run printed none).
    pub fn summary_line(&self) -> Value {
        self.summary
            .lock()
            .expect("summary lock")
            .clone()
            .expect("a summary line")
    }

    pub fn log_tail(&self, n: usize) -> String {
        let lines = self.log_lines();
        lines[lines.len().saturating_sub(n)..].join("\n")
    }

    /// Waits for a log line containing `needle` (the `k`-th such line, 1-based).
    pub fn wait_log(&self, needle: &str, k: usize, within: Duration) -> String {
        let start = Instant::now();
        loop {
            let hits: Vec<String> = self
                .log_lines()
                .into_iter()
                .filter(|l| l.contains(needle))
                .collect();
            if hits.len() >= k {
                return hits[k - 1].clone();
            }
            assert!(
                start.elapsed() < within,
                "no log line {k} with `{needle}` within {within:?}; log tail:\n{}",
                self.log_tail(40)
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The pid of launch label `label` (e.g. `robot_node-4`) from its k-th start line.
    pub fn pid_of(&self, label: &str, k: usize) -> i32 {
        let line = self.wait_log(
            &format!("[{label}]: process started with pid ["),
            k,
            Duration::from_secs(10),
        );
        line.rsplit('[')
            .next()
            .and_then(|s| s.trim_end_matches(']').parse().ok())
            .unwrap_or_else(|| panic!("no pid in `{line}`"))
    }

    /// SIGINT, as Ctrl-C would; returns the exit code.
    pub fn interrupt(mut self, within: Duration) -> (i32, Vec<String>) {
        let _ = kill(Pid::from_raw(self.child.id() as i32), Signal::SIGINT);
        let code = self.wait(within);
        (code, self.log_lines())
    }

    pub fn wait(&mut self, within: Duration) -> i32 {
        let start = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().expect("wait for gmah-launch") {
                // Give the reader threads a moment to drain the pipes.
                std::thread::sleep(Duration::from_millis(100));
                return status.code().unwrap_or(-1);
            }
            assert!(
                start.elapsed() < within,
                "gmah-launch did not exit within {within:?}; log tail:\n{}",
                self.log_tail(40)
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Launch {
    fn drop(&mut self) {
        // The launcher and every node it started share its process group.
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = kill(Pid::from_raw(-(self.child.id() as i32)), Signal::SIGKILL);
            let _ = self.child.wait();
        }
    }
}

pub fn assert_no_panics(log: &[String]) {
    let panics: Vec<&String> = log.iter().filter(|l| l.contains("panicked")).collect();
    assert!(panics.is_empty(), "a node panicked:\n{panics:#?}");
}

/// A healthy run logs no error: e.g. ros2-client's "Publisher ... not known to node", which a
/// per-step `get_subscription_count` on an unread topic printed three times a step (issue 18).
pub fn assert_no_errors(log: &[String]) {
    let errors: Vec<&String> = log.iter().filter(|l| l.contains("[ERROR]")).collect();
    assert!(
        errors.is_empty(),
        "{} error line(s) in a healthy run, the first:\n{:#?}",
        errors.len(),
        &errors[..errors.len().min(5)]
    );
}
