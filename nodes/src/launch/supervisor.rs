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
//!   (or once with an error exit code, when it does not respawn) fails the launch, quoting its
//!   last output.
//! - `--record-wire`: the recorder ending before the run does, or failing at its end, fails the
//!   launch (a lost recording must not go unnoticed).
//!
//! Exit code: 0 when the run ended normally; 1 when a required node failed, a node kept failing
//! at start-up, the recording was lost, fewer episodes than `--episodes` were reported, or
//! `--timeout` passed; 2 for bad arguments, launch files or missing executables; 130/143 when
//! stopped by SIGINT/SIGTERM.

use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{bail, Context as _};
use gmah_msgs::EpisodeStats;
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use tokio::sync::mpsc;

use super::file::{LaunchFile, ResolvedNode};
use super::hosts::{
    link_from_file, links_json, parse_link, plan_hosts, Fleet, HostPlan, LinkSpec, LAUNCHER_ADDR,
};
use super::process::{find_executable, spawn, Event, Proc, Role};
use super::record::{merge_recording, prepare_tap_dir};
use super::report::{info, print_episode, print_summary};
use crate::node::{NodeSetup, RosNode, Shutdown};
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
    /// `--hosts`: every node on a network namespace "host" of its own (or grouped by the launch
    /// file's `host` fields and `host_groups`), joined by a bridge ([`super::hosts`]). The
    /// launcher must already run in its own namespace (the binary re-executes itself there).
    pub hosts: bool,
    /// `--host GLOB=HOST`: put the nodes matching GLOB on HOST.
    pub host_groups: Vec<String>,
    /// `--link GLOB:SETTINGS`: link impairments, after the launch file's `link` entries.
    pub links: Vec<String>,
}

/// The `--hosts` plan of a launch: its hosts and the links that apply.
struct FleetPlan {
    hosts: Vec<HostPlan>,
    links: Vec<LinkSpec>,
}

/// A process that ends sooner than this after it started failed at start-up (bad parameters,
/// a missing checkpoint, a port in use): respawning it at full speed would only loop.
pub const STARTUP_WINDOW: Duration = Duration::from_secs(5);
/// Start-up failures in a row after which a respawning node fails the launch.
pub const DEFAULT_RESPAWN_LIMIT: u32 = 5;
/// The respawn delay doubles after each start-up failure, up to this.
pub const MAX_BACKOFF: Duration = Duration::from_secs(10);
/// The longest `--sigterm-timeout`.
const MAX_GRACE_S: f64 = 3600.0;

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
/// What [`prepare`] sets up: the processes, the tap folder (`--record`), the hosts (`--hosts`)
/// and the decision-times folder.
/// Removes a folder of ours on every way out of [`run`].
struct RemoveDir(PathBuf);

impl Drop for RemoveDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

type Prepared = (Vec<Proc>, Option<PathBuf>, Option<FleetPlan>, PathBuf);

fn prepare(cli: &LaunchOptions) -> anyhow::Result<Prepared> {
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
    let fleet_plan = if cli.hosts {
        if cli.record_wire.is_some() {
            bail!("--record-wire cannot be used with --hosts (the wire recorder would sit on no host); use --record");
        }
        let mut links = Vec::new();
        for entry in &file.links {
            links.push(
                link_from_file(entry)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", cli.file.display()))?,
            );
        }
        for text in &cli.links {
            links.push(parse_link(text).map_err(anyhow::Error::msg)?);
        }
        let hosts = plan_hosts(&nodes, &cli.host_groups, &links).map_err(anyhow::Error::msg)?;
        Some(FleetPlan { hosts, links })
    } else {
        if !cli.links.is_empty() || !cli.host_groups.is_empty() {
            bail!("--link and --host need --hosts (links exist only between hosts)");
        }
        None
    };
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
    // Where the robots and the coordinator leave their decision times at exit (the summary's
    // `*_decision_us_*`); a fresh folder per launch, removed once read.
    let decisions_dir = std::env::temp_dir().join(format!("gmah-decisions-{}", std::process::id()));
    for spec in &mut nodes {
        spec.env.push((
            crate::decision_stats::DIR_ENV.to_string(),
            decisions_dir.display().to_string(),
        ));
    }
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
                node_name: "gmah_record".into(),
                host: None,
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
            netns: None,
        });
    }
    // Made last, so a launch refused above leaves nothing behind.
    if decisions_dir.exists() {
        std::fs::remove_dir_all(&decisions_dir)
            .with_context(|| format!("removing the stale {}", decisions_dir.display()))?;
    }
    std::fs::create_dir_all(&decisions_dir)
        .with_context(|| format!("creating {}", decisions_dir.display()))?;
    Ok((procs, tap_dir, fleet_plan, decisions_dir))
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
    let (mut procs, tap_dir, fleet_plan, decisions_dir) = prepare(&cli)?;
    let _remove_decisions = RemoveDir(decisions_dir.clone());
    let json = cli.json;

    // --hosts: the network first (it is removed when `fleet` is dropped, on every way out).
    let mut params = Params::default();
    let fleet = match &fleet_plan {
        Some(plan) => {
            if !super::netns::inside() {
                bail!("--hosts must run in the launcher's own network namespace (gmah-launch re-executes itself there; do not call the supervisor directly)");
            }
            let fleet = Fleet::build(&plan.hosts).context("setting up --hosts")?;
            for (hi, host) in plan.hosts.iter().enumerate() {
                for &ni in &host.nodes {
                    let p = &mut procs[ni];
                    p.netns = Some(fleet.netns(hi));
                    // Last, so it wins over the params files: the host's interface only.
                    p.spec.argv.extend([
                        "-p".to_string(),
                        format!("network_interfaces:=[\"{}\"]", host.address),
                    ]);
                }
            }
            for line in fleet.describe() {
                info(json, &line);
            }
            params.set(
                "network_interfaces",
                serde_yaml::Value::Sequence(vec![serde_yaml::Value::String(
                    LAUNCHER_ADDR.to_string(),
                )]),
                "--hosts".into(),
            );
            Some(fleet)
        }
        None => None,
    };

    // The launcher's own participant: it only listens to the episode stats.
    let setup = NodeSetup {
        args: RosArgs::default(),
        namespace: "/".into(),
        name: "gmah_launch".into(),
        params,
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
                            let delay = super::process::respawn_backoff(p.spec.respawn_delay, p.quick_exits);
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
                        } else if stop.is_none() && quick && code.is_some_and(|c| c != 0) {
                            // A node that exits with an error right after starting means a broken
                            // launch file or parameters: fail now rather than run without it. (A
                            // node killed by a signal was stopped by someone: not a start-up
                            // failure.)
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
    let mut extra = serde_json::Map::new();
    // Every node has ended: their decision-time files are complete.
    match crate::decision_stats::read_dir(&decisions_dir) {
        Ok((robots, coordinators)) => extra.extend(crate::decision_stats::summary_fields(
            &robots,
            &coordinators,
        )),
        Err(e) => eprintln!("[WARN] [launch]: decision times: {e:#}"),
    }
    if let (Some(fleet), Some(plan)) = (&fleet, &fleet_plan) {
        extra.insert("hosts".into(), fleet.hosts_json());
        extra.insert("links".into(), links_json(&plan.links, &plan.hosts));
    }
    print_summary(json, &stats, cli.episodes, extra);
    // Every node has ended: the hosts' namespaces go with their holders.
    drop(fleet);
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
