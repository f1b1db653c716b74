//! IPPO (independent PPO; de Witt et al. 2020, "Is Independent Learning All You Need in the
//! StarCraft Multi-Agent Challenge?"): MAPPO's loop with a decentralised critic V(o_i, i) on each
//! agent's own observation and id, parameters shared across agents. This is what the paper's
//! public code called "MAPPO". Each agent learns from its own reward by default (the original
//! code's per-agent rewards); `reward = "team"` gives EPyMARL's common-reward IPPO.
//!
//! The algorithm itself is [`crate::algos::mappo::train_with`]; only the configuration differs.

use std::path::Path;

use crate::algos::mappo::{self, CriticInput, MappoConfig, RewardMode};
use crate::algos::marl::MarlSummary;
use crate::error::Result;
use crate::harness::RunOpts;

/// IPPO's defaults: MAPPO's (see [`MappoConfig`]) with a local critic and individual rewards.
pub fn default_config() -> MappoConfig {
    MappoConfig {
        critic: CriticInput::Local,
        reward: RewardMode::Individual,
        ..MappoConfig::default()
    }
}

/// Trains IPPO (resuming `out` if it holds a checkpoint). `cfg.critic` must be
/// [`CriticInput::Local`].
pub fn train(cfg: &MappoConfig, out: &Path, opts: &RunOpts) -> Result<MarlSummary> {
    if cfg.critic != CriticInput::Local {
        return Err(crate::error::TrainerError::Config(
            "IPPO needs critic = \"local\" (a global critic is MAPPO)".into(),
        ));
    }
    mappo::train_with(cfg, "ippo", out, opts)
}
