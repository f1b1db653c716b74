//! Runs one Python interop check (tests/interop/*.py) inside its own network namespace
//! (scripts/netns-run, SPEC 4.4) on its own ROS_DOMAIN_ID, with a timeout after which the check
//! is stopped by pid (SIGTERM, which makes it stop the nodes it started, then SIGKILL).
//!
//! Needs the node binaries (`cargo build --release --workspace --bins`, as scripts/test-all
//! does) and a Python with the interop packages: `.venv/bin/python` (or `GMAH_PYTHON`) after
//! `python3 -m venv .venv && .venv/bin/pip install cyclonedds mcap mcap-ros2-support`.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The log filter of every node a harness run starts.
const NODE_LOG_FILTER: &str = "warn,rustdds=off,ros2_client=error,gmah_nodes=info";

/// Multi-process checks run one at a time (the machine has 2 cores).
pub static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

#[allow(dead_code)]
fn python() -> PathBuf {
    let python = std::env::var_os("GMAH_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join(".venv/bin/python"));
    let ok = Command::new(&python)
        .args(["-c", "import cyclonedds, mcap, mcap_ros2"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "{} cannot import cyclonedds, mcap and mcap_ros2: run `python3 -m venv .venv && .venv/bin/pip install cyclonedds mcap mcap-ros2-support` (or set GMAH_PYTHON)",
        python.display()
    );
    python
}

/// Where the node binaries are: `GMAH_BIN_DIR`, else the profile folder this test runs from
/// (`<target>/release/deps/<test>`), which follows `CARGO_TARGET_DIR`.
pub fn bin_dir() -> PathBuf {
    let dir = std::env::var_os("GMAH_BIN_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            let exe = std::env::current_exe().expect("test executable path");
            exe.parent()
                .and_then(Path::parent)
                .expect("the test runs from <target>/<profile>/deps")
                .to_path_buf()
        });
    for exe in [
        "sim_node",
        "robot_node",
        "coordinator_node",
        "gmah-topic",
        "gmah-record",
    ] {
        assert!(
            dir.join(exe).exists(),
            "{} is missing: build the node binaries first (`cargo build --release --workspace --bins`, as scripts/test-all does)",
            dir.join(exe).display()
        );
    }
    dir
}

/// The Python of real ROS 2 (rclpy on rmw_fastrtps_cpp, gmah_msgs built from msgs/):
/// `.venv-ros2/bin/python` as `scripts/ros2-venv` sets it up (or `GMAH_ROS2_VENV`), and the
/// environment rclpy needs.
#[allow(dead_code)]
pub fn ros2_python() -> (PathBuf, Vec<(&'static str, String)>) {
    let venv = std::env::var_os("GMAH_ROS2_VENV")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join(".venv-ros2"));
    let python = venv.join("bin/python");
    let env = vec![
        // rosidl and rclpy find gmah_msgs and the RMW through the ament index.
        ("AMENT_PREFIX_PATH", venv.display().to_string()),
        ("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp".to_string()),
    ];
    let ok = Command::new(&python)
        .args([
            "-c",
            "import rclpy, gmah_msgs.msg, nav_msgs.msg, visualization_msgs.msg, mcap",
        ])
        .envs(env.iter().map(|(k, v)| (*k, v.as_str())))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "{} cannot import rclpy and gmah_msgs: run `scripts/ros2-venv` (as scripts/test-all does), or set GMAH_ROS2_VENV",
        python.display()
    );
    (python, env)
}

/// Runs `tests/interop/<script>` with `args` and returns its output; panics with the output
/// when it fails or times out.
#[allow(dead_code)]
pub fn run_check(script: &str, domain: u16, args: &[&str], timeout: Duration) -> String {
    run_check_with(python(), Vec::new(), script, domain, args, timeout)
}

/// [`run_check`] on real ROS 2's Python ([`ros2_python`]).
#[allow(dead_code)]
pub fn run_ros2_check(script: &str, domain: u16, args: &[&str], timeout: Duration) -> String {
    let (python, env) = ros2_python();
    run_check_with(python, env, script, domain, args, timeout)
}

fn run_check_with(
    python: PathBuf,
    env: Vec<(&'static str, String)>,
    script: &str,
    domain: u16,
    args: &[&str],
    timeout: Duration,
) -> String {
    let _guard = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let script_path = root().join("tests/interop").join(script);
    let logdir = std::env::temp_dir().join(format!("gmah-interop-{domain}-{}", std::process::id()));
    let mut child = Command::new(root().join("scripts/netns-run"))
        .arg(python)
        .envs(env.iter().map(|(k, v)| (*k, v.as_str())))
        .arg(&script_path)
        .args(args)
        .arg("--logdir")
        .arg(&logdir)
        .env("ROS_DOMAIN_ID", domain.to_string())
        .env("GMAH_BIN_DIR", bin_dir())
        // Fixed, not inherited: the checks read the nodes' info lines, whatever the caller's
        // RUST_LOG (scripts/test-all sets a quieter one).
        .env("RUST_LOG", NODE_LOG_FILTER)
        .env("PYTHONUNBUFFERED", "1")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("scripts/netns-run starts (needs root or unprivileged user namespaces)");
    let mut stdout = child.stdout.take().expect("piped stdout");
    let mut stderr = child.stderr.take().expect("piped stderr");
    let out_reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = stdout.read_to_string(&mut s);
        s
    });
    let err_reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = stderr.read_to_string(&mut s);
        s
    });
    let started = Instant::now();
    let mut timed_out = false;
    let status = loop {
        if let Some(status) = child.try_wait().expect("waiting for the check") {
            break status;
        }
        if started.elapsed() > timeout {
            timed_out = true;
            // SIGTERM first: the check then stops the graph it started.
            let _ = Command::new("kill")
                .args(["-TERM", &child.id().to_string()])
                .status();
            let grace = Instant::now();
            while grace.elapsed() < Duration::from_secs(8) {
                if child.try_wait().ok().flatten().is_some() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = child.kill();
            break child.wait().expect("waiting for the killed check");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let out = out_reader.join().unwrap_or_default();
    let err = err_reader.join().unwrap_or_default();
    let report = format!(
        "{script} ({:.1} s, logs in {}):\n{out}\n--- stderr ---\n{err}",
        started.elapsed().as_secs_f64(),
        logdir.display()
    );
    assert!(!timed_out, "timed out after {timeout:?}: {report}");
    assert!(status.success(), "failed with {status}: {report}");
    println!("{report}");
    out
}

/// The repository root, for tests that read files (not every test file does).
#[allow(dead_code)]
pub fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}
