//! The MARL part of the `gmah-train` command line: `gmah-train trash mappo|qmix|coma|ippo
//! [--config FILE] [--steps N] [--seed S] [--quiet] --out DIR`, and `gmah-train eval --run DIR` on
//! such a run folder (the Trash-Grid metrics of [`crate::envs::trash::eval`]).
//!
//! A `--config` file holds some of the algorithm's config fields (JSON); the rest keep the
//! algorithm's defaults (IPPO's defaults are MAPPO's with a local critic and individual rewards).
//! An `--out` folder holding a checkpoint of the same config is resumed, a finished one returns
//! its summary (see [`crate::algos::marl`]).

use std::path::Path;

use anyhow::Context;
use serde::{de::DeserializeOwned, Serialize};

use crate::algos::coma::ComaConfig;
use crate::algos::ippo;
use crate::algos::mappo::MappoConfig;
use crate::algos::marl::policy::MarlAlgo;
use crate::algos::marl::MarlSummary;
use crate::algos::qmix::{self, QmixConfig};
use crate::harness::RunOpts;

/// `defaults` with the JSON file at `path` deep-merged over them (see
/// [`crate::harness::config`]).
pub fn load_over<C: Serialize + DeserializeOwned>(
    defaults: C,
    path: Option<&Path>,
) -> anyhow::Result<C> {
    Ok(crate::harness::config::load(path, defaults)?)
}

/// Runs `gmah-train trash <algo> ...` and returns its summary.
pub fn train(
    algo: MarlAlgo,
    config: Option<&Path>,
    steps: Option<u64>,
    seed: Option<u64>,
    quiet: bool,
    out: &Path,
) -> anyhow::Result<MarlSummary> {
    anyhow::ensure!(steps != Some(0), "--steps must be at least 1");
    let ctx = || format!("training {} into {}", algo.name(), out.display());
    Ok(match algo {
        MarlAlgo::Mappo | MarlAlgo::Ippo => {
            let defaults = if algo == MarlAlgo::Mappo {
                MappoConfig::default()
            } else {
                ippo::default_config()
            };
            let mut c = load_over(defaults, config)?;
            steps.inspect(|&s| c.total_steps = s);
            seed.inspect(|&s| c.seed = s);
            if algo == MarlAlgo::Mappo {
                crate::algos::mappo::train(&c, out, &RunOpts::quiet(quiet)).with_context(ctx)?
            } else {
                ippo::train(&c, out, &RunOpts::quiet(quiet)).with_context(ctx)?
            }
        }
        MarlAlgo::Coma => {
            let mut c = load_over(ComaConfig::default(), config)?;
            steps.inspect(|&s| c.total_steps = s);
            seed.inspect(|&s| c.seed = s);
            crate::algos::coma::train(&c, out, &RunOpts::quiet(quiet)).with_context(ctx)?
        }
        MarlAlgo::Qmix => {
            let mut c = load_over(QmixConfig::default(), config)?;
            steps.inspect(|&s| c.total_steps = s);
            seed.inspect(|&s| c.seed = s);
            qmix::train(&c, out, &RunOpts::quiet(quiet)).with_context(ctx)?
        }
    })
}
