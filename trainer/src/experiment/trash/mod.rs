//! `gmah-train experiment trash`: the paper's multi-agent comparison on Trash-Grid (issue 6).
//! For every seed k = 1..=K it trains GMAH and the four MARL baselines with the same budget of
//! N joint environment steps, evaluates every trained team on the same E layouts, and writes:
//!
//! | file | content |
//! |---|---|
//! | `curves.csv` | `method,global_step,mean,ci95_lo,ci95_hi,n_seeds`: the training team return (the runs' `charts/episodic_return` window) vs joint env steps, each seed linearly interpolated onto 100 grid points up to N, then mean and 95% interval over the seeds that have a value there |
//! | `curves.png` | those curves (mean with a 95% band), `scripted` and `random` as horizontal lines at their evaluation return |
//! | `summary.json` / `summary.md` | per method, mean and 95% interval over seeds of the evaluation's team return, trash delivered, share of full clears, collisions and episode length; the final training window return; training steps, wall time and steps/s; the low-level (and trigger) pre-training separately; the exact command line |
//! | `summary.json` `statistics`, `iqm.png`, `profiles.png`, `improvement.png` | rliable's statistics of the trained rows ([`statistics`]): scripted-normalised scores per seed, IQM, mean, median and optimality gap with stratified-bootstrap 95% intervals, P(GMAH > Y) for every other row, performance profiles with bands |
//! | `heatmap_<method>_agent<i>.png` | `gmah` and `mappo`: cells each agent occupied (every state s_0..s_T of an episode), summed over the evaluation episodes of all seeds |
//! | `gmah_episode.png`, `gmah_episode/step_NNN.png` | GMAH's first evaluation episode of seed 1, every step as a PNG frame and a sheet of up to 16 evenly spaced frames |
//! | `experiment.json`, `gmah_config.json` | the resolved experiment settings and the GMAH pipeline config every seed trains with |
//!
//! Rows: `gmah` (the pipeline after mixer fine-tuning, `mix/`), `gmah-nomix` (the same pipeline's
//! `high/`, before fine-tuning), the ablations `gmah-notrigger` (a pipeline of its own with the
//! adaptive trigger off: GMAH-no) and `gmah-noher` (one without HER in the low level), `mappo`,
//! `qmix`, `coma`, `ippo` at our tuned defaults, `mappo-features`, `ippo-features`,
//! `coma-features` and `qmix-features` (the same on GMAH's low-level features instead of the raw
//! observation), `mappo-epymarl` and `qmix-epymarl` (the same algorithms with EPyMARL's
//! settings where ours differ, [`baseline_row`]), and the untrained
//! references `scripted` ([`gmah_env::trash_grid::ScriptedTeam`]) and `random` (one evaluation
//! each).
//!
//! Budgets: GMAH's high stage gets N minus the mix budget (default [`MixConfig`]'s 100k), so its
//! high + mix steps equal N; its low level (`--low-steps`, default [`LowConfig`]'s 3M) and the
//! trigger's autoencoder are pre-training, counted and reported apart and not in N. With
//! `--budget equal` every baseline trains for GMAH's whole experience instead (low + high + mix
//! steps). The two budgets go in two `--out` folders; `--gmah-from <paper folder>` makes the
//! second one link the first one's GMAH pipelines (checked to have the same settings and be
//! complete) instead of training them again, so only the baselines train twice.
//!
//! Layout: `<out>/seed<k>/gmah/` is a pipeline folder (`low/`, `high/`, `mix/`, as
//! `gmah-train trash all` makes it with `<out>/gmah_config.json`: `TrashConfig::default()` with
//! these budgets, and seed k), likewise `gmah-notrigger/` and `gmah-noher/` with their own
//! `<dir>_config.json`; `<out>/seed<k>/<row>/` for every baseline row is a run folder of
//! `gmah-train trash <algo>` (with `<out>/<row>_config.json` for the EPyMARL rows). Each
//! training run is a child process of this binary (`RAYON_NUM_THREADS=1`, output appended to
//! `<run>/train.log`), up to `--jobs` at a time. A run whose `meta.json` says it finished its
//! budget is skipped, so re-running the command only trains what is missing; an unfinished run
//! is handed to its trainer again (the GMAH stages resume; see [`crate::algos::marl`] for the
//! baselines).
//!
//! Evaluation is the `gmah-train eval` code path with its defaults: episode k of every method
//! is seeded `derive(12345, [k])`; GMAH acts in the pipeline's default mode (greedy high level,
//! low level as trained) through [`TeamEvaluator`]; MAPPO, COMA, IPPO sample their actors and
//! QMIX is greedy ([`crate::cli::marl::eval_run`]). The heatmap and rendering passes replay the
//! same episodes and are checked to reproduce the evaluation's outcomes exactly.

use std::collections::VecDeque;
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use gmah_env::trash_grid::render::{self, Image, AGENT_COLOURS};
use gmah_env::trash_grid::{TrashGrid, TrashGridConfig};
use gmah_env::{Action, ParallelEnv};
use serde::{Deserialize, Serialize};

use crate::algos::marl::policy::{eval_run, TeamPolicy};
use crate::core::rng::derive;
use crate::envs::trash::eval::{
    eval_random, eval_scripted, play, report, TeamEpisode, TrashReport,
};
use crate::envs::trash::make_env;
use crate::error::TrainerError;
use crate::experiment::band_series;
use crate::gmah::trash::deploy::{Pipeline, TeamEvaluator};
use crate::gmah::trash::low::LowConfig;
use crate::gmah::trash::mix::MixConfig;
use crate::gmah::trash::pipeline::TrashConfig;
use crate::gmah::trash::{HIGH_DIR, LOW_DIR, MIX_DIR};
use crate::harness::checkpoint::{write_atomic, write_json, Meta, RunDir, METRICS_FILE};
use crate::plot::{heatmap, image_sheet, line_chart, nice_range, Legend, Series, Tile};
use crate::stats::{column, interp_curve, mean_ci, MeanCi};

/// The first line of `curves.csv`.
pub const CURVES_HEADER: &str = "method,global_step,mean,ci95_lo,ci95_hi,n_seeds";

/// Every row of the comparison, in table and plotting order.
pub const METHODS: [&str; 16] = [
    "gmah",
    "gmah-nomix",
    "gmah-notrigger",
    "gmah-noher",
    "mappo",
    "qmix",
    "coma",
    "ippo",
    "mappo-features",
    "ippo-features",
    "coma-features",
    "qmix-features",
    "mappo-epymarl",
    "qmix-epymarl",
    "scripted",
    "random",
];
/// The plotting colour of each row of [`METHODS`], in the same order: one of its own for
/// every row, so that no two lines of a plot share a colour (the general 8-colour
/// [`crate::plot::PALETTE`] repeats after eight rows). GMAH keeps red, its ablations take
/// lighter or nearby shades, a method's `-features` and `-epymarl` rows darker or lighter
/// shades of its own colour.
const METHOD_COLORS: [[u8; 3]; 16] = [
    [214, 39, 40],   // gmah
    [255, 152, 150], // gmah-nomix
    [227, 119, 194], // gmah-notrigger
    [140, 86, 75],   // gmah-noher
    [148, 103, 189], // mappo
    [255, 127, 14],  // qmix
    [188, 189, 34],  // coma
    [31, 119, 180],  // ippo
    [90, 40, 140],   // mappo-features
    [23, 190, 207],  // ippo-features
    [44, 160, 44],   // coma-features
    [170, 85, 0],    // qmix-features
    [200, 170, 225], // mappo-epymarl
    [255, 190, 120], // qmix-epymarl
    [0, 0, 0],       // scripted
    [127, 127, 127], // random
];

/// The plotting colour of a row: its entry in [`METHOD_COLORS`] (grey for a name that is not a
/// row).
pub fn method_color(method: &str) -> [u8; 3] {
    METHODS
        .iter()
        .position(|x| *x == method)
        .map_or([127, 127, 127], |i| METHOD_COLORS[i])
}

/// The MARL baselines, each trained by `gmah-train trash <name>`.
pub const BASELINES: [&str; 4] = ["mappo", "qmix", "coma", "ippo"];

/// A GMAH row: which pipeline folder of a seed it reads, and whether after the mixer
/// fine-tuning (`mix/`) or before it (`high/`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GmahRow {
    /// The pipeline folder in a seed folder, also the stem of its `<dir>_config.json`.
    pub dir: &'static str,
    pub after_mix: bool,
}

/// The GMAH rows and ablations (issue 14). `gmah-nomix` is `gmah`'s own pipeline before the
/// fine-tuning; the two others are pipelines of their own, trained on the same seeds with one
/// change each (see [`TrashExperimentConfig::pipeline_config`]).
pub fn gmah_row(method: &str) -> Option<GmahRow> {
    let (dir, after_mix) = match method {
        "gmah" => ("gmah", true),
        "gmah-nomix" => ("gmah", false),
        "gmah-notrigger" => ("gmah-notrigger", true),
        "gmah-noher" => ("gmah-noher", true),
        _ => return None,
    };
    Some(GmahRow { dir, after_mix })
}

/// A baseline row: its algorithm (`gmah-train trash <algo>`) and its `--config` overrides: GMAH's
/// features as the observation encoding (`-features`), or EPyMARL's settings where our tuned
/// defaults differ (`-epymarl`).
pub fn baseline_row(method: &str) -> Option<(&'static str, Option<serde_json::Value>)> {
    use serde_json::json;
    match method {
        "mappo" => Some(("mappo", None)),
        "qmix" => Some(("qmix", None)),
        "coma" => Some(("coma", None)),
        "ippo" => Some(("ippo", None)),
        // The same algorithms on GMAH's low-level features instead of the raw observation
        // ([`crate::algos::marl::Encoding::Features`]).
        "mappo-features" => Some(("mappo", Some(json!({"encoding": "features"})))),
        "ippo-features" => Some(("ippo", Some(json!({"encoding": "features"})))),
        "coma-features" => Some(("coma", Some(json!({"encoding": "features"})))),
        "qmix-features" => Some(("qmix", Some(json!({"encoding": "features"})))),
        // EPyMARL `mappo.yaml`: 10 parallel envs, lr 5e-4, entropy 0.01, 4 epochs, no return
        // standardisation; grad clip 10 (`default.yaml`). Kept ours: the MLP actor (EPyMARL's
        // is a GRU) and GAE (EPyMARL: 5-step returns).
        "mappo-epymarl" => Some((
            "mappo",
            Some(
                json!({"n_envs": 10, "lr": 5e-4, "ent_coef": 0.01, "epochs": 4,
                "value_norm": false, "max_grad_norm": 10.0}),
            ),
        )),
        // EPyMARL `qmix.yaml`: epsilon annealed over 50k steps, target copy every 200
        // episodes (the episode runner's one gradient step per episode is already ours).
        "qmix-epymarl" => Some((
            "qmix",
            Some(json!({"epsilon_anneal_steps": 50_000, "target_update_episodes": 200})),
        )),
        _ => None,
    }
}

/// Layout seed of the evaluation episodes (`gmah-train eval`'s default `--seed`).
pub const EVAL_SEED: u64 = 12345;
/// Points of the common curve grid.
pub const GRID_POINTS: usize = 100;
/// Folder of the GMAH pipeline inside a seed folder.
pub const GMAH_DIR: &str = "gmah";
/// Training log of a run (appended by every training attempt).
pub const LOG_FILE: &str = "train.log";
/// Frames in the rendered episode's sheet.
const SHEET_FRAMES: usize = 16;
/// Pixels per grid cell of the rendered frames.
const CELL_PX: u32 = 32;

/// Arguments of `gmah-train experiment trash`.
#[derive(Debug, Clone, clap::Args)]
pub struct TrashExperimentArgs {
    /// Joint env steps per method and seed (GMAH: high + mix stages).
    #[arg(long, default_value_t = 1_000_000)]
    pub steps: u64,
    /// Seeds 1..=K.
    #[arg(long, default_value_t = 3)]
    pub seeds: u64,
    /// GMAH low-level pre-training steps per seed (default: LowConfig's, 3,000,000).
    #[arg(long)]
    pub low_steps: Option<u64>,
    /// GMAH mixer fine-tuning steps, part of --steps (default: MixConfig's, 100,000).
    #[arg(long)]
    pub mix_steps: Option<u64>,
    /// Evaluation episodes per trained run (and per reference policy).
    #[arg(long, default_value_t = 100)]
    pub eval_episodes: usize,
    /// Training runs at a time (child processes, one thread each).
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Comma-separated subset of the rows (default: all): gmah, gmah-nomix, gmah-notrigger,
    /// gmah-noher, mappo, qmix, coma, ippo, mappo-features, ippo-features, coma-features,
    /// qmix-features, mappo-epymarl, qmix-epymarl, scripted, random.
    #[arg(long, value_delimiter = ',')]
    pub methods: Option<Vec<String>>,
    /// Bootstrap replications of the statistics' intervals (rliable's
    /// `get_interval_estimates` default).
    #[arg(long, default_value_t = 50_000)]
    pub bootstrap_reps: usize,
    /// The baselines' budget: `paper` (--steps each) or `equal` (GMAH's whole experience:
    /// --low-steps + --steps).
    #[arg(long, value_enum, default_value_t = Budget::Paper)]
    pub budget: Budget,
    /// Reuse the GMAH pipelines of an earlier experiment folder (same GMAH settings, checked)
    /// instead of training them again: each missing `<out>/seed<k>/<pipeline>` becomes a
    /// symlink to the complete one there. For `--budget equal` next to a `paper` run.
    #[arg(long, value_name = "DIR")]
    pub gmah_from: Option<PathBuf>,
    /// No progress lines.
    #[arg(long)]
    pub quiet: bool,
    /// Print the training runs still to do, with estimated times, and stop.
    #[arg(long)]
    pub dry_run: bool,
    #[arg(long)]
    pub out: PathBuf,
}

/// The resolved experiment settings (`experiment.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrashExperimentConfig {
    pub steps: u64,
    pub seeds: u64,
    pub low_steps: u64,
    pub mix_steps: u64,
    /// `steps - mix_steps`.
    pub high_steps: u64,
    pub eval_episodes: usize,
    pub eval_seed: u64,
    pub jobs: usize,
    /// The selected rows, in [`METHODS`] order.
    pub methods: Vec<String>,
    /// Bootstrap replications of the statistics (`statistics` in `summary.json`).
    pub bootstrap_reps: usize,
    pub budget: Budget,
    /// The experiment folder whose GMAH pipelines this one links (`--gmah-from`).
    #[serde(default)]
    pub gmah_from: Option<PathBuf>,
    /// The command line that ran the experiment.
    pub command: String,
}

impl TrashExperimentConfig {
    /// Checks and resolves the command-line arguments.
    pub fn resolve(args: &TrashExperimentArgs, command: String) -> anyhow::Result<Self> {
        let mix_steps = args
            .mix_steps
            .unwrap_or_else(|| MixConfig::default().total_frames);
        let low_steps = args
            .low_steps
            .unwrap_or_else(|| LowConfig::default().ppo.total_frames);
        if args.seeds == 0 {
            bail!("--seeds must be at least 1");
        }
        if args.eval_episodes == 0 {
            bail!("--eval-episodes must be at least 1");
        }
        if args.jobs == 0 {
            bail!("--jobs must be at least 1");
        }
        if args.bootstrap_reps == 0 {
            bail!("--bootstrap-reps must be at least 1");
        }
        if low_steps == 0 || mix_steps == 0 {
            bail!("--low-steps and --mix-steps must be at least 1");
        }
        if args.steps <= mix_steps {
            bail!(
                "--steps {} must exceed the mixer fine-tuning budget {mix_steps} (--mix-steps): \
                 GMAH's high stage gets --steps minus it",
                args.steps
            );
        }
        let methods = match &args.methods {
            None => METHODS.iter().map(|m| m.to_string()).collect(),
            Some(list) => parse_methods(list)?,
        };
        Ok(TrashExperimentConfig {
            steps: args.steps,
            seeds: args.seeds,
            low_steps,
            mix_steps,
            high_steps: args.steps - mix_steps,
            eval_episodes: args.eval_episodes,
            eval_seed: EVAL_SEED,
            jobs: args.jobs,
            methods,
            bootstrap_reps: args.bootstrap_reps,
            budget: args.budget,
            gmah_from: args.gmah_from.clone(),
            command,
        })
    }

    /// The GMAH pipelines the selected rows need (folder names, deduplicated, in row order).
    pub fn pipelines(&self) -> Vec<&'static str> {
        let mut dirs = Vec::new();
        for r in self.methods.iter().filter_map(|m| gmah_row(m)) {
            if !dirs.contains(&r.dir) {
                dirs.push(r.dir);
            }
        }
        dirs
    }

    /// The GMAH pipeline config of every seed (the seed itself is applied by `--seed`).
    pub fn gmah_config(&self) -> TrashConfig {
        let mut c = TrashConfig::default();
        c.low.ppo.total_frames = self.low_steps;
        c.high.ppo.total_frames = self.high_steps;
        c.mix.total_frames = self.mix_steps;
        c
    }

    /// The config of pipeline folder `dir` ([`GmahRow::dir`]): [`Self::gmah_config`], with the
    /// adaptive trigger off (`gmah-notrigger`: the subgoal switches when achieved or after C
    /// steps, GMAH-no) or without HER relabelling in the low level (`gmah-noher`).
    pub fn pipeline_config(&self, dir: &str) -> TrashConfig {
        let mut c = self.gmah_config();
        match dir {
            "gmah-notrigger" => c.high.scheduler.adaptive = false,
            "gmah-noher" => c.low.her = false,
            _ => {}
        }
        c
    }

    /// Joint env steps of every baseline run: `steps` (the paper's budget), or with
    /// `--budget equal` GMAH's whole experience (low-level pre-training + high + mix).
    pub fn baseline_steps(&self) -> u64 {
        match self.budget {
            Budget::Paper => self.steps,
            Budget::Equal => self.low_steps + self.high_steps + self.mix_steps,
        }
    }
}

/// How much experience the baselines get.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Budget {
    /// `--steps` each, GMAH's pre-training reported apart (the paper's).
    Paper,
    /// GMAH's whole experience each: pre-training + high + mix.
    Equal,
}

/// Checks `--methods` names and puts them in [`METHODS`] order (duplicates dropped).
pub fn parse_methods(list: &[String]) -> anyhow::Result<Vec<String>> {
    let mut want = Vec::new();
    for m in list.iter().map(|m| m.trim()).filter(|m| !m.is_empty()) {
        if !METHODS.contains(&m) {
            bail!(
                "--methods: unknown method `{m}` (expected some of: {})",
                METHODS.join(", ")
            );
        }
        want.push(m.to_string());
    }
    if want.is_empty() {
        bail!(
            "--methods: no method given (expected some of: {})",
            METHODS.join(", ")
        );
    }
    Ok(METHODS
        .iter()
        .filter(|m| want.iter().any(|w| w == *m))
        .map(|m| m.to_string())
        .collect())
}

mod curves;
mod evaluate;
mod jobs;
mod merge;
mod report;
mod statistics;

pub use curves::*;
pub use evaluate::*;
pub use jobs::*;
pub use merge::*;
pub use report::*;
pub use statistics::*;

// ---------------------------------------------------------------------------------------------
// The experiment.

/// Trains what is missing (with `exe`, normally this binary), evaluates every run and writes
/// the files of the module docs into `out`.
pub fn run(
    cfg: &TrashExperimentConfig,
    out: &Path,
    exe: &Path,
    quiet: bool,
) -> anyhow::Result<TrashSummary> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    write_json(&out.join("experiment.json"), cfg)?;
    for pipeline in cfg.pipelines() {
        write_json(&config_path(out, pipeline), &cfg.pipeline_config(pipeline))?;
    }
    for method in &cfg.methods {
        if let Some((_, Some(preset))) = baseline_row(method) {
            write_json(&config_path(out, method), &preset)?;
        }
    }
    if let Some(src) = &cfg.gmah_from {
        let linked = link_gmah_pipelines(cfg, src, out)?;
        if !quiet && !linked.is_empty() {
            eprintln!(
                "linked {} GMAH pipeline(s) from {}",
                linked.len(),
                src.display()
            );
        }
    }
    let (jobs, done) = plan(cfg, out);
    if !quiet {
        for d in &done {
            eprintln!("skip  {d} (complete)");
        }
        eprintln!(
            "{} runs to train, {} (estimated from the speeds measured on a 2-core machine)",
            jobs.len(),
            wall_estimate_text(&jobs, cfg.jobs)
        );
    }
    run_jobs(exe, jobs, cfg.jobs, quiet)?;
    if !quiet {
        eprintln!("evaluating ({} episodes per run)", cfg.eval_episodes);
    }

    let env_cfg = TrashGridConfig::default();
    let e = cfg.eval_episodes;
    let mut rows = Vec::new();
    let mut curves: Vec<(String, Vec<Curve>)> = Vec::new();
    let mut refs: Vec<(String, f64)> = Vec::new();
    let mut heat: Vec<(String, Visits)> = Vec::new();
    let mut frames = Vec::new();
    let mut rendered_ep: Option<TeamEpisode> = None;
    for method in &cfg.methods {
        let m = method.as_str();
        let mut seeds = Vec::new();
        let mut method_curves = Vec::new();
        let mut visits = ["gmah", "mappo"]
            .contains(&m)
            .then(|| Visits::new(&env_cfg));
        match m {
            "scripted" | "random" => {
                let rep = if m == "scripted" {
                    eval_scripted(&env_cfg, e, EVAL_SEED)?
                } else {
                    eval_random(&env_cfg, e, EVAL_SEED)?
                };
                refs.push((m.into(), rep.team_return));
                seeds.push(SeedResult {
                    seed: None,
                    eval: rep,
                    env_steps: 0,
                    wall_time_s: 0.0,
                    steps_per_s: 0.0,
                    train_final_return: None,
                });
                rows.push(row(m, seeds, false));
                continue;
            }
            _ => {}
        }
        for seed in 1..=cfg.seeds {
            let sd = seed_dir(out, seed);
            let (eval, curve, steps, wall) = match gmah_row(m) {
                Some(g) => {
                    let dir = sd.join(g.dir);
                    let (hd, xd) = (dir.join(HIGH_DIR), dir.join(MIX_DIR));
                    let hm = meta_of(&hd)?;
                    let high = read_curve(&hd)?;
                    if g.after_mix {
                        let xm = meta_of(&xd)?;
                        let render = m == "gmah" && seed == 1;
                        let f = if render { Some(&mut frames) } else { None };
                        let (rep, eps) = eval_gmah(&xd, e, visits.as_mut(), f)?;
                        if render {
                            rendered_ep = eps.first().copied();
                        }
                        let c = stitch(&high, &read_curve(&xd)?, hm.global_step as f64);
                        (
                            rep,
                            c,
                            hm.global_step + xm.global_step,
                            hm.wall_time_s + xm.wall_time_s,
                        )
                    } else {
                        let (rep, _) = eval_gmah(&hd, e, None, None)?;
                        (rep, high, hm.global_step, hm.wall_time_s)
                    }
                }
                None => {
                    let dir = sd.join(m);
                    let meta = meta_of(&dir)?;
                    let rep = eval_marl(&dir, e, visits.as_mut())?;
                    (rep, read_curve(&dir)?, meta.global_step, meta.wall_time_s)
                }
            };
            seeds.push(SeedResult {
                seed: Some(seed),
                eval,
                env_steps: steps,
                wall_time_s: wall,
                steps_per_s: steps as f64 / wall.max(1e-9),
                train_final_return: last_finite(&curve),
            });
            method_curves.push(curve);
        }
        if !quiet {
            eprintln!(
                "  {m}: team return {}",
                fmt_ci(&row(m, seeds.clone(), true).team_return, 3)
            );
        }
        let mut r = row(m, seeds, true);
        if r.budget.is_empty() {
            // A baseline: the experiment's budget.
            r.budget = serde_json::to_value(cfg.budget)?
                .as_str()
                .unwrap_or_default()
                .into();
        }
        rows.push(r);
        curves.push((m.into(), method_curves));
        if let Some(v) = visits {
            heat.push((m.into(), v));
        }
    }

    // Curves on the common grid.
    let x_end = cfg.steps.max(cfg.baseline_steps());
    let xs = grid(x_end);
    let mut csv = format!("{CURVES_HEADER}\n");
    let mut series = Vec::new();
    let color = method_color;
    for (m, cs) in &curves {
        series.push(band_series(m, color(m), &xs, &band(cs, &xs), &mut csv));
    }
    for (m, y) in &refs {
        series.push(reference_series(m, *y, x_end));
    }
    write_atomic(&out.join("curves.csv"), csv.as_bytes())?;
    curves_chart(
        &out.join("curves.png"),
        &series,
        cfg.seeds,
        env_cfg.max_steps,
    )?;

    // Heatmaps and the rendered episode.
    let heat_note = format!(
        "cells each agent occupied at every state s_0..s_T, summed over the {} evaluation \
         episodes of each of the {} seeds",
        e, cfg.seeds
    );
    for (m, v) in &heat {
        for (i, counts) in v.counts.iter().enumerate() {
            heatmap(
                &out.join(format!("heatmap_{m}_agent{i}.png")),
                &format!("{} AGENT {i} VISITS", m.to_uppercase()),
                &format!("{} SEEDS X {e} EVAL EPISODES, STATION OUTLINED", cfg.seeds),
                v.rows,
                v.cols,
                counts,
                AGENT_COLOURS[i % AGENT_COLOURS.len()],
                &|r, c| env_cfg.is_station(r as u8, c as u8),
            )?;
        }
    }
    let mut rendered = None;
    if !frames.is_empty() {
        let dir = out.join("gmah_episode");
        if dir.exists() {
            std::fs::remove_dir_all(&dir).with_context(|| format!("clearing {}", dir.display()))?;
        }
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        for (t, img) in frames.iter().enumerate() {
            let p = dir.join(format!("step_{t:03}.png"));
            let f = std::fs::File::create(&p).map_err(|e| TrainerError::io(&p, e))?;
            img.write_png(std::io::BufWriter::new(f))
                .with_context(|| format!("writing {}", p.display()))?;
        }
        let n = frames.len();
        let picks: Vec<usize> = if n <= SHEET_FRAMES {
            (0..n).collect()
        } else {
            (0..SHEET_FRAMES)
                .map(|j| j * (n - 1) / (SHEET_FRAMES - 1))
                .collect()
        };
        let tiles: Vec<Tile> = picks
            .iter()
            .map(|&t| Tile {
                label: format!("T={t}"),
                width: frames[t].width as usize,
                height: frames[t].height as usize,
                rgb: frames[t].pixels.clone(),
            })
            .collect();
        image_sheet(
            &out.join("gmah_episode.png"),
            &format!("GMAH SEED 1, EVAL EPISODE 0, {} STEPS", n - 1),
            &tiles,
            4,
        )?;
        rendered = Some(format!(
            "GMAH after fine-tuning, seed 1, evaluation episode 0: {}; every step in \
             gmah_episode/step_NNN.png, {} evenly spaced frames in gmah_episode.png",
            rendered_ep.map_or("outcome unknown".into(), |ep| format!(
                "{} steps, team return {:.3}, {} trash delivered, {} collisions{}",
                ep.length,
                ep.team_return,
                ep.delivered,
                ep.collisions,
                if ep.cleared { ", grid cleared" } else { "" }
            )),
            tiles.len()
        ));
    }

    // rliable's statistics over the trained rows, scores normalised by the two references
    // (evaluated here if they are not rows of their own).
    let reference = |m: &str| -> anyhow::Result<f64> {
        Ok(match refs.iter().find(|(r, _)| r == m) {
            Some((_, v)) => *v,
            None if m == "scripted" => eval_scripted(&env_cfg, e, EVAL_SEED)?.team_return,
            None => eval_random(&env_cfg, e, EVAL_SEED)?.team_return,
        })
    };
    let statistics = if rows
        .iter()
        .any(|r| r.per_seed.iter().all(|s| s.seed.is_some()))
    {
        let bs = crate::rliable::Bootstrap {
            reps: cfg.bootstrap_reps,
            ..Default::default()
        };
        let st = statistics(&rows, reference("random")?, reference("scripted")?, &bs)?;
        plot_statistics(out, &st, &color)?;
        Some(st)
    } else {
        None
    };

    let summary = TrashSummary {
        config: cfg.clone(),
        statistics,
        methods: rows,
        gmah_pretraining: if cfg.pipelines().contains(&GMAH_DIR) {
            Some(pretraining(cfg, out)?)
        } else {
            None
        },
        heatmaps: heat_note,
        rendered_episode: rendered,
        merged: Vec::new(),
    };
    write_json(&out.join("summary.json"), &summary)?;
    write_atomic(&out.join("summary.md"), summary_md(&summary).as_bytes())?;
    Ok(summary)
}

/// An untrained reference team's line on the curves plot: flat at its evaluation return `y`
/// over the whole x axis (4M steps for `--budget equal`, not only the paper budget's 1M).
pub fn reference_series(method: &str, y: f64, x_end: u64) -> Series {
    Series {
        name: method.to_uppercase(),
        color: method_color(method),
        x: vec![0.0, x_end as f64],
        mean: vec![y; 2],
        lo: vec![y; 2],
        hi: vec![y; 2],
    }
}

/// `curves.png`: the training curves with their bands and the reference lines.
pub fn curves_chart(
    path: &Path,
    series: &[Series],
    seeds: u64,
    max_steps: u32,
) -> anyhow::Result<()> {
    // The y range follows the mean curves (and reference lines) with some room: with few seeds
    // the t-interval bands are wide and would flatten the curves; they are clipped instead.
    let (m_lo, m_hi) = series
        .iter()
        .flat_map(|s| s.mean.iter().copied())
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    let pad = 0.1 * (m_hi - m_lo);
    let (lo, hi) = nice_range([m_lo - pad, m_hi + pad], (-5.0, 10.0));
    line_chart(
        path,
        &format!("TRASH-GRID T={max_steps} ({seeds} SEEDS, TEAM RETURN)"),
        "JOINT ENV STEPS",
        "TRAINING TEAM RETURN",
        series,
        (lo, hi),
        Legend::Right,
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_row_has_a_colour_of_its_own() {
        for (i, a) in METHODS.iter().enumerate() {
            for b in &METHODS[i + 1..] {
                assert_ne!(method_color(a), method_color(b), "{a} and {b}");
            }
        }
        assert_eq!(method_color("gmah"), [214, 39, 40]);
    }

    #[test]
    fn gmah_curve_is_high_then_mix_at_its_offset() {
        let high = (vec![100.0, 200.0], vec![1.0, 2.0]);
        let mix = (vec![50.0, 100.0], vec![3.0, 5.0]);
        let c = stitch(&high, &mix, 200.0);
        assert_eq!(c.0, vec![100.0, 200.0, 250.0, 300.0]);
        assert_eq!(c.1, vec![1.0, 2.0, 3.0, 5.0]);
    }

    #[test]
    fn band_averages_interpolated_seeds() {
        // Seed A logs at 0, 100, 200; seed B at 50, 150, 250 (B's first value NaN: window not
        // full yet). At x = 100: A = 2, B = (NaN at 50 -> no value before 150) -> only A.
        // At x = 150: A = (2 + 4) / 2 = 3, B = 6 -> mean 4.5, sd = 2.1213, t(1) = 12.706 ->
        // ci = 12.706 * 2.1213 / sqrt 2 = 19.059. At x = 250: A ended at 200 -> only B = 8.
        let a = (vec![0.0, 100.0, 200.0], vec![0.0, 2.0, 4.0]);
        let b = (vec![50.0, 150.0, 250.0], vec![f64::NAN, 6.0, 8.0]);
        let r = band(&[a, b], &[100.0, 150.0, 250.0]);
        assert_eq!(r[0].1, 1);
        assert_eq!(r[0].0.mean, 2.0);
        assert_eq!(r[0].0.ci95, 0.0);
        assert_eq!(r[1].1, 2);
        assert!((r[1].0.mean - 4.5).abs() < 1e-12);
        assert!((r[1].0.ci95 - 19.059).abs() < 1e-3, "{:?}", r[1]);
        assert_eq!(r[2].1, 1);
        assert_eq!(r[2].0.mean, 8.0);
        assert_eq!(grid(1000)[0], 10.0);
        assert_eq!(*grid(1000).last().unwrap(), 1000.0);
    }

    #[test]
    fn methods_and_budgets_are_checked() {
        let args = |steps: u64, mix: Option<u64>, methods: Option<&str>| TrashExperimentArgs {
            steps,
            seeds: 2,
            low_steps: None,
            mix_steps: mix,
            eval_episodes: 5,
            jobs: 1,
            methods: methods.map(|m| m.split(',').map(String::from).collect()),
            bootstrap_reps: 1000,
            budget: Budget::Paper,
            gmah_from: None,
            quiet: true,
            dry_run: false,
            out: PathBuf::from("x"),
        };
        let c = TrashExperimentConfig::resolve(&args(1_000_000, None, None), "cmd".into()).unwrap();
        assert_eq!(c.methods.len(), METHODS.len());
        assert_eq!(
            (c.high_steps, c.mix_steps, c.low_steps),
            (900_000, 100_000, 3_000_000)
        );
        let g = c.gmah_config();
        assert_eq!(g.high.ppo.total_frames + g.mix.total_frames, 1_000_000);
        assert_eq!(c.baseline_steps(), 1_000_000);
        assert_eq!(
            c.pipelines(),
            vec!["gmah", "gmah-notrigger", "gmah-noher"],
            "gmah-nomix reads gmah's folder"
        );
        let equal = TrashExperimentConfig {
            budget: Budget::Equal,
            ..c.clone()
        };
        assert_eq!(equal.baseline_steps(), 4_000_000);
        assert!(!c.pipeline_config("gmah-notrigger").high.scheduler.adaptive);
        assert!(!c.pipeline_config("gmah-noher").low.her);
        assert_eq!(c.pipeline_config("gmah"), c.gmah_config());
        let c = TrashExperimentConfig::resolve(
            &args(5000, Some(1000), Some("random,gmah,gmah")),
            "c".into(),
        )
        .unwrap();
        assert_eq!(c.methods, vec!["gmah", "random"]);
        let e =
            TrashExperimentConfig::resolve(&args(5000, Some(1000), Some("gmah,qmx")), "c".into())
                .unwrap_err()
                .to_string();
        assert!(e.contains("`qmx`") && e.contains("qmix"), "{e}");
        let e = TrashExperimentConfig::resolve(&args(50_000, None, None), "c".into())
            .unwrap_err()
            .to_string();
        assert!(e.contains("--mix-steps") && e.contains("100000"), "{e}");
    }

    #[test]
    fn visits_count_every_agent_cell() {
        let cfg = TrashGridConfig::default();
        let mut env = make_env(&cfg).unwrap();
        env.reset_in_place(7);
        let mut v = Visits::new(&cfg);
        let ep = play_observed(&mut env, &mut v, None, &mut |_, a| {
            a.iter_mut().for_each(|x| *x = 1); // turn left: nobody moves
            Ok(())
        })
        .unwrap();
        assert_eq!(ep.length, 128);
        for (i, c) in v.counts.iter().enumerate() {
            assert_eq!(c.iter().sum::<u64>(), 129, "agent {i}: s_0..s_T");
            let a = env.agents()[i];
            assert_eq!(c[a.row as usize * v.cols + a.col as usize], 129);
        }
    }
}
