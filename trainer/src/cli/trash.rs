//! The Trash-Grid part of the `gmah-train` command line: `gmah-train trash low|high|mix|all
//! [--config FILE] [--steps N] [--seed S] [--quiet] --out DIR`, and `gmah-train eval` on a
//! Trash-Grid pipeline folder or a reference policy (`--policy scripted|random --env trash`).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use clap::{Args, ValueEnum};

use crate::gmah::trash::pipeline::{self, Stage, TrashConfig};

/// Stages of `gmah-train trash`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum TrashStage {
    /// Goal-conditioned low level (PPO, intrinsic reward, HER).
    Low,
    /// High level over the subgoals with the low level frozen (needs `low/`).
    High,
    /// Goal-mixing fine-tuning (needs `low/` and `high/`).
    Mix,
    /// The three stages in order (each resumes if its folder holds a checkpoint).
    All,
    /// Baseline: MAPPO (shared actor, centralised critic V(s); see `marl::mappo`).
    Mappo,
    /// Baseline: QMIX (GRU agents, monotonic mixer; see `marl::qmix`).
    Qmix,
    /// Baseline: COMA (counterfactual baseline; see `marl::coma`).
    Coma,
    /// Baseline: IPPO (independent PPO; see `marl::ippo`).
    Ippo,
}

/// Arguments of `gmah-train trash`.
#[derive(Debug, Clone, Args)]
pub struct TrashArgs {
    pub stage: TrashStage,
    /// JSON file with (some of) the pipeline's config fields (`env`, `low`, `high`, `mix`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Budget in joint env steps of the stage (for `all`: split in proportion to the config).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Seed of every stage.
    #[arg(long)]
    pub seed: Option<u64>,
    #[arg(long)]
    pub quiet: bool,
    /// Pipeline folder (stages go to `<out>/low`, `<out>/high`, `<out>/mix`).
    #[arg(long)]
    pub out: PathBuf,
}

/// Reads a pipeline config file, deep-merged over the defaults (see
/// [`crate::harness::config`]).
pub fn load_config(path: Option<&Path>) -> anyhow::Result<TrashConfig> {
    Ok(crate::harness::config::load(path, TrashConfig::default())?)
}

/// Runs `gmah-train trash ...`.
pub fn run(args: TrashArgs) -> anyhow::Result<()> {
    let stage = match args.stage {
        TrashStage::Low => Stage::Low,
        TrashStage::High => Stage::High,
        TrashStage::Mix => Stage::Mix,
        TrashStage::All => Stage::All,
        TrashStage::Mappo | TrashStage::Qmix | TrashStage::Coma | TrashStage::Ippo => {
            let algo = crate::algos::marl::policy::MarlAlgo::from_name(
                &format!("{:?}", args.stage).to_lowercase(),
            )
            .context("unknown MARL baseline")?;
            let s = crate::cli::marl::train(
                algo,
                args.config.as_deref(),
                args.steps,
                args.seed,
                args.quiet,
                &args.out,
            )?;
            println!("{}", serde_json::to_string_pretty(&s)?);
            return Ok(());
        }
    };
    let mut cfg = load_config(args.config.as_deref())?;
    if let Some(s) = args.seed {
        cfg = cfg.with_seed(s);
    }
    if args.steps == Some(0) {
        anyhow::bail!("--steps must be at least 1");
    }
    if let Some(n) = args.steps {
        cfg = cfg.with_steps(stage, n);
    }
    let done = pipeline::run(&cfg, stage, &args.out, args.quiet)
        .with_context(|| format!("training into {}", args.out.display()))?;
    super::print_out(&serde_json::to_string_pretty(&done)?)
}

/// `gmah-train eval --policy scripted|random --env trash`: a reference team on seeded layouts.
pub fn eval_reference(
    policy: &str,
    env: Option<&str>,
    episodes: usize,
    seed: u64,
) -> anyhow::Result<crate::envs::trash::eval::TrashReport> {
    match env {
        Some("trash") | Some("trash-grid") => {}
        Some(other) => bail!("--env {other}: reference policies exist for `trash` only"),
        None => bail!("--policy needs --env trash"),
    }
    let cfg = gmah_env::trash_grid::TrashGridConfig::default();
    Ok(match policy {
        "scripted" => crate::envs::trash::eval::eval_scripted(&cfg, episodes, seed)?,
        "random" => crate::envs::trash::eval::eval_random(&cfg, episodes, seed)?,
        other => bail!("--policy {other}: expected `scripted` or `random`"),
    })
}
