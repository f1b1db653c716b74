//! The `gmah-train` command line: argument types (clap) and [`run`], which the thin binary calls.

use std::path::PathBuf;

use anyhow::{bail, Context};
use clap::{Parser, Subcommand, ValueEnum};
use gmah_env::doorkey::DoorKeyConfig;

use crate::algos::{a2c, ppo};
use crate::harness::config::load as load_config_file;
use crate::harness::RunOpts;

pub mod marl;
pub mod trash;

#[derive(Debug, Parser)]
#[command(
    name = "gmah-train",
    about = "Train and evaluate GMAH and its baselines"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum DoorKeyAlgo {
    /// GMAH's goal-conditioned low level.
    Low,
    /// GMAH's high level over the subgoal set (needs --low).
    High,
    Ppo,
    A2c,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Train on DoorKey (resumes automatically when --out holds a checkpoint).
    Doorkey {
        algo: DoorKeyAlgo,
        /// JSON file with (some of) the algorithm's config fields.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Frame budget (overrides the config's `total_frames`).
        #[arg(long)]
        frames: Option<u64>,
        #[arg(long)]
        seed: Option<u64>,
        /// DoorKey horizon T (default 256).
        #[arg(long, default_value_t = 256)]
        max_steps: u32,
        /// For `high`: the low-level run folder.
        #[arg(long)]
        low: Option<PathBuf>,
        /// For `high`: GMAH-no (no adaptive trigger).
        #[arg(long)]
        no_adapt: bool,
        #[arg(long)]
        quiet: bool,
        #[arg(long)]
        out: PathBuf,
    },
    /// GMAH on Trash-Grid: train a stage (or `all`) into a pipeline folder (see `cli::trash`).
    Trash(crate::cli::trash::TrashArgs),
    /// The paper's comparisons: `doorkey` (GMAH-adapt, GMAH-no, PPO, A2C) or `trash` (GMAH with
    /// and without mixer fine-tuning, MAPPO, QMIX, COMA, IPPO, scripted, random).
    Experiment {
        #[command(subcommand)]
        env: ExperimentEnv,
    },
    /// Measure training speed: PPO (CleanRL defaults) on DoorKey for --frames frames in a
    /// temporary folder; prints JSON with frames/s and where the time went.
    Bench {
        #[arg(long, default_value_t = 262_144)]
        frames: u64,
        #[arg(long, default_value_t = 256)]
        max_steps: u32,
    },
    /// Time the PPO update and a batch-1 forward alone (DoorKey's PPO shapes); prints JSON
    /// (`scripts/bench-vs-pytorch` sets it beside PyTorch; see `gmah_trainer::bench_update`).
    BenchUpdate(crate::bench_update::BenchUpdateArgs),
    /// Time QMIX's gradient step alone on a batch of given episode lengths (the defaults'
    /// shapes), against the same batch padded to its longest; prints JSON (see
    /// `gmah_trainer::algos::qmix::bench`).
    BenchQmix {
        /// Episode lengths, cycled over the batch of 32 (1..=128).
        #[arg(long, value_delimiter = ',', default_value = "128,40")]
        lengths: Vec<usize>,
        /// Timed steps of each batch (after one untimed).
        #[arg(long, default_value_t = 20)]
        steps: usize,
        /// `raw` or `features`.
        #[arg(long, default_value = "raw")]
        encoding: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Evaluate a run folder's policy on fresh episodes.
    Eval {
        #[arg(long, required_unless_present = "policy")]
        run: Option<PathBuf>,
        /// Evaluate a reference policy instead of a run: `scripted` or `random` (with --env).
        #[arg(long)]
        policy: Option<String>,
        /// Environment of --policy (`trash`).
        #[arg(long)]
        env: Option<String>,
        #[arg(long, default_value_t = 100)]
        episodes: usize,
        /// Argmax actions instead of sampling.
        #[arg(long)]
        greedy: bool,
        #[arg(long, default_value_t = 12345)]
        seed: u64,
        /// Print the report as JSON (keys: see `gmah_trainer::envs::doorkey::eval`).
        #[arg(long)]
        json: bool,
        /// Trash-Grid pipelines: change a deployment setting, KEY=VALUE (repeatable):
        /// low_temperature, mask, adaptive, eps1, eps2, max_interval.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// Trash-Grid pipelines: write every step of every episode to this file as JSON lines
        /// (`episode`, `t`, `goals`, `reasons`, `actions`, `rewards`, `q_tot`).
        #[arg(long, value_name = "FILE")]
        trace: Option<PathBuf>,
        /// Trash-Grid pipelines: evaluate on seeded layouts with K1 small and K2 big trash
        /// (K1 + K2 at most the pipeline's 10 slots; the missing slots read as gone).
        #[arg(long, value_name = "K1,K2")]
        trash: Option<String>,
        /// Trash-Grid pipelines: every episode starts from this explicit layout (JSON, as
        /// `gmah-env trash layout` writes it).
        #[arg(long, value_name = "FILE")]
        layout: Option<PathBuf>,
    },
}

/// The environments of `gmah-train experiment`.
#[derive(Debug, Subcommand)]
pub enum ExperimentEnv {
    /// GMAH-adapt, GMAH-no, PPO and A2C on DoorKey with one frame budget and seeds.
    Doorkey {
        /// Frames per method (GMAH: high-level frames).
        #[arg(long, default_value_t = 1_000_000)]
        frames: u64,
        /// Low-level pre-training frames per seed (default: --frames).
        #[arg(long)]
        low_frames: Option<u64>,
        #[arg(long, default_value_t = 3)]
        seeds: u64,
        #[arg(long, default_value_t = 256)]
        max_steps: u32,
        #[arg(long, default_value_t = 200)]
        eval_episodes: usize,
        #[arg(long)]
        quiet: bool,
        #[arg(long)]
        out: PathBuf,
    },
    /// GMAH and the MARL baselines on Trash-Grid (see `trash::experiment`).
    Trash(crate::experiment::trash::TrashExperimentArgs),
    /// Add the trained rows of one `experiment trash` folder to another's (same settings; see
    /// `gmah_trainer::experiment::trash::merge`): rewrites the summary, statistics, curves and
    /// plots of --into.
    TrashMerge {
        /// The experiment folder that receives the rows (e.g. trainer/results/trash_equal_total).
        #[arg(long, value_name = "DIR")]
        into: PathBuf,
        /// The experiment folder whose rows are added.
        #[arg(long, value_name = "DIR")]
        from: PathBuf,
    },
    /// Recompute the rliable statistics of a Trash-Grid experiment from its `summary.json`
    /// alone (per-seed returns and references), check them against the summary's own block,
    /// and redraw `iqm.png`, `profiles.png`, `improvement.png`.
    TrashStatistics {
        /// The experiment's `summary.json` (e.g. trainer/results/trash_equal/summary.json).
        #[arg(long, value_name = "FILE")]
        summary: PathBuf,
        /// Bootstrap replications (default: the summary's own, which reproduces its block).
        #[arg(long)]
        bootstrap_reps: Option<usize>,
        /// Folder for `statistics.json` and the plots (default: print only).
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

/// The command's config: `path` (if given) deep-merged over `defaults`.
fn load_config<C: serde::Serialize + serde::de::DeserializeOwned>(
    path: &Option<PathBuf>,
    defaults: C,
) -> anyhow::Result<C> {
    Ok(load_config_file(path.as_deref(), defaults)?)
}

fn opts(quiet: bool, label: &str, env: &DoorKeyConfig) -> RunOpts {
    RunOpts {
        quiet,
        stop_after_updates: None,
        label: label.into(),
        env_config: serde_json::to_value(env).unwrap_or_default(),
    }
}

/// Runs one command.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Doorkey {
            algo,
            config,
            frames,
            seed,
            max_steps,
            low,
            no_adapt,
            quiet,
            out,
        } => {
            let env_cfg = DoorKeyConfig {
                max_steps,
                ..DoorKeyConfig::default()
            };
            env_cfg.validate().context("--max-steps")?;
            if frames == Some(0) {
                bail!("--frames must be at least 1");
            }
            let make = crate::envs::doorkey::factory(max_steps);
            let summary = match algo {
                DoorKeyAlgo::Ppo => {
                    let mut c = load_config(&config, ppo::PpoConfig::default())?;
                    frames.inspect(|&f| c.total_frames = f);
                    seed.inspect(|&s| c.seed = s);
                    ppo::train(&c, "doorkey", &make, &out, &opts(quiet, "ppo", &env_cfg))
                }
                DoorKeyAlgo::A2c => {
                    let mut c = load_config(&config, a2c::A2cConfig::default())?;
                    frames.inspect(|&f| c.total_frames = f);
                    seed.inspect(|&s| c.seed = s);
                    a2c::train(&c, "doorkey", &make, &out, &opts(quiet, "a2c", &env_cfg))
                }
                DoorKeyAlgo::Low => {
                    let mut c =
                        load_config(&config, crate::gmah::doorkey::low::LowConfig::default())?;
                    frames.inspect(|&f| c.ppo.total_frames = f);
                    seed.inspect(|&s| c.ppo.seed = s);
                    crate::gmah::doorkey::low::train(
                        &c,
                        "doorkey",
                        &make,
                        &out,
                        &opts(quiet, "gmah-low", &env_cfg),
                    )
                }
                DoorKeyAlgo::High => {
                    let mut c =
                        load_config(&config, crate::gmah::doorkey::high::HighConfig::default())?;
                    frames.inspect(|&f| c.ppo.total_frames = f);
                    seed.inspect(|&s| c.ppo.seed = s);
                    if no_adapt {
                        c.scheduler.adaptive = false;
                    }
                    let Some(low) = low else {
                        bail!("`doorkey high` needs --low DIR (a `doorkey low` run folder)")
                    };
                    crate::gmah::doorkey::high::train(
                        &c,
                        "doorkey",
                        &make,
                        &low,
                        &out,
                        &opts(quiet, "gmah-high", &env_cfg),
                    )
                }
            }
            .with_context(|| format!("training into {}", out.display()))?;
            println!("{}", serde_json::to_string_pretty(&summary)?);
            Ok(())
        }
        Command::Trash(args) => crate::cli::trash::run(args),
        Command::Experiment {
            env:
                ExperimentEnv::Doorkey {
                    frames,
                    low_frames,
                    seeds,
                    max_steps,
                    eval_episodes,
                    quiet,
                    out,
                },
        } => {
            let cfg = crate::experiment::doorkey::ExperimentConfig {
                frames,
                low_frames: low_frames.unwrap_or(frames),
                seeds,
                max_steps,
                eval_episodes,
            };
            let s = crate::experiment::doorkey::run_doorkey(&cfg, &out, quiet)
                .with_context(|| format!("experiment into {}", out.display()))?;
            println!("{}", serde_json::to_string_pretty(&s)?);
            Ok(())
        }
        Command::Experiment {
            env: ExperimentEnv::Trash(args),
        } => {
            use crate::experiment::trash as te;
            let command = command_line();
            let cfg = te::TrashExperimentConfig::resolve(&args, command)?;
            if args.dry_run {
                print!("{}", te::dry_run(&cfg, &args.out));
                return Ok(());
            }
            let exe = std::env::current_exe().context("locating the gmah-train binary")?;
            let s = te::run(&cfg, &args.out, &exe, args.quiet)
                .with_context(|| format!("experiment into {}", args.out.display()))?;
            print!("{}", te::summary_md(&s));
            Ok(())
        }
        Command::Experiment {
            env: ExperimentEnv::TrashMerge { into, from },
        } => {
            let s = crate::experiment::trash::merge(&into, &from)?;
            let added = s
                .merged
                .last()
                .map(|p| p.methods.join(", "))
                .unwrap_or_default();
            println!(
                "added {added} to {}: {} rows; summary.json, summary.md, curves.csv and the plots rewritten",
                into.display(),
                s.methods.len()
            );
            Ok(())
        }
        Command::Experiment {
            env:
                ExperimentEnv::TrashStatistics {
                    summary,
                    bootstrap_reps,
                    out,
                },
        } => {
            crate::experiment::trash::recompute_statistics(&summary, bootstrap_reps, out.as_deref())
        }
        Command::Bench { frames, max_steps } => {
            let dir = std::env::temp_dir().join(format!("gmah-bench-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            let env_cfg = DoorKeyConfig {
                max_steps,
                ..DoorKeyConfig::default()
            };
            let cfg = ppo::PpoConfig {
                total_frames: frames,
                ..Default::default()
            };
            let s = ppo::train(
                &cfg,
                "doorkey",
                &crate::envs::doorkey::factory(max_steps),
                &dir,
                &opts(true, "bench", &env_cfg),
            )?;
            let _ = std::fs::remove_dir_all(&dir);
            let t = s.timing;
            let total = s.wall_time_s.max(1e-9);
            println!(
                "{}",
                serde_json::to_string_pretty(&serde_json::json!({
                    "algorithm": "ppo",
                    "env": "doorkey",
                    "frames": s.global_step,
                    "wall_time_s": s.wall_time_s,
                    "frames_per_s": s.frames_per_s,
                    "env_step_s": t.env,
                    "rollout_forward_s": t.forward,
                    "update_s": t.update,
                    "other_s": total - t.env - t.forward - t.update,
                    "share": {
                        "env_step": t.env / total,
                        "rollout_forward": t.forward / total,
                        "update": t.update / total,
                    },
                    "rayon_threads": std::env::var("RAYON_NUM_THREADS").unwrap_or_default(),
                }))?
            );
            Ok(())
        }
        Command::BenchUpdate(args) => {
            let report = crate::bench_update::run(&args)?;
            println!("{}", serde_json::to_string(&report)?);
            Ok(())
        }
        Command::BenchQmix {
            lengths,
            steps,
            encoding,
            seed,
        } => {
            let encoding: crate::algos::marl::Encoding =
                serde_json::from_value(serde_json::Value::String(encoding.clone())).map_err(
                    |_| anyhow::anyhow!("--encoding must be `raw` or `features`, got `{encoding}`"),
                )?;
            let report =
                crate::algos::qmix::bench::bench_gradient_step(&lengths, steps, encoding, seed)?;
            println!("{}", serde_json::to_string(&report)?);
            Ok(())
        }
        Command::Eval {
            run,
            policy,
            env,
            episodes,
            greedy,
            seed,
            json,
            set,
            trace,
            trash,
            layout,
        } => {
            let deploy = crate::gmah::trash::evaluate::DeployOpts {
                set,
                trace,
                trash,
                layout,
            };
            if episodes == 0 {
                bail!("--episodes must be at least 1");
            }
            let evaluation = match (run, policy) {
                (Some(dir), None) => {
                    crate::registry::evaluate(&dir, episodes, greedy, seed, &deploy)?
                }
                (Some(_), Some(_)) => bail!("give either --run or --policy, not both"),
                (None, Some(policy)) => {
                    if !deploy.is_empty() {
                        bail!("--set and --trace apply to a pipeline; they need --run DIR");
                    }
                    let rep = trash::eval_reference(&policy, env.as_deref(), episodes, seed)?;
                    crate::registry::Evaluation::of(&rep, rep.line())?
                }
                (None, None) => bail!("give --run DIR or --policy scripted|random --env trash"),
            };
            print_out(if json {
                &evaluation.json
            } else {
                &evaluation.line
            })
        }
    }
}

/// This process's command line, arguments quoted where the shell would need it.
fn command_line() -> String {
    std::env::args()
        .map(|a| {
            if !a.is_empty()
                && a.chars()
                    .all(|c| c.is_ascii_alphanumeric() || "-_./=,:".contains(c))
            {
                a
            } else {
                format!("'{}'", a.replace('\'', "'\\''"))
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}

/// Prints a line to stdout; a closed pipe (`| head`) ends quietly instead of panicking.
pub(crate) fn print_out(text: &str) -> anyhow::Result<()> {
    use std::io::Write;
    match writeln!(std::io::stdout(), "{text}") {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
        _ => Ok(()),
    }
}
