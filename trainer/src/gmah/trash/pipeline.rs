//! The whole Trash-Grid GMAH pipeline: one config file for the environment and the three
//! stages, and `gmah-train trash low|high|mix|all` on a pipeline folder
//! (`<out>/low`, `<out>/high`, `<out>/mix`, each a resumable run folder).
//!
//! `--steps N` sets the budget (joint env steps) of the stage run; for `all` it is split over
//! the three stages in proportion to their configured budgets. `--seed S` sets every stage's
//! seed. The resolved pipeline config is written to `<out>/pipeline.json`; after `all`, the
//! training time of each stage and their sum go to `<out>/summary.json` ([`PipelineSummary`]).

use std::path::Path;

use gmah_env::trash_grid::TrashGridConfig;
use serde::{Deserialize, Serialize};

use crate::error::{Result, TrainerError};
use crate::gmah::trash::low::LowConfig;
use crate::gmah::trash::{HIGH_DIR, LOW_DIR, MIX_DIR};
use crate::harness::checkpoint::write_json;
use crate::harness::{RunOpts, RunSummary};

/// Every setting of a Trash-Grid GMAH run (a `--config` file may give any subset).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct TrashConfig {
    pub env: TrashGridConfig,
    pub low: LowConfig,
    pub high: crate::gmah::trash::high::HighConfig,
    pub mix: crate::gmah::trash::mix::MixConfig,
}

/// Which stage(s) to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    Low,
    High,
    Mix,
    All,
}

impl TrashConfig {
    /// Applies `--seed`.
    pub fn with_seed(mut self, seed: u64) -> Self {
        self.low.ppo.seed = seed;
        self.high.ppo.seed = seed;
        self.mix.seed = seed;
        self
    }

    /// Applies `--steps` for `stage`.
    pub fn with_steps(mut self, stage: Stage, n: u64) -> Self {
        match stage {
            Stage::Low => self.low.ppo.total_frames = n,
            Stage::High => self.high.ppo.total_frames = n,
            Stage::Mix => self.mix.total_frames = n,
            Stage::All => {
                let b = [
                    self.low.ppo.total_frames,
                    self.high.ppo.total_frames,
                    self.mix.total_frames,
                ];
                let sum: u64 = b.iter().sum::<u64>().max(1);
                let part = |x: u64| ((n as f64) * x as f64 / sum as f64).round() as u64;
                self.low.ppo.total_frames = part(b[0]).max(1);
                self.high.ppo.total_frames = part(b[1]).max(1);
                self.mix.total_frames = part(b[2]).max(1);
            }
        }
        self
    }
}

/// One stage's summary, as printed by the CLI.
#[derive(Debug, Clone, Serialize)]
pub struct StageSummary {
    pub stage: &'static str,
    pub summary: RunSummary,
}

/// `<out>/summary.json` after `trash all`: each stage's training wall time (as its run folder
/// records it, so a stage finished earlier counts with the time it took then) and the total.
#[derive(Debug, Clone, Serialize)]
pub struct PipelineSummary {
    pub stages: Vec<StageTime>,
    /// Sum of the stages' `wall_time_s`.
    pub wall_time_s: f64,
}

/// One stage's line of [`PipelineSummary`].
#[derive(Debug, Clone, Serialize)]
pub struct StageTime {
    pub stage: &'static str,
    pub global_step: u64,
    pub wall_time_s: f64,
}

impl PipelineSummary {
    pub fn of(stages: &[StageSummary]) -> Self {
        let stages: Vec<StageTime> = stages
            .iter()
            .map(|s| StageTime {
                stage: s.stage,
                global_step: s.summary.global_step,
                wall_time_s: s.summary.wall_time_s,
            })
            .collect();
        PipelineSummary {
            wall_time_s: stages.iter().map(|s| s.wall_time_s).sum(),
            stages,
        }
    }
}

/// Runs `stage` (or all three in order) into the pipeline folder `out`.
pub fn run(cfg: &TrashConfig, stage: Stage, out: &Path, quiet: bool) -> Result<Vec<StageSummary>> {
    cfg.env
        .validate()
        .map_err(|e| TrainerError::Config(format!("env: {e}")))?;
    std::fs::create_dir_all(out).map_err(|e| TrainerError::io(out, e))?;
    write_json(&out.join("pipeline.json"), cfg)?;
    let opts = |label: &str| RunOpts {
        quiet,
        stop_after_updates: None,
        label: label.into(),
        env_config: serde_json::to_value(&cfg.env).unwrap_or_default(),
    };
    let mut done = Vec::new();
    if matches!(stage, Stage::Low | Stage::All) {
        let s =
            crate::gmah::trash::low::train(&cfg.low, &cfg.env, &out.join(LOW_DIR), &opts("low"))?;
        done.push(StageSummary {
            stage: "low",
            summary: s,
        });
    }
    if matches!(stage, Stage::High | Stage::All) {
        let s = crate::gmah::trash::high::train(
            &cfg.high,
            &cfg.env,
            &out.join(LOW_DIR),
            &out.join(HIGH_DIR),
            &opts("high"),
        )?;
        done.push(StageSummary {
            stage: "high",
            summary: s,
        });
    }
    if matches!(stage, Stage::Mix | Stage::All) {
        let s = crate::gmah::trash::mix::train(
            &cfg.mix,
            &cfg.env,
            out,
            &out.join(MIX_DIR),
            &opts("mix"),
        )?;
        done.push(StageSummary {
            stage: "mix",
            summary: s,
        });
    }
    if stage == Stage::All {
        write_json(&out.join("summary.json"), &PipelineSummary::of(&done))?;
    }
    Ok(done)
}
