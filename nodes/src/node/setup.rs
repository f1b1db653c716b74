//! A node's command line and parameters, resolved before anything touches the network, and the
//! process logger.

use std::io::Write as _;

use anyhow::Context as _;

use crate::params::Params;
use crate::ros_args::{resolve_topic, RosArgs};
use crate::transport::domain_id_from_env;

/// The parsed command line and parameters of a node, before anything touches the network.
#[derive(Debug, Clone)]
pub struct NodeSetup {
    pub args: RosArgs,
    pub namespace: String,
    pub name: String,
    pub params: Params,
    pub domain: u16,
}

impl NodeSetup {
    /// Parses `args` (program name excluded) with the node's default namespace and name.
    pub fn from_args(
        default_namespace: &str,
        default_name: &str,
        args: Vec<String>,
    ) -> anyhow::Result<NodeSetup> {
        let args = RosArgs::parse(args).context("parsing the command line")?;
        let namespace = args
            .namespace
            .clone()
            .unwrap_or_else(|| default_namespace.to_string());
        let name = args
            .node_name
            .clone()
            .unwrap_or_else(|| default_name.to_string());
        let fqn = fully_qualified(&namespace, &name);
        let params = Params::resolve(&args.param_sources, &fqn)
            .with_context(|| format!("resolving the parameters of {fqn}"))?;
        Ok(NodeSetup {
            domain: domain_id_from_env()?,
            args,
            namespace,
            name,
            params,
        })
    }

    /// `/robot_0/robot`, `/sim`.
    pub fn fqn(&self) -> String {
        fully_qualified(&self.namespace, &self.name)
    }

    /// A topic name resolved under the node's namespace, then remapped (`-r from:=to`).
    pub fn topic(&self, name: &str) -> String {
        let resolved = resolve_topic(&self.namespace, name);
        self.args.remap_topic(name, &resolved)
    }

    /// Warns about parameters the node does not know (typos), without failing.
    pub fn warn_unknown_params(&self, known: &[&str]) {
        for unknown in self.params.unknown(known) {
            log::warn!("ignoring unknown parameter {unknown}");
        }
    }

    /// Sets up the process logger: RUST_LOG wins; else `--log-level` for our code and warnings
    /// for dependencies, with RustDDS silenced (it warns noisily, SPEC 4.4).
    pub fn init_logger(&self) {
        let level = self
            .args
            .log_level
            .as_deref()
            .unwrap_or("info")
            .to_lowercase();
        let default = format!("warn,rustdds=off,ros2_client=error,gmah_nodes={level}");
        let fqn = self.fqn();
        let _ =
            env_logger::Builder::from_env(env_logger::Env::default().default_filter_or(default))
                .format(move |buf, record| {
                    writeln!(buf, "[{}] [{}]: {}", record.level(), fqn, record.args())
                })
                .try_init();
    }
}

fn fully_qualified(namespace: &str, name: &str) -> String {
    if namespace == "/" {
        format!("/{name}")
    } else {
        format!("{namespace}/{name}")
    }
}
