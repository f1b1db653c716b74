//! `gmah-launch FILE [--episodes N] [--seed S] [--json] [--netns] [NAME:=VALUE...]`: starts
//! every node of a launch file (ROS 2 YAML or XML format, see `gmah_nodes::launch`) as its own
//! process, prefixes their output like `ros2 launch` (`[robot_node-2] ...`), respawns nodes marked
//! `respawn`, stops everything on Ctrl-C or when a required (`on_exit: shutdown`) node ends, and
//! reports the episodes it hears on `/sim/episode_stats`.
//!
//! The launcher is itself a DDS participant (it subscribes to the episode stats), so it must run
//! in the same network as the nodes. On these machines loopback has no multicast: `--netns` runs
//! the whole launch in a private network namespace with multicast on loopback (needs root or
//! user namespaces), which is also what keeps test runs from seeing each other.
//!
//! Exit code: 0 when the run ended normally; 1 when a required node failed, fewer episodes than
//! `--episodes` were reported, or `--timeout` passed; 2 for bad arguments or launch files;
//! 130/143 when stopped by SIGINT/SIGTERM.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{ExitCode, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context as _};
use clap::Parser;
use gmah_msgs::EpisodeStats;
use gmah_nodes::launch::{LaunchFile, ResolvedNode};
use gmah_nodes::node::{median_p99, NodeSetup, Received, RosNode, Shutdown};
use gmah_nodes::params::Params;
use gmah_nodes::ros_args::RosArgs;
use gmah_nodes::tap::{part_files, RECORD_DIR_ENV};
use gmah_nodes::transport::{domain_id_from_env, stats_qos, topics};
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use tokio::io::{AsyncBufReadExt, AsyncRead, BufReader};
use tokio::sync::mpsc;

#[derive(Parser, Debug)]
#[command(
    version,
    about = "Start a GMAH-ROS launch file: every node its own process"
)]
struct Cli {
    /// Launch file (ROS 2 YAML launch format, or its `.launch.xml` twin).
    file: PathBuf,
    /// Episodes to run (sets the launch argument `episodes`).
    #[arg(long)]
    episodes: Option<u32>,
    /// Seed of the run (sets the launch argument `seed`).
    #[arg(long)]
    seed: Option<u64>,
    /// One JSON line per episode and a final summary line on stdout; node output goes to stderr.
    #[arg(long)]
    json: bool,
    /// Run inside a private network namespace with loopback multicast (re-executes itself
    /// under `unshare -n`).
    #[arg(long)]
    netns: bool,
    /// Stop everything and fail after this many seconds.
    #[arg(long)]
    timeout: Option<f64>,
    /// Seconds to wait after SIGINT before SIGTERM, and after SIGTERM before SIGKILL.
    #[arg(long, default_value_t = 5.0)]
    sigterm_timeout: f64,
    /// Record every topic the graph publishes to this MCAP file: each node writes what it
    /// publishes to a part file in FILE.parts/ (`GMAH_RECORD_DIR`, see `gmah_nodes::tap`), and
    /// the launcher merges them into FILE when the run ends (`gmah-record merge`).
    #[arg(long, value_name = "FILE.mcap")]
    record: Option<PathBuf>,
    /// Record from the wire instead: start `gmah-record record -o FILE` before the nodes (it
    /// also catches publishers outside the launch file, but costs the lockstep more CPU).
    #[arg(long, value_name = "FILE.mcap", conflicts_with = "record")]
    record_wire: Option<PathBuf>,
    /// Launch arguments `NAME:=VALUE`.
    #[arg(value_name = "NAME:=VALUE")]
    launch_args: Vec<String>,
}

const NETNS_ENV: &str = "GMAH_LAUNCH_IN_NETNS";

fn main() -> ExitCode {
    let cli = Cli::parse();
    let _ = env_logger::Builder::from_env(
        env_logger::Env::default().default_filter_or("warn,rustdds=off,ros2_client=error"),
    )
    .try_init();
    if cli.netns && std::env::var_os(NETNS_ENV).is_none() {
        let err = reexec_in_netns();
        eprintln!("[ERROR] [launch]: {err:#}");
        return ExitCode::from(2);
    }
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("[ERROR] [launch]: cannot start the tokio runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    match runtime.block_on(run(cli)) {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("[ERROR] [launch]: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// Replaces this process with `unshare -n sh -c '<loopback multicast set-up>; exec gmah-launch
/// ARGS'` (`-rn`, a user namespace, when not root). Returns only on failure.
fn reexec_in_netns() -> anyhow::Error {
    use std::os::unix::process::CommandExt;
    let exe = match std::env::current_exe() {
        Ok(exe) => exe,
        Err(e) => return anyhow::anyhow!("cannot find my own executable: {e}"),
    };
    let flags = if nix::unistd::geteuid().is_root() {
        "-n"
    } else {
        "-rn"
    };
    let script = "ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo && exec \"$@\"";
    let err = std::process::Command::new("unshare")
        .args([flags, "sh", "-c", script, "sh"])
        .arg(exe)
        .args(std::env::args_os().skip(1))
        .env(NETNS_ENV, "1")
        .exec();
    anyhow::anyhow!("cannot run `unshare {flags}` for --netns: {err}")
}

/// What the supervisor hears about.
enum Event {
    Started {
        idx: usize,
        pid: u32,
    },
    SpawnFailed {
        idx: usize,
        error: String,
    },
    Exited {
        idx: usize,
        pid: u32,
        code: Option<i32>,
        signal: Option<i32>,
    },
    Stats(Received<EpisodeStats>),
}

/// One launched node.
struct Proc {
    label: String,
    spec: ResolvedNode,
    program: PathBuf,
    pid: Option<u32>,
    /// The process is running or a respawn is scheduled.
    alive: bool,
}

/// `exec` next to this executable (where cargo puts every binary of the workspace), else PATH.
fn locate(exec: &str) -> PathBuf {
    if exec.contains('/') {
        return PathBuf::from(exec);
    }
    std::env::current_exe()
        .ok()
        .and_then(|me| me.parent().map(|dir| dir.join(exec)))
        .filter(|p| p.is_file())
        .unwrap_or_else(|| PathBuf::from(exec))
}

/// The part folder of `--record FILE`: `FILE.parts/`, emptied of part files a previous run left.
fn prepare_tap_dir(file: &Path) -> anyhow::Result<PathBuf> {
    let mut name = file.as_os_str().to_owned();
    name.push(".parts");
    let dir = PathBuf::from(name);
    std::fs::create_dir_all(&dir)
        .with_context(|| format!("--record: creating the part folder {}", dir.display()))?;
    for stale in part_files(&dir)? {
        std::fs::remove_file(&stale)
            .with_context(|| format!("--record: removing the old part {}", stale.display()))?;
    }
    Ok(dir)
}

/// Runs `gmah-record merge DIR -o FILE` and removes the part folder when it succeeded; returns
/// the line to report.
fn merge_recording(dir: &Path, file: &Path) -> anyhow::Result<String> {
    let started = Instant::now();
    let out = std::process::Command::new(locate("gmah-record"))
        .arg("merge")
        .arg(dir)
        .arg("-o")
        .arg(file)
        .arg("--json")
        .output()
        .context("starting gmah-record merge")?;
    if !out.status.success() {
        bail!(
            "gmah-record merge {} failed ({}), the parts are kept: {}",
            dir.display(),
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    let summary: serde_json::Value =
        serde_json::from_slice(&out.stdout).context("reading gmah-record merge's summary")?;
    let messages: u64 = summary["messages"]
        .as_object()
        .map_or(0, |m| m.values().filter_map(|v| v.as_u64()).sum());
    std::fs::remove_dir_all(dir)
        .with_context(|| format!("removing the part folder {}", dir.display()))?;
    Ok(format!(
        "recorded {messages} messages on {} topics from {} nodes into {} (merged in {:.2} s)",
        summary["messages"].as_object().map_or(0, |m| m.len()),
        summary["parts"],
        file.display(),
        started.elapsed().as_secs_f64()
    ))
}

/// Copies a child's output line by line with its `[label] ` prefix.
fn forward<R: AsyncRead + Unpin + Send + 'static>(stream: R, label: String, to_stderr: bool) {
    tokio::spawn(async move {
        let mut reader = BufReader::new(stream);
        let mut line = Vec::new();
        loop {
            line.clear();
            match reader.read_until(b'\n', &mut line).await {
                Ok(0) | Err(_) => break,
                Ok(_) => {
                    let text = String::from_utf8_lossy(&line);
                    let text = text.trim_end_matches(['\n', '\r']);
                    if to_stderr {
                        eprintln!("[{label}] {text}");
                    } else {
                        println!("[{label}] {text}");
                    }
                }
            }
        }
    });
}

fn spawn(
    idx: usize,
    proc: &Proc,
    delay: Duration,
    to_stderr: bool,
    events: mpsc::UnboundedSender<Event>,
) {
    let program = proc.program.clone();
    let spec = proc.spec.clone();
    let label = proc.label.clone();
    tokio::spawn(async move {
        if !delay.is_zero() {
            tokio::time::sleep(delay).await;
        }
        let mut cmd = tokio::process::Command::new(&program);
        cmd.args(&spec.argv)
            .envs(spec.env.iter().cloned())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .kill_on_drop(true);
        let mut child = match cmd.spawn() {
            Ok(child) => child,
            Err(e) => {
                let _ = events.send(Event::SpawnFailed {
                    idx,
                    error: format!("{}: {e}", program.display()),
                });
                return;
            }
        };
        let pid = child.id().unwrap_or(0);
        if let Some(out) = child.stdout.take() {
            forward(out, label.clone(), to_stderr);
        }
        if let Some(err) = child.stderr.take() {
            forward(err, label.clone(), to_stderr);
        }
        let _ = events.send(Event::Started { idx, pid });
        let status = child.wait().await;
        use std::os::unix::process::ExitStatusExt;
        let (code, signal) = match status {
            Ok(s) => (s.code(), s.signal()),
            Err(_) => (None, None),
        };
        let _ = events.send(Event::Exited {
            idx,
            pid,
            code,
            signal,
        });
    });
}

fn info(json: bool, msg: &str) {
    if json {
        eprintln!("[INFO] [launch]: {msg}");
    } else {
        println!("[INFO] [launch]: {msg}");
    }
}

fn episode_json(s: &EpisodeStats) -> serde_json::Value {
    let mut lat = s.step_latency_us.clone();
    let (median, p99) = median_p99(&mut lat);
    serde_json::json!({
        "episode": s.episode,
        "seed": s.seed,
        "steps": s.steps,
        "team_return": s.team_return,
        "agent_returns": s.agent_returns,
        "trash_delivered": s.trash_delivered,
        "trash_total": s.trash_total,
        "full_clear": s.full_clear,
        "terminated": s.terminated,
        "truncated": s.truncated,
        "collisions": s.collisions,
        "action_hash": format!("{:016x}", s.action_hash),
        "action_timeouts": s.action_timeouts.iter().sum::<u32>(),
        "action_timeouts_per_robot": s.action_timeouts,
        "rejected_messages": s.rejected_messages,
        "steps_per_s": f64::from(s.steps) / s.wall_time_s.max(1e-9),
        "step_latency_median_us": median,
        "step_latency_p99_us": p99,
    })
}

fn summary_json(all: &BTreeMap<u32, EpisodeStats>) -> serde_json::Value {
    let n = all.len().max(1) as f64;
    let steps: u64 = all.values().map(|s| u64::from(s.steps)).sum();
    let wall: f64 = all.values().map(|s| s.wall_time_s).sum();
    let full = all.values().filter(|s| s.full_clear).count();
    let mut lat: Vec<f32> = all
        .values()
        .flat_map(|s| s.step_latency_us.iter().copied())
        .collect();
    let (median, p99) = median_p99(&mut lat);
    serde_json::json!({
        "summary": true,
        "episodes": all.len(),
        "team_return": all.values().map(|s| f64::from(s.team_return)).sum::<f64>() / n,
        "trash_delivered": all.values().map(|s| f64::from(s.trash_delivered)).sum::<f64>() / n,
        "full_clears": full,
        "full_clear_rate": full as f64 / n,
        "steps": steps,
        "steps_per_s": if wall > 0.0 { steps as f64 / wall } else { 0.0 },
        "step_latency_median_us": median,
        "step_latency_p99_us": p99,
        "action_timeouts": all.values().map(|s| s.action_timeouts.iter().map(|&t| u64::from(t)).sum::<u64>()).sum::<u64>(),
        "rejected_messages": all.values().map(|s| u64::from(s.rejected_messages)).sum::<u64>(),
    })
}

fn print_episode(json: bool, s: &EpisodeStats) {
    if json {
        println!("{}", episode_json(s));
        return;
    }
    let v = episode_json(s);
    println!(
        "[INFO] [launch]: episode {}: steps {}, team return {:.3}, trash delivered {}/{}{}, collisions {}, action timeouts {}, rejected {}, {:.0} steps/s, step latency median {:.0} us p99 {:.0} us",
        s.episode,
        s.steps,
        s.team_return,
        s.trash_delivered,
        s.trash_total,
        if s.full_clear { " (full clear)" } else { "" },
        s.collisions,
        v["action_timeouts"],
        s.rejected_messages,
        v["steps_per_s"].as_f64().unwrap_or(0.0),
        v["step_latency_median_us"].as_f64().unwrap_or(0.0),
        v["step_latency_p99_us"].as_f64().unwrap_or(0.0),
    );
}

fn print_summary(json: bool, all: &BTreeMap<u32, EpisodeStats>) {
    let v = summary_json(all);
    if json {
        println!("{v}");
        return;
    }
    let f = |k: &str| v[k].as_f64().unwrap_or(0.0);
    println!(
        "[INFO] [launch]: summary: {} episodes, team return {:.3} (mean), trash delivered {:.2} (mean), full clears {} ({:.0}%), steps {}, {:.0} steps/s, step latency median {:.0} us p99 {:.0} us, action timeouts {}, rejected {}",
        v["episodes"],
        f("team_return"),
        f("trash_delivered"),
        v["full_clears"],
        100.0 * f("full_clear_rate"),
        v["steps"],
        f("steps_per_s"),
        f("step_latency_median_us"),
        f("step_latency_p99_us"),
        v["action_timeouts"],
        v["rejected_messages"],
    );
}

/// Why the launch is stopping.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Stop {
    RequiredExited { failed: bool },
    Signal(i32),
    Timeout,
    AllExited,
}

async fn run(cli: Cli) -> anyhow::Result<u8> {
    let mut shutdown = Shutdown::register()?;
    let file = LaunchFile::load(&cli.file)?;
    let mut overrides = BTreeMap::new();
    for arg in &cli.launch_args {
        let Some((name, value)) = arg.split_once(":=") else {
            bail!("launch argument `{arg}`: expected NAME:=VALUE");
        };
        overrides.insert(name.to_string(), value.to_string());
    }
    if let Some(n) = cli.episodes {
        overrides.insert("episodes".into(), n.to_string());
    }
    if let Some(s) = cli.seed {
        overrides.insert("seed".into(), s.to_string());
    }
    let mut nodes = file
        .resolve(&overrides)
        .with_context(|| format!("resolving {}", cli.file.display()))?;
    let tap_dir = match &cli.record {
        Some(path) => {
            let dir = prepare_tap_dir(path)?;
            for spec in &mut nodes {
                spec.env
                    .push((RECORD_DIR_ENV.to_string(), dir.display().to_string()));
            }
            Some(dir)
        }
        None => None,
    };
    if let Some(path) = &cli.record_wire {
        nodes.insert(
            0,
            ResolvedNode {
                exec: "gmah-record".into(),
                argv: vec!["record".into(), "-o".into(), path.display().to_string()],
                respawn: false,
                respawn_delay: 0.0,
                required: false,
                env: Vec::new(),
            },
        );
    }
    let json = cli.json;

    // The launcher's own participant: it only listens to the episode stats.
    let setup = NodeSetup {
        args: RosArgs::default(),
        namespace: "/".into(),
        name: "gmah_launch".into(),
        params: Params::default(),
        domain: domain_id_from_env()?,
    };
    let mut node = RosNode::start(setup)?;
    let (events_tx, mut events) = mpsc::unbounded_channel();
    node.subscribe(
        topics::EPISODE_STATS,
        stats_qos(),
        events_tx.clone(),
        Event::Stats,
    )?;

    let mut procs: Vec<Proc> = nodes
        .into_iter()
        .enumerate()
        .map(|(i, spec)| Proc {
            label: format!("{}-{}", spec.exec, i + 1),
            program: locate(&spec.exec),
            spec,
            pid: None,
            alive: true,
        })
        .collect();
    info(
        json,
        &format!(
            "launching {} ({} nodes) on ROS_DOMAIN_ID {}",
            cli.file.display(),
            procs.len(),
            node.setup.domain
        ),
    );
    for (idx, proc) in procs.iter().enumerate() {
        spawn(idx, proc, Duration::ZERO, json, events_tx.clone());
    }

    let started = Instant::now();
    let deadline = cli
        .timeout
        .map(|t| tokio::time::Instant::now() + Duration::from_secs_f64(t.max(0.0)));
    let mut stats: BTreeMap<u32, EpisodeStats> = BTreeMap::new();
    let mut stop: Option<Stop> = None;
    let mut kill_stage = 0u8; // 0 none, 1 SIGINT sent, 2 SIGTERM sent, 3 SIGKILL sent
    let mut next_escalation: Option<tokio::time::Instant> = None;
    let grace = Duration::from_secs_f64(cli.sigterm_timeout.max(0.0));

    loop {
        if stop.is_some() && procs.iter().all(|p| !p.alive) {
            break;
        }
        if stop.is_none() && procs.iter().all(|p| !p.alive) {
            stop = Some(Stop::AllExited);
            break;
        }
        let escalate = async {
            match next_escalation {
                Some(t) => tokio::time::sleep_until(t).await,
                None => std::future::pending().await,
            }
        };
        let timeout = async {
            match deadline {
                Some(t) if stop.is_none() => tokio::time::sleep_until(t).await,
                _ => std::future::pending().await,
            }
        };
        let mut begin_stop: Option<Stop> = None;
        tokio::select! {
            signal = shutdown.recv() => {
                info(json, &format!("{signal} received, stopping every node"));
                let num = if signal == "SIGINT" { 2 } else { 15 };
                if stop.is_some() { next_escalation = Some(tokio::time::Instant::now()); }
                begin_stop = Some(Stop::Signal(num));
            }
            _ = timeout => {
                info(json, &format!("--timeout {:.1} s passed, stopping every node", cli.timeout.unwrap_or(0.0)));
                begin_stop = Some(Stop::Timeout);
            }
            _ = escalate => {
                let (sig, name) = match kill_stage {
                    1 => (Signal::SIGTERM, "SIGTERM"),
                    _ => (Signal::SIGKILL, "SIGKILL"),
                };
                for p in procs.iter().filter(|p| p.alive) {
                    if let Some(pid) = p.pid {
                        info(json, &format!("sending {name} to [{}] (pid {pid})", p.label));
                        let _ = kill(Pid::from_raw(pid as i32), sig);
                    }
                }
                kill_stage += 1;
                next_escalation = (kill_stage < 3).then(|| tokio::time::Instant::now() + grace);
            }
            event = events.recv() => match event {
                None => bail!("the launcher's event channel closed"),
                Some(Event::Started { idx, pid }) => {
                    let p = &mut procs[idx];
                    p.pid = Some(pid);
                    info(json, &format!("[{}]: process started with pid [{pid}]", p.label));
                    if stop.is_some() {
                        // Started while stopping (a respawn that was already scheduled).
                        let _ = kill(Pid::from_raw(pid as i32), Signal::SIGINT);
                    }
                }
                Some(Event::SpawnFailed { idx, error }) => {
                    let p = &mut procs[idx];
                    p.alive = false;
                    eprintln!("[ERROR] [launch]: [{}]: cannot start: {error}", p.label);
                    if p.spec.required && stop.is_none() {
                        begin_stop = Some(Stop::RequiredExited { failed: true });
                    }
                }
                Some(Event::Exited { idx, pid, code, signal }) => {
                    let p = &mut procs[idx];
                    p.pid = None;
                    let clean = code == Some(0);
                    if clean {
                        info(json, &format!("[{}]: process has finished cleanly [pid {pid}]", p.label));
                    } else {
                        let why = match (code, signal) {
                            (Some(c), _) => format!("exit code {c}"),
                            (None, Some(s)) => format!("killed by signal {s}"),
                            _ => "unknown status".to_string(),
                        };
                        let msg = format!("[{}]: process has died [pid {pid}, {why}, cmd '{} {}']", p.label, p.program.display(), p.spec.argv.join(" "));
                        if stop.is_some() { info(json, &msg) } else { eprintln!("[ERROR] [launch]: {msg}") }
                    }
                    if stop.is_none() && p.spec.respawn {
                        info(json, &format!("[{}]: respawning in {:.1} s", p.label, p.spec.respawn_delay));
                        spawn(idx, p, Duration::from_secs_f64(p.spec.respawn_delay), json, events_tx.clone());
                    } else {
                        p.alive = false;
                        if p.spec.required && stop.is_none() {
                            begin_stop = Some(Stop::RequiredExited { failed: !clean });
                        }
                    }
                }
                Some(Event::Stats(Ok((s, _)))) => {
                    if let std::collections::btree_map::Entry::Vacant(slot) = stats.entry(s.episode) {
                        print_episode(json, &s);
                        slot.insert(s);
                    }
                }
                Some(Event::Stats(Err(e))) => eprintln!("[WARN] [launch]: undecodable sample on {}: {e}", topics::EPISODE_STATS),
            }
        }
        if let (Some(why), None) = (begin_stop, stop) {
            stop = Some(why);
            for p in procs.iter().filter(|p| p.alive) {
                if let Some(pid) = p.pid {
                    let _ = kill(Pid::from_raw(pid as i32), Signal::SIGINT);
                }
            }
            kill_stage = 1;
            next_escalation = Some(tokio::time::Instant::now() + grace);
        }
    }
    // Episode stats published right before the sim ended may still be in flight.
    let settle = tokio::time::sleep(Duration::from_millis(200));
    tokio::pin!(settle);
    loop {
        tokio::select! {
            _ = &mut settle => break,
            event = events.recv() => {
                if let Some(Event::Stats(Ok((s, _)))) = event {
                    if let std::collections::btree_map::Entry::Vacant(slot) = stats.entry(s.episode) {
                        print_episode(json, &s);
                        slot.insert(s);
                    }
                }
            }
        }
    }
    node.shutdown().await;
    print_summary(json, &stats);
    let mut merge_failed = false;
    if let (Some(dir), Some(path)) = (&tap_dir, &cli.record) {
        match merge_recording(dir, path) {
            Ok(summary) => info(json, &summary),
            Err(e) => {
                eprintln!("[ERROR] [launch]: recording: {e:#}");
                merge_failed = true;
            }
        }
    }
    let elapsed = started.elapsed().as_secs_f64();
    let stop = stop.unwrap_or(Stop::AllExited);
    let code = match stop {
        Stop::Signal(2) => 130,
        Stop::Signal(_) => 143,
        Stop::Timeout => 1,
        Stop::RequiredExited { failed: true } => {
            eprintln!("[ERROR] [launch]: a required node failed");
            1
        }
        Stop::RequiredExited { failed: false } | Stop::AllExited => match cli.episodes {
            Some(n) if n > 0 && stats.len() < n as usize => {
                eprintln!(
                    "[ERROR] [launch]: {} of {n} episodes were reported on {}",
                    stats.len(),
                    topics::EPISODE_STATS
                );
                1
            }
            _ => 0,
        },
    };
    let code = if merge_failed && code == 0 { 1 } else { code };
    info(
        json,
        &format!("done after {elapsed:.1} s ({stop:?}), exit code {code}"),
    );
    Ok(code)
}
