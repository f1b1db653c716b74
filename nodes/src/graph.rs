//! What every node of one graph must agree on: the Trash-Grid configuration (from the
//! `env_config` parameter, a YAML/JSON file of `TrashGridConfig`; defaults otherwise), the robot
//! namespace prefix, and the sample limits that follow from them.

use anyhow::{bail, Context as _};
use gmah_env::trash_grid::{TrashGridConfig, N_ACTIONS, N_SUBGOALS};
use gmah_msgs::{Limits, N_CELLS};

use crate::params::Params;

/// Parameters every node reads (add them to each node's known list).
pub const GRAPH_PARAMS: &[&str] = &["env_config", "robot_prefix", "network_interfaces", "seed"];

/// The shared shape of the graph.
#[derive(Debug, Clone)]
pub struct GraphConfig {
    pub env: TrashGridConfig,
    /// Robot namespaces are `/<robot_prefix><i>` (default `robot_`).
    pub robot_prefix: String,
    pub limits: Limits,
}

impl GraphConfig {
    pub fn from_params(params: &Params) -> anyhow::Result<GraphConfig> {
        let env = match params.get::<String>("env_config")? {
            None => TrashGridConfig::default(),
            Some(path) if path.is_empty() => TrashGridConfig::default(),
            Some(path) => {
                let text = std::fs::read_to_string(&path)
                    .with_context(|| format!("reading env_config {path}"))?;
                let config: TrashGridConfig = serde_yaml::from_str(&text)
                    .with_context(|| format!("env_config {path} is not a TrashGridConfig"))?;
                config
                    .validate()
                    .with_context(|| format!("env_config {path}"))?;
                config
            }
        };
        if usize::from(env.rows) * usize::from(env.cols) != N_CELLS {
            bail!(
                "the graph carries GridState.cells as uint8[{N_CELLS}]: only 10 x 10 grids can run on it (env_config has {} x {})",
                env.rows,
                env.cols
            );
        }
        let robot_prefix: String = params.get_or("robot_prefix", "robot_".to_string())?;
        if robot_prefix.is_empty()
            || !robot_prefix
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_')
        {
            bail!("robot_prefix `{robot_prefix}` must be letters, digits and `_`");
        }
        let limits = Limits {
            n_agents: env.n_agents() as u8,
            n_actions: N_ACTIONS as u8,
            n_subgoals: N_SUBGOALS as u8,
            observation_dim: env.observation_dim(),
        };
        Ok(GraphConfig {
            env,
            robot_prefix,
            limits,
        })
    }

    pub fn n_robots(&self) -> usize {
        usize::from(self.limits.n_agents)
    }
}
