//! `gmah-topic list [-t] | info TOPIC [-v] | echo TOPIC [--once] [--json] | hz TOPIC`: the
//! `ros2 topic` verbs over DDS discovery, for users without a ROS 2 install (SPEC 4.3). Runs on
//! `ROS_DOMAIN_ID`, on loopback like the nodes.

use std::process::ExitCode;

use clap::Parser as _;

// Shared with gmah-record, which uses the parts this binary does not (encoding, timestamps).
#[allow(dead_code)]
#[path = "../topic/mod.rs"]
mod topic;

fn main() -> ExitCode {
    gmah_nodes::node::die_quietly_on_closed_pipe();
    let cli = topic::Cli::parse();
    let _ = env_logger::Builder::from_env(
        env_logger::Env::default().default_filter_or("warn,rustdds=off,ros2_client=error"),
    )
    .try_init();
    match topic::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("gmah-topic: {e:#}");
            ExitCode::FAILURE
        }
    }
}
