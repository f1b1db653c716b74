//! `gmah-env`: command-line access to the environments: print layouts, replay action files as
//! JSON Lines, render ASCII/PNG pictures, and benchmark stepping speed.

mod bench;
mod doorkey;
mod trash;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "gmah-env",
    version,
    about = "GMAH-ROS environments: layouts, replays, renders, benchmarks"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Trash-Grid (3 robots, 10x10, small/big trash, recycling station).
    Trash {
        #[command(subcommand)]
        command: trash::TrashCommand,
    },
    /// DoorKey-8x8 with a box target (MiniGrid-exact).
    Doorkey {
        #[command(subcommand)]
        command: doorkey::DoorKeyCommand,
    },
    /// Measure stepping speed (random actions, all observations written every step); prints JSON.
    Bench(bench::BenchArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Trash { command } => trash::run(command),
        Command::Doorkey { command } => doorkey::run(command),
        Command::Bench(args) => bench::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("gmah-env: error: {err:#}");
            ExitCode::FAILURE
        }
    }
}
