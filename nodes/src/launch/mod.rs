//! Launch files and the process supervisor behind `gmah-launch`.
//!
//! - [`file`]: the launch-file model, loading, and resolution of arguments and substitutions
//!   into command lines; [`parse`]: the YAML and XML readers.
//! - [`supervisor`]: starts every node as its own process, prefixes its output, respawns,
//!   stops in stages (SIGINT, SIGTERM, SIGKILL) and decides the exit code.
//! - [`process`]: one launched process: found, started, output forwarded, respawn backoff.
//! - [`report`]: the episode and summary lines (`--json` or text).
//! - [`record`]: `--record` part folders and their merge.
//! - [`netns`]: `--netns`, re-running the launcher in a private network namespace.
//! - [`hosts`]: `--hosts` and `--link`, a fleet of network namespaces on a bridge with impaired
//!   links.

pub mod file;
pub mod hosts;
pub mod netns;
pub mod parse;
pub mod process;
pub mod record;
pub mod report;
pub mod supervisor;

pub use file::{
    substitute, LaunchArg, LaunchError, LaunchFile, NodeSpec, ParamEntry, ResolvedNode,
};
pub use parse::{parse_xml, parse_yaml};
pub use supervisor::{run, LaunchOptions};
