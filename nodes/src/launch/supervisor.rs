//! The process supervisor of `gmah-launch`: starts every node of a resolved launch file as its own
//! process, prefixes its output like `ros2 launch` (`[robot_node-2] ...`), respawns nodes marked
//! `respawn`, stops everything on Ctrl-C or when a required (`on_exit: shutdown`) node ends
//! (SIGINT, then SIGTERM, then SIGKILL), and reports the episodes it hears on
//! `/sim/episode_stats`.
//!
//! Failing loudly (issue 17):
//! - Before anything starts: every executable must exist and the file must have a `sim_node`
//!   (the node that runs and reports episodes), else exit 2 at once instead of waiting for
//!   `--timeout`. Durations are range-checked ([`crate::duration`]).
//! - Every child dies with the launcher, even when it is SIGKILLed: `PR_SET_PDEATHSIG`.
//! - Respawn backs off (doubling from `respawn_delay`, at most [`MAX_BACKOFF`]); a node that
//!   exits within [`STARTUP_WINDOW`] of starting [`LaunchOptions::respawn_limit`] times in a row
//!   (or once, when it does not respawn and failed) fails the launch, quoting its last output.
//! - `--record-wire`: the recorder ending before the run does, or failing at its end, fails the
//!   launch (a lost recording must not go unnoticed).
//!
//! Exit code: 0 when the run ended normally; 1 when a required node failed, a node kept failing
//! at start-up, the recording was lost, fewer episodes than `--episodes` were reported, or
//! `--timeout` passed; 2 for bad arguments, launch files or missing executables; 130/143 when
//! stopped by SIGINT/SIGTERM.

use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{bail, Context as _};
use gmah_msgs::EpisodeStats;
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use tokio::io::{AsyncBufReadExt, AsyncRead, BufReader};
use tokio::sync::mpsc;

use super::file::{LaunchFile, ResolvedNode};
use super::record::{merge_recording, prepare_tap_dir};
use super::report::{info, print_episode, print_summary};
use crate::node::{NodeSetup, Received, RosNode, Shutdown};
use crate::params::Params;
use crate::ros_args::RosArgs;
use crate::tap::RECORD_DIR_ENV;
use crate::transport::{domain_id_from_env, stats_qos, topics};

/// What to launch and how (the command line of `gmah-launch`).
#[derive(Debug, Clone, Default)]
pub struct LaunchOptions {
    /// Launch file (YAML or `.launch.xml`).
    pub file: PathBuf,
    /// Sets the launch argument `episodes`; fewer reported episodes fail the launch.
    pub episodes: Option<u32>,
    /// Sets the launch argument `seed`.
    pub seed: Option<u64>,
    /// JSON lines on stdout, everything else on stderr.
    pub json: bool,
    /// Stop everything and fail after this many seconds.
    pub timeout: Option<f64>,
    /// Seconds between the stop stages (SIGINT, SIGTERM, SIGKILL).
    pub sigterm_timeout: f64,
    /// `--record FILE`: in-graph recording merged into FILE.
    pub record: Option<PathBuf>,
    /// `--record-wire FILE`: a `gmah-record record` process started before the nodes.
    pub record_wire: Option<PathBuf>,
    /// Launch arguments `NAME:=VALUE`.
    pub launch_args: Vec<String>,
    /// A respawning node that exits this many times in a row within [`STARTUP_WINDOW`] of
    /// starting fails the launch (0 means the default, [`DEFAULT_RESPAWN_LIMIT`]).
    pub respawn_limit: u32,
}

/// A process that ends sooner than this after it started failed at start-up (bad parameters,
/// a missing checkpoint, a port in use): respawning it at full speed would only loop.
pub const STARTUP_WINDOW: Duration = Duration::from_secs(5);
/// Start-up failures in a row after which a respawning node fails the launch.
pub const DEFAULT_RESPAWN_LIMIT: u32 = 5;
/// The respawn delay doubles after each start-up failure, up to this.
pub const MAX_BACKOFF: Duration = Duration::from_secs(10);
/// The shortest delay the backoff doubles from (a `respawn_delay` of 0 would not back off).
const MIN_BACKOFF: Duration = Duration::from_millis(250);
/// Lines of a child's output kept to quote when it fails.
const TAIL_LINES: usize = 8;
/// The longest `--sigterm-timeout`.
const MAX_GRACE_S: f64 = 3600.0;

/// The delay before respawn number `failures` in a row (0: the node ran for a while, so it gets
/// its plain `respawn_delay`).
pub fn respawn_backoff(respawn_delay: f64, failures: u32) -> Duration {
    let base = Duration::from_secs_f64(respawn_delay.clamp(0.0, super::parse::MAX_RESPAWN_DELAY_S));
    if failures == 0 {
        return base;
    }
    let doubled = base
        .max(MIN_BACKOFF)
        .saturating_mul(1u32 << (failures - 1).min(16));
    doubled.min(MAX_BACKOFF.max(base))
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

/// What a process is to the launch.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Role {
    /// A node of the launch file.
    Node,
    /// The `--record-wire` recorder: the run's recording dies with it.
    Recorder,
}

/// One launched process.
struct Proc {
    label: String,
    spec: ResolvedNode,
    program: PathBuf,
    role: Role,
    pid: Option<u32>,
    /// The process is running or a respawn is scheduled.
    alive: bool,
    /// When the current process was started.
    started_at: Option<Instant>,
    /// Exits in a row within [`STARTUP_WINDOW`] of starting.
    quick_exits: u32,
    /// The last lines it printed.
    tail: Arc<Mutex<VecDeque<String>>>,
}

impl Proc {
    /// The last lines the process printed, indented, for an error message.
    fn last_output(&self) -> String {
        let tail = self.tail.lock().unwrap_or_else(|e| e.into_inner());
        if tail.is_empty() {
            return " (it printed nothing)".to_string();
        }
        let lines: Vec<String> = tail.iter().map(|l| format!("\n    {l}")).collect();
        format!("; its last output:{}", lines.concat())
    }
}

/// Finds `exec`: a path as given, else next to this executable (where cargo puts every binary of
/// the workspace), else on PATH.
fn find_executable(exec: &str) -> Result<PathBuf, String> {
    let is_file = |p: &Path| p.is_file();
    if exec.contains('/') {
        let path = PathBuf::from(exec);
        return if is_file(&path) {
            Ok(path)
        } else {
            Err(format!("executable `{exec}` does not exist"))
        };
    }
    let beside = std::env::current_exe()
        .ok()
        .and_then(|me| me.parent().map(|dir| dir.join(exec)));
    if let Some(path) = beside.as_deref().filter(|p| is_file(p)) {
        return Ok(path.to_path_buf());
    }
    let on_path = std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths)
            .map(|dir| dir.join(exec))
            .find(|p| is_file(p))
    });
    on_path.ok_or_else(|| {
        format!(
            "executable `{exec}` not found next to gmah-launch ({}) or on PATH",
            beside
                .as_deref()
                .and_then(Path::parent)
                .map_or("?".to_string(), |d| d.display().to_string())
        )
    })
}

/// Copies a child's output line by line with its `[label] ` prefix, keeping the last lines.
fn forward<R: AsyncRead + Unpin + Send + 'static>(
    stream: R,
    label: String,
    to_stderr: bool,
    tail: Arc<Mutex<VecDeque<String>>>,
) -> tokio::task::JoinHandle<()> {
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
                    let mut tail = tail.lock().unwrap_or_else(|e| e.into_inner());
                    if tail.len() == TAIL_LINES {
                        tail.pop_front();
                    }
                    tail.push_back(text.to_string());
                }
            }
        }
    })
}

/// Has the kernel SIGKILL this (forked, not yet exec'd) child when the launcher ends, however it
/// ends: a SIGKILLed launcher cannot stop its children itself, and without this they ran on
/// under pid 1 for good. The signal is tied to the forking *thread*; the launcher's runtime is
/// single-threaded, so that thread is the launcher's main thread. If the launcher died between
/// fork and `prctl`, the child's parent is already someone else: give up at once.
fn die_with_parent(parent: i32) -> std::io::Result<()> {
    nix::sys::prctl::set_pdeathsig(Signal::SIGKILL).map_err(std::io::Error::from)?;
    if nix::unistd::getppid().as_raw() != parent {
        return Err(std::io::Error::from_raw_os_error(nix::libc::ESRCH));
    }
    Ok(())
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
    let tail = proc.tail.clone();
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
        let parent = std::process::id() as i32;
        // SAFETY: the closure runs between fork and exec and only makes two system calls
        // (prctl, getppid), both async-signal-safe; it allocates nothing.
        unsafe {
            cmd.pre_exec(move || die_with_parent(parent));
        }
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
        tail.lock().unwrap_or_else(|e| e.into_inner()).clear();
        let mut readers = Vec::new();
        if let Some(out) = child.stdout.take() {
            readers.push(forward(out, label.clone(), to_stderr, tail.clone()));
        }
        if let Some(err) = child.stderr.take() {
            readers.push(forward(err, label.clone(), to_stderr, tail.clone()));
        }
        let _ = events.send(Event::Started { idx, pid });
        let status = child.wait().await;
        // Let the last lines through before reporting the exit (they say why it failed); a
        // grandchild holding the pipes open must not hold up the report.
        for reader in readers {
            let _ = tokio::time::timeout(Duration::from_secs(1), reader).await;
        }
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

/// Why the launch is stopping.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Stop {
    RequiredExited {
        failed: bool,
    },
    /// A node could not be started, or kept failing at start-up.
    StartFailed,
    /// The `--record-wire` recorder ended before the run did.
    RecorderDied,
    Signal(i32),
    Timeout,
    AllExited,
}

/// The launch file resolved into processes, checked before anything starts.
fn prepare(cli: &LaunchOptions) -> anyhow::Result<(Vec<Proc>, Option<PathBuf>)> {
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
    // The sim runs the episodes and reports them; without it the launch could only wait for
    // --timeout.
    let is_sim = |n: &ResolvedNode| Path::new(&n.exec).file_name() == Some("sim_node".as_ref());
    if !nodes.iter().any(is_sim) {
        bail!(
            "{}: no `sim_node` in this launch file ({} node(s): {}): nothing would run or report episodes",
            cli.file.display(),
            nodes.len(),
            nodes.iter().map(|n| n.exec.as_str()).collect::<Vec<_>>().join(", ")
        );
    }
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
    let mut roles = vec![Role::Node; nodes.len()];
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
        roles.insert(0, Role::Recorder);
    }
    let mut procs = Vec::new();
    for (i, (spec, role)) in nodes.into_iter().zip(roles).enumerate() {
        let label = format!("{}-{}", spec.exec, i + 1);
        let program = find_executable(&spec.exec).map_err(|e| anyhow::anyhow!("[{label}]: {e}"))?;
        procs.push(Proc {
            label,
            program,
            spec,
            role,
            pid: None,
            alive: true,
            started_at: None,
            quick_exits: 0,
            tail: Arc::new(Mutex::new(VecDeque::new())),
        });
    }
    Ok((procs, tap_dir))
}

/// Runs a launch to its end and returns the exit code. `Err` is for everything found wrong
/// before any process started (exit code 2).
pub async fn run(cli: LaunchOptions) -> anyhow::Result<u8> {
    let mut shutdown = Shutdown::register()?;
    let timeout = cli
        .timeout
        .map(|t| crate::duration::from_secs("--timeout", t, crate::duration::FLAG_SECONDS))
        .transpose()?;
    let grace =
        crate::duration::from_secs("--sigterm-timeout", cli.sigterm_timeout, 0.0..=MAX_GRACE_S)?;
    let respawn_limit = if cli.respawn_limit == 0 {
        DEFAULT_RESPAWN_LIMIT
    } else {
        cli.respawn_limit
    };
    let (mut procs, tap_dir) = prepare(&cli)?;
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
    let deadline = timeout.map(|t| tokio::time::Instant::now() + t);
    let mut stats: BTreeMap<u32, EpisodeStats> = BTreeMap::new();
    let mut stop: Option<Stop> = None;
    let mut kill_stage = 0u8; // 0 none, 1 SIGINT sent, 2 SIGTERM sent, 3 SIGKILL sent
    let mut next_escalation: Option<tokio::time::Instant> = None;
    let mut recording_lost = false;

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
                        // A stopped (SIGSTOPped) process only acts on SIGKILL once continued.
                        let _ = kill(Pid::from_raw(pid as i32), Signal::SIGCONT);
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
                    p.started_at = Some(Instant::now());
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
                    if stop.is_none() {
                        begin_stop = Some(Stop::StartFailed);
                    }
                }
                Some(Event::Exited { idx, pid, code, signal }) => {
                    let p = &mut procs[idx];
                    p.pid = None;
                    let clean = code == Some(0);
                    let quick = p.started_at.take().is_some_and(|t| t.elapsed() < STARTUP_WINDOW);
                    let why = match (code, signal) {
                        (Some(c), _) => format!("exit code {c}"),
                        (None, Some(s)) => format!("killed by signal {s}"),
                        _ => "unknown status".to_string(),
                    };
                    if clean {
                        info(json, &format!("[{}]: process has finished cleanly [pid {pid}]", p.label));
                    } else {
                        let msg = format!("[{}]: process has died [pid {pid}, {why}, cmd '{} {}']", p.label, p.program.display(), p.spec.argv.join(" "));
                        if stop.is_some() { info(json, &msg) } else { eprintln!("[ERROR] [launch]: {msg}") }
                    }
                    p.quick_exits = if quick { p.quick_exits + 1 } else { 0 };
                    if p.role == Role::Recorder {
                        p.alive = false;
                        if stop.is_none() {
                            eprintln!("[ERROR] [launch]: [{}]: the wire recorder ended before the run ({why}): the recording of this run is lost{}", p.label, p.last_output());
                            begin_stop = Some(Stop::RecorderDied);
                        } else if !clean {
                            eprintln!("[ERROR] [launch]: [{}]: the wire recorder failed while finishing ({why}){}", p.label, p.last_output());
                            recording_lost = true;
                        }
                    } else if stop.is_none() && p.spec.respawn {
                        if p.quick_exits >= respawn_limit {
                            p.alive = false;
                            eprintln!(
                                "[ERROR] [launch]: [{}]: ended {} times in a row within {} s of starting ({why}); not respawning it again{}",
                                p.label, p.quick_exits, STARTUP_WINDOW.as_secs(), p.last_output()
                            );
                            begin_stop = Some(Stop::StartFailed);
                        } else {
                            let delay = respawn_backoff(p.spec.respawn_delay, p.quick_exits);
                            info(json, &format!("[{}]: respawning in {:.2} s", p.label, delay.as_secs_f64()));
                            spawn(idx, p, delay, json, events_tx.clone());
                        }
                    } else {
                        p.alive = false;
                        if stop.is_none() && p.spec.required {
                            if !clean {
                                eprintln!("[ERROR] [launch]: [{}]: a required node failed ({why}){}", p.label, p.last_output());
                            }
                            begin_stop = Some(Stop::RequiredExited { failed: !clean });
                        } else if stop.is_none() && !clean && quick {
                            // A node that cannot even start means a broken launch file or
                            // parameters: fail now rather than run without it.
                            eprintln!("[ERROR] [launch]: [{}]: failed at start-up ({why}){}", p.label, p.last_output());
                            begin_stop = Some(Stop::StartFailed);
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
                    let _ = kill(Pid::from_raw(pid as i32), Signal::SIGCONT);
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
    if let (Some(dir), Some(path)) = (&tap_dir, &cli.record) {
        match merge_recording(dir, path) {
            Ok(summary) => info(json, &summary),
            Err(e) => {
                eprintln!("[ERROR] [launch]: recording: {e:#}");
                recording_lost = true;
            }
        }
    }
    let elapsed = started.elapsed().as_secs_f64();
    let stop = stop.unwrap_or(Stop::AllExited);
    let code = match stop {
        Stop::Signal(2) => 130,
        Stop::Signal(_) => 143,
        Stop::Timeout => 1,
        Stop::StartFailed => {
            eprintln!("[ERROR] [launch]: a node could not be started or kept failing at start-up");
            1
        }
        Stop::RecorderDied => 1,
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
    let code = if recording_lost && code == 0 {
        eprintln!("[ERROR] [launch]: the recording of this run was lost");
        1
    } else {
        code
    };
    info(
        json,
        &format!("done after {elapsed:.1} s ({stop:?}), exit code {code}"),
    );
    Ok(code)
}
