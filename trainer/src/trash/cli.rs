//! The Trash-Grid part of the `gmah-train` command line: `gmah-train trash low|high|mix|all
//! [--config FILE] [--steps N] [--seed S] [--quiet] --out DIR`, and `gmah-train eval` on a
//! Trash-Grid pipeline folder or a reference policy (`--policy scripted|random --env trash`).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use gmah_env::ParallelEnv;

use crate::trash::pipeline::{self, Stage, TrashConfig};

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

/// Evaluation options that change how a pipeline is deployed (`gmah-train eval --set`,
/// `--trace`).
#[derive(Debug, Clone, Default)]
pub struct DeployOpts {
    /// `KEY=VALUE` settings, see [`crate::trash::deploy::Pipeline::set`].
    pub set: Vec<String>,
    /// JSON-lines file for every step of every episode.
    pub trace: Option<PathBuf>,
    /// `K1,K2`: other trash counts.
    pub trash: Option<String>,
    /// An explicit layout file every episode starts from.
    pub layout: Option<PathBuf>,
}

impl DeployOpts {
    pub fn is_empty(&self) -> bool {
        self.set.is_empty() && self.trace.is_none() && self.trash.is_none() && self.layout.is_none()
    }

    /// The environment to evaluate on: `base` with `--trash`'s counts, and `--layout`'s
    /// layout checked against it.
    fn env(
        &self,
        base: &gmah_env::trash_grid::TrashGridConfig,
    ) -> anyhow::Result<(
        gmah_env::trash_grid::TrashGridConfig,
        Option<gmah_env::trash_grid::TrashLayout>,
    )> {
        let mut cfg = base.clone();
        if let Some(k) = &self.trash {
            let parsed = k.split_once(',').and_then(|(a, b)| {
                Some((a.trim().parse::<u8>().ok()?, b.trim().parse::<u8>().ok()?))
            });
            let Some((k1, k2)) = parsed else {
                bail!("--trash {k}: expected K1,K2 (two whole numbers, e.g. 3,7)");
            };
            cfg.n_small = k1;
            cfg.n_big = k2;
            gmah_env::trash_grid::TrashGrid::new(cfg.clone())
                .with_context(|| format!("--trash {k}"))?;
        }
        let layout = match &self.layout {
            None => None,
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("reading {}", path.display()))?;
                Some(
                    gmah_env::trash_grid::TrashLayout::from_json(&text, &cfg)
                        .with_context(|| format!("--layout {}", path.display()))?,
                )
            }
        };
        Ok((cfg, layout))
    }
}

/// [`crate::trash::deploy::TeamEvaluator::evaluate`], writing each step to `path` as a JSON
/// line with its episode index (the same episodes and seeds).
fn write_traces(
    ev: &crate::trash::deploy::TeamEvaluator,
    episodes: usize,
    seed: u64,
    path: &Path,
) -> anyhow::Result<Vec<crate::trash::eval::TeamEpisode>> {
    use std::io::Write;
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut out = std::io::BufWriter::new(file);
    let mut env = crate::trash::make_env(&ev.pipeline.env)?;
    let mut eps = Vec::with_capacity(episodes);
    for k in 0..episodes {
        env.reset_in_place(crate::core::rng::derive(seed, &[k as u64]));
        let mut trace = Vec::new();
        eps.push(ev.run_episode(&mut env, k as u64, Some(&mut trace))?);
        for st in &trace {
            let mut line = serde_json::to_value(st)?;
            line["episode"] = serde_json::json!(k);
            writeln!(out, "{line}").with_context(|| format!("writing {}", path.display()))?;
        }
    }
    out.flush()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(eps)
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
            let algo =
                crate::marl::cli::MarlAlgo::from_name(&format!("{:?}", args.stage).to_lowercase())
                    .context("unknown MARL baseline")?;
            return crate::marl::cli::run(
                algo,
                args.config.as_deref(),
                args.steps,
                args.seed,
                args.quiet,
                &args.out,
            );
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
    print_out(&serde_json::to_string_pretty(&done)?)
}

/// Prints a line to stdout; a closed pipe (`| head`) ends quietly instead of panicking.
fn print_out(text: &str) -> anyhow::Result<()> {
    use std::io::Write;
    match writeln!(std::io::stdout(), "{text}") {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
        _ => Ok(()),
    }
}

/// `gmah-train eval` for Trash-Grid. `--greedy` makes every choice an argmax; without it the
/// pipeline's default mode is used (greedy high level, low level as trained; see
/// [`crate::trash::deploy`]). `--run DIR/high` evaluates the high level before fine-tuning.
#[allow(clippy::too_many_arguments)]
pub fn eval(
    run: Option<&Path>,
    policy: Option<&str>,
    env: Option<&str>,
    episodes: usize,
    greedy: bool,
    seed: u64,
    json: bool,
    deploy: &DeployOpts,
) -> anyhow::Result<()> {
    if run.is_none() && !deploy.is_empty() {
        bail!("--set and --trace apply to a pipeline; they need --run DIR");
    }
    let rep = match (run, policy) {
        (Some(_), Some(_)) => bail!("give either --run or --policy, not both"),
        (None, Some(p)) => {
            match env {
                Some("trash") | Some("trash-grid") => {}
                Some(other) => bail!("--env {other}: reference policies exist for `trash` only"),
                None => bail!("--policy needs --env trash"),
            }
            let cfg = gmah_env::trash_grid::TrashGridConfig::default();
            match p {
                "scripted" => crate::trash::eval::eval_scripted(&cfg, episodes, seed)?,
                "random" => crate::trash::eval::eval_random(&cfg, episodes, seed)?,
                other => bail!("--policy {other}: expected `scripted` or `random`"),
            }
        }
        (Some(dir), None) => {
            let mut pipe = crate::trash::deploy::Pipeline::load(dir)
                .with_context(|| format!("loading {}", dir.display()))?;
            for kv in &deploy.set {
                pipe.set(kv)?;
            }
            let mode = if greedy {
                crate::trash::deploy::ActMode::greedy()
            } else {
                pipe.default_mode(seed)
            };
            let ev = crate::trash::deploy::TeamEvaluator::new(&pipe, mode);
            let (env_cfg, layout) = deploy.env(&pipe.env)?;
            let eps = match &deploy.trace {
                None => ev.evaluate_on(&env_cfg, layout.as_ref(), episodes, seed)?,
                Some(_) if deploy.trash.is_some() || layout.is_some() => {
                    bail!("--trace records the pipeline's own environment; drop --trash / --layout")
                }
                Some(path) => write_traces(&ev, episodes, seed, path)?,
            };
            let label = format!(
                "gmah-{} ({})",
                pipe.stage,
                if greedy { "greedy" } else { "default" }
            );
            crate::trash::eval::report(&label, seed, &eps)
        }
        (None, None) => bail!("give --run DIR or --policy scripted|random --env trash"),
    };
    if json {
        print_out(&serde_json::to_string_pretty(&rep)?)
    } else {
        print_out(&rep.line())
    }
}
