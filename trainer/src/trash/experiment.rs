//! `gmah-train experiment trash`: the paper's multi-agent comparison on Trash-Grid (issue 6).
//! For every seed k = 1..=K it trains GMAH and the four MARL baselines with the same budget of
//! N joint environment steps, evaluates every trained team on the same E layouts, and writes:
//!
//! | file | content |
//! |---|---|
//! | `curves.csv` | `method,global_step,mean,ci95_lo,ci95_hi,n_seeds`: the training team return (the runs' `charts/episodic_return` window) vs joint env steps, each seed linearly interpolated onto 100 grid points up to N, then mean and 95% interval over the seeds that have a value there |
//! | `curves.png` | those curves (mean with a 95% band), `scripted` and `random` as horizontal lines at their evaluation return |
//! | `summary.json` / `summary.md` | per method, mean and 95% interval over seeds of the evaluation's team return, trash delivered, share of full clears, collisions and episode length; the final training window return; training steps, wall time and steps/s; the low-level (and trigger) pre-training separately; the exact command line |
//! | `heatmap_<method>_agent<i>.png` | `gmah` and `mappo`: cells each agent occupied (every state s_0..s_T of an episode), summed over the evaluation episodes of all seeds |
//! | `gmah_episode.png`, `gmah_episode/step_NNN.png` | GMAH's first evaluation episode of seed 1, every step as a PNG frame and a sheet of up to 16 evenly spaced frames |
//! | `experiment.json`, `gmah_config.json` | the resolved experiment settings and the GMAH pipeline config every seed trains with |
//!
//! Rows: `gmah` (the pipeline after mixer fine-tuning, `mix/`), `gmah-nomix` (the same pipeline's
//! `high/`, before fine-tuning), `mappo`, `qmix`, `coma`, `ippo`, and the untrained references
//! `scripted` ([`gmah_env::trash_grid::ScriptedTeam`]) and `random` (one evaluation each).
//!
//! Budgets: GMAH's high stage gets N minus the mix budget (default [`MixConfig`]'s 60k), so its
//! high + mix steps equal N; its low level (`--low-steps`, default [`LowConfig`]'s 3M) and the
//! trigger's autoencoder are pre-training, counted and reported apart and not in N.
//!
//! Layout: `<out>/seed<k>/gmah/` is a pipeline folder (`low/`, `high/`, `mix/`, as
//! `gmah-train trash all` makes it with `TrashConfig::default()`, seed k and these budgets);
//! `<out>/seed<k>/{mappo,qmix,coma,ippo}/` are run folders of `gmah-train trash <algo>`. Each
//! training run is a child process of this binary (`RAYON_NUM_THREADS=1`, output appended to
//! `<run>/train.log`), up to `--jobs` at a time. A run whose `meta.json` says it finished its
//! budget is skipped, so re-running the command only trains what is missing; an unfinished run
//! is handed to its trainer again (the GMAH stages resume; see [`crate::marl`] for the
//! baselines).
//!
//! Evaluation is the `gmah-train eval` code path with its defaults: episode k of every method
//! is seeded `derive(12345, [k])`; GMAH acts in the pipeline's default mode (greedy high level,
//! low level as trained) through [`TeamEvaluator`]; MAPPO, COMA, IPPO sample their actors and
//! QMIX is greedy ([`crate::marl::cli::eval_run`]). The heatmap and rendering passes replay the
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

use crate::checkpoint::{write_atomic, write_json, Meta, RunDir, METRICS_FILE};
use crate::core::rng::derive;
use crate::error::TrainerError;
use crate::marl::cli::{eval_run, TeamPolicy};
use crate::plot::{
    heatmap, image_sheet, line_chart_legend_right, nice_range, Series, Tile, PALETTE,
};
use crate::stats::{column, interp_curve, mean_ci, MeanCi};
use crate::trash::deploy::{Pipeline, TeamEvaluator};
use crate::trash::eval::{eval_random, eval_scripted, play, report, TeamEpisode, TrashReport};
use crate::trash::low::LowConfig;
use crate::trash::mixer::MixConfig;
use crate::trash::pipeline::TrashConfig;
use crate::trash::{make_env, HIGH_DIR, LOW_DIR, MIX_DIR};

/// Every row of the comparison, in table and plotting order.
pub const METHODS: [&str; 8] = [
    "gmah",
    "gmah-nomix",
    "mappo",
    "qmix",
    "coma",
    "ippo",
    "scripted",
    "random",
];
/// The MARL baselines, each trained by `gmah-train trash <name>`.
pub const BASELINES: [&str; 4] = ["mappo", "qmix", "coma", "ippo"];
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
    /// GMAH mixer fine-tuning steps, part of --steps (default: MixConfig's, 60,000).
    #[arg(long)]
    pub mix_steps: Option<u64>,
    /// Evaluation episodes per trained run (and per reference policy).
    #[arg(long, default_value_t = 100)]
    pub eval_episodes: usize,
    /// Training runs at a time (child processes, one thread each).
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Comma-separated subset of: gmah, gmah-nomix, mappo, qmix, coma, ippo, scripted, random.
    #[arg(long, value_delimiter = ',')]
    pub methods: Option<Vec<String>>,
    /// No progress lines.
    #[arg(long)]
    pub quiet: bool,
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
            command,
        })
    }

    fn has(&self, method: &str) -> bool {
        self.methods.iter().any(|m| m == method)
    }

    fn has_gmah(&self) -> bool {
        self.has("gmah") || self.has("gmah-nomix")
    }

    /// The GMAH pipeline config of every seed (the seed itself is applied by `--seed`).
    pub fn gmah_config(&self) -> TrashConfig {
        let mut c = TrashConfig::default();
        c.low.ppo.total_frames = self.low_steps;
        c.high.ppo.total_frames = self.high_steps;
        c.mix.total_frames = self.mix_steps;
        c
    }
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

// ---------------------------------------------------------------------------------------------
// Training: one child process per run, up to `jobs` at a time.

/// One training run to do.
#[derive(Debug, Clone)]
struct Job {
    label: String,
    dir: PathBuf,
    args: Vec<OsString>,
}

/// Whether the run folder `dir` finished a budget of at least `budget` steps.
pub fn finished_at(dir: &Path, budget: u64) -> bool {
    RunDir::open(dir)
        .and_then(|d| d.meta())
        .is_ok_and(|m| m.finished && m.global_step >= budget)
}

fn seed_dir(out: &Path, seed: u64) -> PathBuf {
    out.join(format!("seed{seed}"))
}

/// Steps still to train in the run folder `dir` for a budget of `budget`.
fn remaining(dir: &Path, budget: u64) -> u64 {
    let done = RunDir::open(dir)
        .and_then(|d| d.meta())
        .map_or(0, |m| m.global_step);
    budget.saturating_sub(done)
}

/// Rough single-thread training speeds (joint env steps/s) from the smoke run in
/// `trainer/RESULTS.md` (2 jobs on 2 shared cores), only to start the longest runs first.
const SPEED: [(&str, f64); 7] = [
    ("low", 2300.0),
    ("high", 15000.0),
    ("mix", 1250.0),
    ("qmix", 1670.0),
    ("coma", 1670.0),
    ("ippo", 3600.0),
    ("mappo", 5000.0),
];

fn seconds(what: &str, steps: u64) -> f64 {
    let v = SPEED.iter().find(|s| s.0 == what).map_or(1000.0, |s| s.1);
    steps as f64 / v
}

/// The runs the selected methods need, the longest (estimated) first so parallel jobs end
/// together, and the labels of those already complete.
fn plan(cfg: &TrashExperimentConfig, out: &Path) -> (Vec<Job>, Vec<String>) {
    let gmah_cfg = out.join("gmah_config.json");
    let mut jobs: Vec<(f64, Job)> = Vec::new();
    let mut done = Vec::new();
    for seed in 1..=cfg.seeds {
        let sd = seed_dir(out, seed);
        let mut runs: Vec<(String, PathBuf, f64, Vec<OsString>)> = Vec::new();
        if cfg.has_gmah() {
            let dir = sd.join(GMAH_DIR);
            let est = [
                (LOW_DIR, "low", cfg.low_steps),
                (HIGH_DIR, "high", cfg.high_steps),
                (MIX_DIR, "mix", cfg.mix_steps),
            ]
            .iter()
            .map(|&(sub, speed, budget)| seconds(speed, remaining(&dir.join(sub), budget)))
            .sum::<f64>();
            let args = ["trash", "all", "--config"]
                .map(OsString::from)
                .into_iter()
                .chain([gmah_cfg.clone().into()])
                .collect();
            runs.push(("gmah".into(), dir, est, args));
        }
        for algo in BASELINES.into_iter().filter(|a| cfg.has(a)) {
            let dir = sd.join(algo);
            let est = seconds(algo, remaining(&dir, cfg.steps));
            let args = ["trash", algo, "--steps", &cfg.steps.to_string()]
                .map(OsString::from)
                .into();
            runs.push((algo.into(), dir, est, args));
        }
        for (name, dir, est, mut args) in runs {
            let label = format!("seed {seed} {name}");
            let complete = if name == "gmah" {
                finished_at(&dir.join(LOW_DIR), cfg.low_steps)
                    && finished_at(&dir.join(HIGH_DIR), cfg.high_steps)
                    && finished_at(&dir.join(MIX_DIR), cfg.mix_steps)
            } else {
                finished_at(&dir, cfg.steps)
            };
            if complete {
                done.push(label);
                continue;
            }
            let seed_arg = seed.to_string();
            args.extend(["--seed", &seed_arg, "--quiet", "--out"].map(OsString::from));
            args.push(dir.clone().into());
            jobs.push((est, Job { label, dir, args }));
        }
    }
    // Stable: equal estimates keep seed order.
    jobs.sort_by(|a, b| b.0.total_cmp(&a.0));
    (jobs.into_iter().map(|j| j.1).collect(), done)
}

fn spawn(exe: &Path, job: &Job) -> anyhow::Result<Child> {
    std::fs::create_dir_all(&job.dir).with_context(|| format!("creating {}", job.dir.display()))?;
    let log_path = job.dir.join(LOG_FILE);
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .with_context(|| format!("opening {}", log_path.display()))?;
    let shown: Vec<String> = job
        .args
        .iter()
        .map(|a| a.to_string_lossy().into_owned())
        .collect();
    use std::io::Write;
    writeln!(log, "== {} {}", exe.display(), shown.join(" "))
        .with_context(|| format!("writing {}", log_path.display()))?;
    let err = log
        .try_clone()
        .with_context(|| format!("opening {}", log_path.display()))?;
    Command::new(exe)
        .args(&job.args)
        .env("RAYON_NUM_THREADS", "1")
        .env(
            "RUST_LOG",
            std::env::var("RUST_LOG").unwrap_or_else(|_| "info".into()),
        )
        .stdin(Stdio::null())
        .stdout(log)
        .stderr(err)
        .spawn()
        .with_context(|| format!("starting {} for {}", exe.display(), job.label))
}

/// Runs `jobs` with up to `parallel` children at a time; fails after all have ended if any
/// failed, naming each failed run and its log.
fn run_jobs(exe: &Path, jobs: Vec<Job>, parallel: usize, quiet: bool) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let say = |msg: String| {
        if !quiet {
            eprintln!("[{:>8.1}s] {msg}", t0.elapsed().as_secs_f64());
        }
    };
    let mut pending: VecDeque<Job> = jobs.into();
    let mut running: Vec<(Job, Child, Instant)> = Vec::new();
    let mut failed = Vec::new();
    loop {
        while running.len() < parallel.max(1) {
            let Some(job) = pending.pop_front() else {
                break;
            };
            match spawn(exe, &job) {
                Ok(child) => {
                    say(format!(
                        "start {} ({} queued), log {}",
                        job.label,
                        pending.len(),
                        job.dir.join(LOG_FILE).display()
                    ));
                    running.push((job, child, Instant::now()));
                }
                Err(e) => failed.push(format!("{}: {e:#}", job.label)),
            }
        }
        if running.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
        let mut i = 0;
        while i < running.len() {
            match running[i].1.try_wait() {
                Ok(None) => i += 1,
                result => {
                    let (job, _, started) = running.swap_remove(i);
                    let took = started.elapsed().as_secs_f64();
                    match result {
                        Ok(Some(st)) if st.success() => {
                            say(format!("done  {} in {took:.1}s", job.label))
                        }
                        Ok(Some(st)) => {
                            say(format!("FAIL  {} after {took:.1}s ({st})", job.label));
                            failed.push(format!(
                                "{}: {st}, see {}",
                                job.label,
                                job.dir.join(LOG_FILE).display()
                            ));
                        }
                        Ok(None) => unreachable!("matched above"),
                        Err(e) => failed.push(format!("{}: waiting for it: {e}", job.label)),
                    }
                }
            }
        }
    }
    if !failed.is_empty() {
        bail!(
            "{} training run(s) failed:\n  {}",
            failed.len(),
            failed.join("\n  ")
        );
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Curves.

/// One seed's training curve: joint env steps and the team return logged there.
pub type Curve = (Vec<f64>, Vec<f64>);

/// GMAH's curve: the high stage, then the mix stage shifted by `offset` (the high stage's last
/// step), as one run of high + mix steps.
pub fn stitch(high: &Curve, mix: &Curve, offset: f64) -> Curve {
    let mut c = high.clone();
    c.0.extend(mix.0.iter().map(|s| s + offset));
    c.1.extend(mix.1.iter().copied());
    c
}

/// The common grid: `GRID_POINTS` evenly spaced steps up to `steps`.
pub fn grid(steps: u64) -> Vec<f64> {
    (1..=GRID_POINTS)
        .map(|k| steps as f64 * k as f64 / GRID_POINTS as f64)
        .collect()
}

/// Mean and 95% interval over the seeds' curves at each grid point, and how many seeds have a
/// value there (each curve linearly interpolated, see [`interp_curve`]).
pub fn band(curves: &[Curve], xs: &[f64]) -> Vec<(MeanCi, usize)> {
    xs.iter()
        .map(|&x| {
            let v: Vec<f64> = curves.iter().map(|(s, y)| interp_curve(s, y, x)).collect();
            (mean_ci(&v), v.iter().filter(|y| y.is_finite()).count())
        })
        .collect()
}

/// Last finite value of a curve.
fn last_finite(c: &Curve) -> Option<f64> {
    c.1.iter().rev().copied().find(|y| y.is_finite())
}

fn read_curve(run: &Path) -> anyhow::Result<Curve> {
    let p = run.join(METRICS_FILE);
    column(&p, "charts/episodic_return").with_context(|| format!("reading {}", p.display()))
}

fn meta_of(run: &Path) -> anyhow::Result<Meta> {
    RunDir::open(run)
        .and_then(|d| d.meta())
        .with_context(|| format!("reading the checkpoint of {}", run.display()))
}

// ---------------------------------------------------------------------------------------------
// Evaluation, with the visitation counts and the rendered episode.

/// Cells each agent occupied, `[agent][row * cols + col]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Visits {
    pub rows: usize,
    pub cols: usize,
    pub counts: Vec<Vec<u64>>,
}

impl Visits {
    pub fn new(cfg: &TrashGridConfig) -> Self {
        let (rows, cols) = (cfg.rows as usize, cfg.cols as usize);
        Visits {
            rows,
            cols,
            counts: vec![vec![0; rows * cols]; cfg.n_agents()],
        }
    }

    /// Counts every agent's current cell.
    pub fn record(&mut self, env: &TrashGrid) {
        for (c, a) in self.counts.iter_mut().zip(env.agents()) {
            c[a.row as usize * self.cols + a.col as usize] += 1;
        }
    }
}

/// Plays one episode with [`play`], counting every state it passes through (s_0..s_T) and,
/// with `frames`, drawing each of them.
fn play_observed(
    env: &mut TrashGrid,
    visits: &mut Visits,
    mut frames: Option<&mut Vec<Image>>,
    act: &mut dyn FnMut(&TrashGrid, &mut [Action]) -> crate::Result<()>,
) -> crate::Result<TeamEpisode> {
    let ep = play(env, &mut |e, a| {
        visits.record(e);
        if let Some(f) = frames.as_deref_mut() {
            f.push(render::image(e, CELL_PX));
        }
        act(e, a)
    })?;
    visits.record(env);
    if let Some(f) = frames {
        f.push(render::image(env, CELL_PX));
    }
    Ok(ep)
}

/// One method's evaluation on one seed.
#[derive(Debug, Clone, Serialize)]
pub struct SeedResult {
    /// Training seed (`null` for the untrained references).
    pub seed: Option<u64>,
    pub eval: TrashReport,
    /// Joint env steps trained (GMAH: high + mix, or high for `gmah-nomix`).
    pub env_steps: u64,
    /// Training wall time from the runs' `meta.json` (summed over resumes).
    pub wall_time_s: f64,
    pub steps_per_s: f64,
    /// Last value of the training curve (the final window of training episodes).
    pub train_final_return: Option<f64>,
}

/// Evaluates a GMAH pipeline stage folder (`mix/` or `high/`) like `gmah-train eval --run` (the
/// pipeline's default mode); with `visits`, replays each episode to count cells (and to draw
/// episode 0 into `frames`), checking the replay reproduces the evaluation.
fn eval_gmah(
    stage_dir: &Path,
    episodes: usize,
    visits: Option<&mut Visits>,
    mut frames: Option<&mut Vec<Image>>,
) -> anyhow::Result<(TrashReport, Vec<TeamEpisode>)> {
    let pipe =
        Pipeline::load(stage_dir).with_context(|| format!("loading {}", stage_dir.display()))?;
    let want = stage_dir.file_name().and_then(|n| n.to_str()).unwrap_or("");
    if pipe.stage != want {
        bail!(
            "{}: loaded the `{}` stage instead of `{want}`",
            stage_dir.display(),
            pipe.stage
        );
    }
    let ev = TeamEvaluator::new(&pipe, pipe.default_mode(EVAL_SEED));
    let eps = ev.evaluate(episodes, EVAL_SEED)?;
    if let Some(v) = visits {
        let mut env = make_env(&pipe.env)?;
        let mut replay = make_env(&pipe.env)?;
        for (k, want_ep) in eps.iter().enumerate() {
            let layout = derive(EVAL_SEED, &[k as u64]);
            env.reset_in_place(layout);
            let mut trace = Vec::new();
            let ep = ev.run_episode(&mut env, k as u64, Some(&mut trace))?;
            replay.reset_in_place(layout);
            let mut steps = trace.iter();
            let f = if k == 0 { frames.as_deref_mut() } else { None };
            let again = play_observed(&mut replay, v, f, &mut |_, a| {
                let st = steps.next().ok_or_else(|| {
                    TrainerError::Config("the replay outlasted the traced episode".into())
                })?;
                a.copy_from_slice(&st.actions);
                Ok(())
            })?;
            if ep != *want_ep || again != ep {
                bail!(
                    "{}: evaluation episode {k} is not reproducible (evaluated {want_ep:?}, \
                     traced {ep:?}, replayed {again:?})",
                    stage_dir.display()
                );
            }
        }
    }
    let label = format!("gmah-{} (default)", pipe.stage);
    Ok((report(&label, EVAL_SEED, &eps), eps))
}

/// Evaluates a MARL run with [`eval_run`] (sampled actors, greedy QMIX); with `visits`, plays
/// the same episodes again counting cells, and checks they match.
fn eval_marl(
    run: &Path,
    episodes: usize,
    visits: Option<&mut Visits>,
) -> anyhow::Result<TrashReport> {
    let rep = eval_run(run, episodes, false, EVAL_SEED)
        .with_context(|| format!("evaluating {}", run.display()))?;
    if let Some(v) = visits {
        let (mut policy, _) = TeamPolicy::load(run, false, EVAL_SEED)?;
        let meta = meta_of(run)?;
        let env_cfg: TrashGridConfig = serde_json::from_value(meta.extra["env_config"].clone())
            .with_context(|| format!("{}: extra.env_config", run.display()))?;
        let mut env = make_env(&env_cfg)?;
        let mut eps = Vec::with_capacity(episodes);
        for k in 0..episodes {
            env.reset_in_place(derive(EVAL_SEED, &[k as u64]));
            policy.reset();
            eps.push(play_observed(&mut env, v, None, &mut |e, a| {
                policy.act(e, a)
            })?);
        }
        let again = report(&rep.policy, EVAL_SEED, &eps);
        let key = |r: &TrashReport| {
            [
                r.team_return,
                r.trash_delivered,
                r.full_clear_rate,
                r.collisions,
                r.episode_length,
            ]
        };
        if key(&again) != key(&rep) {
            bail!(
                "{}: the heatmap pass did not reproduce the evaluation ({} vs {})",
                run.display(),
                again.line(),
                rep.line()
            );
        }
    }
    Ok(rep)
}

// ---------------------------------------------------------------------------------------------
// Summary.

/// One row of the comparison.
#[derive(Debug, Clone, Serialize)]
pub struct MethodRow {
    pub method: String,
    /// Seeds evaluated (1 evaluation for the untrained references).
    pub n_seeds: usize,
    pub team_return: MeanCi,
    pub trash_delivered: MeanCi,
    pub full_clear_rate: MeanCi,
    pub collisions: MeanCi,
    pub episode_length: MeanCi,
    /// Mean over seeds of the last training window's team return (none for references).
    pub train_final_return: Option<MeanCi>,
    /// Mean over seeds of the joint env steps trained.
    pub env_steps: Option<f64>,
    pub wall_time_s: Option<MeanCi>,
    pub steps_per_s: Option<MeanCi>,
    pub per_seed: Vec<SeedResult>,
}

/// GMAH's pre-training, not counted in its `env_steps`.
#[derive(Debug, Clone, Serialize)]
pub struct Pretraining {
    /// Low-level steps per seed (joint env steps).
    pub low_steps: Vec<u64>,
    pub low_wall_time_s: MeanCi,
    pub low_steps_per_s: MeanCi,
    /// Final subgoal success rate of the low level per subgoal (mean over seeds).
    pub low_subgoal_success: Vec<(String, MeanCi)>,
    /// Trigger autoencoder pre-training steps per seed (joint env steps, frozen low level).
    pub trigger_steps: Vec<u64>,
    pub trigger_wall_time_s: MeanCi,
}

/// `summary.json`.
#[derive(Debug, Clone, Serialize)]
pub struct TrashSummary {
    pub config: TrashExperimentConfig,
    pub methods: Vec<MethodRow>,
    pub gmah_pretraining: Option<Pretraining>,
    /// How the heatmaps were counted.
    pub heatmaps: String,
    /// Which episode was rendered.
    pub rendered_episode: Option<String>,
}

fn row(method: &str, seeds: Vec<SeedResult>, trained: bool) -> MethodRow {
    let f = |g: &dyn Fn(&SeedResult) -> f64| mean_ci(&seeds.iter().map(g).collect::<Vec<_>>());
    let finals: Vec<f64> = seeds.iter().filter_map(|s| s.train_final_return).collect();
    MethodRow {
        method: method.into(),
        n_seeds: seeds.len(),
        team_return: f(&|s| s.eval.team_return),
        trash_delivered: f(&|s| s.eval.trash_delivered),
        full_clear_rate: f(&|s| s.eval.full_clear_rate),
        collisions: f(&|s| s.eval.collisions),
        episode_length: f(&|s| s.eval.episode_length),
        train_final_return: (!finals.is_empty()).then(|| mean_ci(&finals)),
        env_steps: trained
            .then(|| seeds.iter().map(|s| s.env_steps as f64).sum::<f64>() / seeds.len() as f64),
        wall_time_s: trained.then(|| f(&|s| s.wall_time_s)),
        steps_per_s: trained.then(|| f(&|s| s.steps_per_s)),
        per_seed: seeds,
    }
}

fn pretraining(cfg: &TrashExperimentConfig, out: &Path) -> anyhow::Result<Pretraining> {
    let (mut low_steps, mut low_wall, mut low_sps) = (Vec::new(), Vec::new(), Vec::new());
    let (mut trig_steps, mut trig_wall) = (Vec::new(), Vec::new());
    let mut success: Vec<(String, Vec<f64>)> = Vec::new();
    for seed in 1..=cfg.seeds {
        let dir = seed_dir(out, seed).join(GMAH_DIR);
        let low = meta_of(&dir.join(LOW_DIR))?;
        low_steps.push(low.global_step);
        low_wall.push(low.wall_time_s);
        low_sps.push(low.global_step as f64 / low.wall_time_s.max(1e-9));
        if let Some(goals) = low.extra["subgoal_summary"].as_array() {
            for (i, g) in goals.iter().enumerate() {
                let name = g["subgoal"].as_str().unwrap_or("?").to_string();
                if success.len() <= i {
                    success.push((name, Vec::new()));
                }
                success[i]
                    .1
                    .push(g["success_rate"].as_f64().unwrap_or(f64::NAN));
            }
        }
        let high = meta_of(&dir.join(HIGH_DIR))?;
        let pre = &high.extra["trigger_pretrain"];
        trig_steps.push(pre["frames"].as_u64().unwrap_or(0));
        trig_wall.push(pre["seconds"].as_f64().unwrap_or(0.0));
    }
    Ok(Pretraining {
        low_steps,
        low_wall_time_s: mean_ci(&low_wall),
        low_steps_per_s: mean_ci(&low_sps),
        low_subgoal_success: success.into_iter().map(|(n, v)| (n, mean_ci(&v))).collect(),
        trigger_steps: trig_steps,
        trigger_wall_time_s: mean_ci(&trig_wall),
    })
}

fn fmt_ci(m: &MeanCi, digits: usize) -> String {
    if m.mean.is_finite() {
        format!("{:.*} ± {:.*}", digits, m.mean, digits, m.ci95)
    } else {
        "n/a".into()
    }
}

/// `summary.md`.
pub fn summary_md(s: &TrashSummary) -> String {
    let c = &s.config;
    let mut md = format!(
        "# Trash-Grid experiment ({} joint env steps per method, {} seeds, {} evaluation episodes)\n\n\
         | method | seeds | team return | trash delivered | full clears | collisions | episode length | final training return | steps | wall time (s) | steps/s |\n\
         |---|---|---|---|---|---|---|---|---|---|---|\n",
        c.steps, c.seeds, c.eval_episodes
    );
    let opt = |m: &Option<MeanCi>, d: usize| m.as_ref().map_or("–".into(), |m| fmt_ci(m, d));
    for m in &s.methods {
        md.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            m.method,
            m.n_seeds,
            fmt_ci(&m.team_return, 3),
            fmt_ci(&m.trash_delivered, 2),
            fmt_ci(&m.full_clear_rate, 3),
            fmt_ci(&m.collisions, 2),
            fmt_ci(&m.episode_length, 1),
            opt(&m.train_final_return, 3),
            m.env_steps.map_or("–".into(), |x| format!("{x:.0}")),
            opt(&m.wall_time_s, 1),
            opt(&m.steps_per_s, 0),
        ));
    }
    md.push_str(&format!(
        "\nMean ± 95% interval (Student t) over seeds of each seed's evaluation: {} episodes, \
         layouts seeded `derive({}, [k])` for every method (the `gmah-train eval` defaults). \
         GMAH's steps are its high stage ({}) plus the mixer fine-tuning ({}); `gmah-nomix` is \
         the same pipeline's high stage alone. `scripted` and `random` are untrained (one \
         evaluation each). Final training return = the last logged window of training episodes \
         (exploration on).\n",
        c.eval_episodes, c.eval_seed, c.high_steps, c.mix_steps
    ));
    if let Some(p) = &s.gmah_pretraining {
        let goals: Vec<String> = p
            .low_subgoal_success
            .iter()
            .map(|(n, m)| format!("{n} {}", fmt_ci(m, 3)))
            .collect();
        md.push_str(&format!(
            "\nGMAH pre-training, not in the steps above, per seed: low level {:?} steps in \
             {} s ({} steps/s; final subgoal success: {}), trigger autoencoder {:?} steps in {} s.\n",
            p.low_steps,
            fmt_ci(&p.low_wall_time_s, 0),
            fmt_ci(&p.low_steps_per_s, 0),
            goals.join(", "),
            p.trigger_steps,
            fmt_ci(&p.trigger_wall_time_s, 1),
        ));
    }
    md.push_str(&format!("\nHeatmaps: {}.\n", s.heatmaps));
    if let Some(e) = &s.rendered_episode {
        md.push_str(&format!("Rendered episode: {e}.\n"));
    }
    md.push_str(&format!("\nCommand: `{}`\n", c.command));
    md
}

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
    write_json(&out.join("gmah_config.json"), &cfg.gmah_config())?;
    let (jobs, done) = plan(cfg, out);
    if !quiet {
        for d in &done {
            eprintln!("skip  {d} (complete)");
        }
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
            let (eval, curve, steps, wall) = match m {
                "gmah" | "gmah-nomix" => {
                    let dir = sd.join(GMAH_DIR);
                    let (hd, xd) = (dir.join(HIGH_DIR), dir.join(MIX_DIR));
                    let hm = meta_of(&hd)?;
                    let high = read_curve(&hd)?;
                    if m == "gmah" {
                        let xm = meta_of(&xd)?;
                        let f = if seed == 1 { Some(&mut frames) } else { None };
                        let (rep, eps) = eval_gmah(&xd, e, visits.as_mut(), f)?;
                        if seed == 1 {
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
                algo => {
                    let dir = sd.join(algo);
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
        rows.push(row(m, seeds, true));
        curves.push((m.into(), method_curves));
        if let Some(v) = visits {
            heat.push((m.into(), v));
        }
    }

    // Curves on the common grid.
    let xs = grid(cfg.steps);
    let mut csv = String::from("method,global_step,mean,ci95_lo,ci95_hi,n_seeds\n");
    let mut series = Vec::new();
    let color =
        |m: &str| PALETTE[METHODS.iter().position(|x| *x == m).unwrap_or(0) % PALETTE.len()];
    for (m, cs) in &curves {
        let b = band(cs, &xs);
        let mut s = Series {
            name: m.to_uppercase(),
            color: color(m),
            x: xs.clone(),
            mean: Vec::new(),
            lo: Vec::new(),
            hi: Vec::new(),
        };
        for (x, (mc, n)) in xs.iter().zip(&b) {
            csv.push_str(&format!(
                "{m},{x},{:.6},{:.6},{:.6},{n}\n",
                mc.mean,
                mc.mean - mc.ci95,
                mc.mean + mc.ci95
            ));
            s.mean.push(mc.mean);
            s.lo.push(mc.mean - mc.ci95);
            s.hi.push(mc.mean + mc.ci95);
        }
        series.push(s);
    }
    for (m, y) in &refs {
        series.push(Series {
            name: m.to_uppercase(),
            color: color(m),
            x: vec![0.0, cfg.steps as f64],
            mean: vec![*y; 2],
            lo: vec![*y; 2],
            hi: vec![*y; 2],
        });
    }
    write_atomic(&out.join("curves.csv"), csv.as_bytes())?;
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
    line_chart_legend_right(
        &out.join("curves.png"),
        &format!(
            "TRASH-GRID T={} ({} SEEDS, TEAM RETURN)",
            env_cfg.max_steps, cfg.seeds
        ),
        "JOINT ENV STEPS",
        "TRAINING TEAM RETURN",
        &series,
        lo,
        hi,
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

    let summary = TrashSummary {
        config: cfg.clone(),
        methods: rows,
        gmah_pretraining: if cfg.has_gmah() {
            Some(pretraining(cfg, out)?)
        } else {
            None
        },
        heatmaps: heat_note,
        rendered_episode: rendered,
    };
    write_json(&out.join("summary.json"), &summary)?;
    write_atomic(&out.join("summary.md"), summary_md(&summary).as_bytes())?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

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
            quiet: true,
            out: PathBuf::from("x"),
        };
        let c = TrashExperimentConfig::resolve(&args(1_000_000, None, None), "cmd".into()).unwrap();
        assert_eq!(c.methods.len(), METHODS.len());
        assert_eq!(
            (c.high_steps, c.mix_steps, c.low_steps),
            (940_000, 60_000, 3_000_000)
        );
        let g = c.gmah_config();
        assert_eq!(g.high.ppo.total_frames + g.mix.total_frames, 1_000_000);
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
        assert!(e.contains("--mix-steps") && e.contains("60000"), "{e}");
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
