//! `gmah-launch FILE [--episodes N] [--seed S] [--json] [--netns] [--hosts [--host GLOB=HOST]...
//! [--link GLOB:SETTINGS]...] [NAME:=VALUE...]`: starts
//! every node of a launch file (ROS 2 YAML or XML format, see `gmah_nodes::launch`) as its own
//! process, prefixes their output like `ros2 launch` (`[robot_node-2] ...`), respawns nodes marked
//! `respawn`, stops everything on Ctrl-C or when a required (`on_exit: shutdown`) node ends, and
//! reports the episodes it hears on `/sim/episode_stats`.
//!
//! A thin binary: the supervisor is `gmah_nodes::launch::supervisor` (exit codes there), `--netns`
//! is `gmah_nodes::launch::netns`, `--hosts`/`--link` are `gmah_nodes::launch::hosts`.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use gmah_nodes::launch::{netns, LaunchOptions};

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
    /// A fleet on an emulated network (needs root): every node on a network namespace "host" of
    /// its own (the launch file's `host` fields and `--host` group nodes onto one host), joined by
    /// veth pairs to a bridge in the launcher's private namespace, one address per host
    /// (10.77.0.N); DDS discovery is multicast over the bridge and each node's only interface is
    /// its host's. Every namespace goes at the end, also on Ctrl-C, failure or SIGKILL.
    #[arg(long)]
    hosts: bool,
    /// With --hosts: put the nodes matching GLOB (over node names: `sim`, `robot_0/robot`) on
    /// host HOST. Repeatable; later wins over earlier and over the launch file.
    #[arg(long = "host", value_name = "GLOB=HOST", requires = "hosts")]
    host_groups: Vec<String>,
    /// With --hosts: impair the links of the hosts whose name, or a node's name on them, matches
    /// GLOB: `loss=P%` (random UDP drops by nftables, each way), `rate=N[k|m|g]bit` or
    /// `unlimited` (tc tbf, each way), `delay=Nms`, `jitter=Nms` (tc netem: only where the
    /// kernel has sch_netem; refused with a clear error elsewhere). E.g.
    /// 'robot_*:loss=5%,rate=1mbit'. Repeatable; later settings win, after the launch file's
    /// `link` entries.
    #[arg(long = "link", value_name = "GLOB:SETTINGS", requires = "hosts")]
    links: Vec<String>,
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
    /// A respawning node that ends this many times in a row within 5 s of starting fails the
    /// launch (the respawn delay doubles after each, up to 10 s).
    #[arg(long, default_value_t = gmah_nodes::launch::supervisor::DEFAULT_RESPAWN_LIMIT, value_parser = clap::value_parser!(u32).range(1..))]
    respawn_limit: u32,
    /// Launch arguments `NAME:=VALUE`.
    #[arg(value_name = "NAME:=VALUE")]
    launch_args: Vec<String>,
}

impl From<Cli> for LaunchOptions {
    fn from(cli: Cli) -> LaunchOptions {
        LaunchOptions {
            file: cli.file,
            episodes: cli.episodes,
            seed: cli.seed,
            json: cli.json,
            timeout: cli.timeout,
            sigterm_timeout: cli.sigterm_timeout,
            record: cli.record,
            record_wire: cli.record_wire,
            launch_args: cli.launch_args,
            respawn_limit: cli.respawn_limit,
            hosts: cli.hosts,
            host_groups: cli.host_groups,
            links: cli.links,
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let _ = env_logger::Builder::from_env(
        env_logger::Env::default().default_filter_or("warn,rustdds=off,ros2_client=error"),
    )
    .try_init();
    if cli.hosts && !nix::unistd::geteuid().is_root() {
        eprintln!("[ERROR] [launch]: --hosts needs root: it creates network namespaces, veth pairs and a bridge (and nftables/tc rules for --link); run gmah-launch as root (e.g. with sudo), or drop --hosts to run every node on this host's loopback");
        return ExitCode::from(2);
    }
    if (cli.netns || cli.hosts) && !netns::inside() {
        let err = netns::reexec_in_netns();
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
    match runtime.block_on(gmah_nodes::launch::run(cli.into())) {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("[ERROR] [launch]: {e:#}");
            ExitCode::from(2)
        }
    }
}
