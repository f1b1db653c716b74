//! `gmah-record record -o FILE.mcap | info FILE.mcap | render --from FILE.mcap ...`: records a
//! running graph to MCAP the way `ros2 bag record -s mcap` does (ROS 2 `.msg` schemas, CDR
//! payloads), summarises a recording, and renders its `/sim/state` as frames, a GIF and
//! per-robot visitation heatmaps. Runs on `ROS_DOMAIN_ID`, on loopback like the nodes.

use std::process::ExitCode;

use clap::Parser as _;

// The discovery, raw-reader and type-registry pieces are shared with gmah-topic; this binary
// uses part of them.
#[allow(dead_code)]
#[path = "../topic/mod.rs"]
mod topic;

#[path = "../record/mod.rs"]
mod record;

fn main() -> ExitCode {
    gmah_nodes::node::die_quietly_on_closed_pipe();
    let cli = record::Cli::parse();
    let _ = env_logger::Builder::from_env(
        env_logger::Env::default().default_filter_or("info,rustdds=off,ros2_client=error"),
    )
    .try_init();
    match record::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("gmah-record: {e:#}");
            ExitCode::FAILURE
        }
    }
}
