//! `gmah-env bench --env trash|doorkey [--envs E] [--steps N]`: stepping speed of a [`VecEnv`]
//! on one core with uniformly random actions and every agent's observation written every step;
//! prints one JSON object.
//!
//! `steps` is the total number of environment steps (over all envs), so the loop runs
//! `ceil(N / E)` vectorised steps. The figure `obs_write_only_steps_per_s` times the same number
//! of steps doing nothing but writing every agent's observation into the same-shaped buffer:
//! `obs_write_share` = (time of writing alone) / (time of a full step) says how close stepping is
//! to the cost of simply writing the observations; `obs_copy_only_steps_per_s` is the memory
//! floor (copying already-made observations of the same size). Generic over [`ParallelEnv`]; an
//! environment only needs a constructor in [`run`].
//!
//! On a shared machine the wall-clock rate says as much about the neighbours as about the env,
//! so the `cpu_*` figures divide by the CPU time this thread actually ran (Linux's
//! `/proc/thread-self/schedstat`, in ns): the rate on one core while it has the core.
//! `cpu_share` is CPU time / wall time of the stepping loop (1.0 on a quiet machine).
//! `--trash-config FILE` (JSON [`TrashGridConfig`]) benchmarks another Trash-Grid size.

use std::hint::black_box;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use gmah_env::doorkey::{DoorKey, DoorKeyConfig};
use gmah_env::trash_grid::{TrashGrid, TrashGridConfig};
use gmah_env::vec_env::{splitmix64, VecEnv};
use gmah_env::{Action, ParallelEnv};
use serde::Serialize;

#[derive(Clone, Copy, ValueEnum)]
pub enum BenchEnv {
    Trash,
    Doorkey,
}

#[derive(Args)]
pub struct BenchArgs {
    /// Which environment to step.
    #[arg(long, value_enum)]
    env: BenchEnv,
    /// Number of environments stepped together.
    #[arg(long, default_value_t = 64)]
    envs: usize,
    /// Total environment steps to time (over all envs).
    #[arg(long, default_value_t = 10_000_000)]
    steps: u64,
    /// Base seed of the episodes and of the random actions.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Trash-Grid configuration (JSON; missing fields take the defaults) instead of SPEC's.
    #[arg(long)]
    trash_config: Option<std::path::PathBuf>,
}

#[derive(Serialize)]
struct Report {
    env: &'static str,
    envs: usize,
    n_agents: usize,
    observation_dim: usize,
    steps: u64,
    env_steps_per_s: f64,
    /// Env steps per second of this thread's CPU time (absent where schedstat is unreadable).
    cpu_env_steps_per_s: Option<f64>,
    cpu_obs_write_only_steps_per_s: Option<f64>,
    /// Stepping (with resets) alone, no observation written.
    cpu_step_only_steps_per_s: Option<f64>,
    cpu_share: Option<f64>,
    agent_steps_per_s: f64,
    obs_write_only_steps_per_s: f64,
    obs_write_share: f64,
    obs_copy_only_steps_per_s: f64,
    ns_per_env_step: f64,
    ns_per_env_obs_write: f64,
    episodes: u64,
    seconds: f64,
}

pub fn run(args: BenchArgs) -> Result<()> {
    if args.envs == 0 || args.steps == 0 {
        bail!("--envs and --steps must be at least 1");
    }
    let report = match args.env {
        BenchEnv::Trash => {
            let config = match &args.trash_config {
                None => TrashGridConfig::default(),
                Some(path) => {
                    let text = std::fs::read_to_string(path)
                        .with_context(|| format!("reading {}", path.display()))?;
                    serde_json::from_str(&text).with_context(|| {
                        format!("{} is not a Trash-Grid configuration", path.display())
                    })?
                }
            };
            bench(&args, "trash", || {
                TrashGrid::new(config.clone()).context("building Trash-Grid")
            })?
        }
        BenchEnv::Doorkey => bench(&args, "doorkey", || {
            DoorKey::new(DoorKeyConfig::default()).context("building DoorKey")
        })?,
    };
    println!("{}", serde_json::to_string(&report)?);
    Ok(())
}

/// Fills `actions` with uniform actions in `0..n` from a SplitMix64 stream: four actions per
/// 64-bit draw, 16 bits each mapped by multiply-shift (bias below 1e-4 for n = 6), so that
/// drawing them costs little next to stepping.
#[inline]
fn random_actions(state: &mut u64, n: u64, actions: &mut [Action]) {
    for chunk in actions.chunks_mut(4) {
        *state = splitmix64(*state);
        for (k, a) in chunk.iter_mut().enumerate() {
            *a = ((((*state >> (16 * k)) & 0xFFFF) * n) >> 16) as Action;
        }
    }
}

/// CPU time this thread has run, in ns (the first field of `/proc/thread-self/schedstat`).
fn thread_cpu_ns() -> Option<u64> {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// Wall and CPU seconds of `f`.
fn timed(f: impl FnOnce() -> Result<()>) -> Result<(f64, Option<f64>)> {
    let cpu0 = thread_cpu_ns();
    let start = Instant::now();
    f()?;
    let wall = start.elapsed().as_secs_f64();
    let cpu = cpu0
        .zip(thread_cpu_ns())
        .map(|(a, b)| b.saturating_sub(a) as f64 * 1e-9)
        .filter(|&s| s > 0.0);
    Ok((wall, cpu))
}

fn bench<E: ParallelEnv>(
    args: &BenchArgs,
    name: &'static str,
    make: impl Fn() -> Result<E>,
) -> Result<Report> {
    let envs = (0..args.envs).map(|_| make()).collect::<Result<Vec<_>>>()?;
    let mut venv = VecEnv::new(envs, args.seed).context("building the VecEnv")?;
    let spec = venv.spec();
    let vec_steps = args.steps.div_ceil(args.envs as u64);
    let total = vec_steps * args.envs as u64;
    let mut actions = vec![0 as Action; args.envs * spec.n_agents];
    let mut rng = splitmix64(args.seed ^ 0xA5A5_A5A5);
    let n_actions = spec.n_actions as u64;

    // Warm up caches and branch predictors.
    for _ in 0..vec_steps.min(1000) {
        random_actions(&mut rng, n_actions, &mut actions);
        venv.step(&actions)?;
    }
    venv.reset_all();
    let (step_secs, step_cpu) = timed(|| {
        for _ in 0..vec_steps {
            random_actions(&mut rng, n_actions, &mut actions);
            venv.step(&actions)?;
            black_box(venv.obs());
        }
        Ok(())
    })?;
    let episodes = venv.episodes_finished();

    // The same number of env steps doing nothing but writing observations.
    let od = spec.observation_dim;
    let mut obs = vec![0.0f32; args.envs * spec.n_agents * od];
    let (obs_secs, obs_cpu) = timed(|| {
        for _ in 0..vec_steps {
            for (env, out) in venv
                .envs()
                .iter()
                .zip(obs.chunks_exact_mut(spec.n_agents * od))
            {
                env.write_observations(out);
            }
            black_box(&mut obs);
        }
        Ok(())
    })?;

    // The memory floor: copying finished observations of the same size.
    let start = Instant::now();
    for _ in 0..vec_steps {
        obs.copy_from_slice(black_box(venv.obs()));
        black_box(&mut obs);
    }
    let copy_secs = start.elapsed().as_secs_f64();

    // The step alone: the same envs, actions and resets, no observation written.
    let mut envs = (0..args.envs).map(|_| make()).collect::<Result<Vec<_>>>()?;
    let mut rewards = vec![0.0f32; spec.n_agents];
    let mut infos = vec![E::Info::default(); spec.n_agents];
    let mut seed = args.seed;
    for env in &mut envs {
        seed = splitmix64(seed);
        env.reset_in_place(seed);
    }
    let (_, step_only_cpu) = timed(|| {
        for _ in 0..vec_steps {
            random_actions(&mut rng, n_actions, &mut actions);
            for (env, a) in envs.iter_mut().zip(actions.chunks_exact(spec.n_agents)) {
                if env.step_in_place(a, &mut rewards, &mut infos)?.done() {
                    seed = splitmix64(seed);
                    env.reset_in_place(seed);
                }
            }
            black_box(&rewards);
        }
        Ok(())
    })?;

    let env_steps_per_s = total as f64 / step_secs;
    let obs_write_only_steps_per_s = total as f64 / obs_secs;
    Ok(Report {
        env: name,
        envs: args.envs,
        n_agents: spec.n_agents,
        observation_dim: od,
        steps: total,
        env_steps_per_s,
        cpu_env_steps_per_s: step_cpu.map(|s| total as f64 / s),
        cpu_obs_write_only_steps_per_s: obs_cpu.map(|s| total as f64 / s),
        cpu_step_only_steps_per_s: step_only_cpu.map(|s| total as f64 / s),
        cpu_share: step_cpu.map(|s| s / step_secs),
        agent_steps_per_s: env_steps_per_s * spec.n_agents as f64,
        obs_write_only_steps_per_s,
        obs_write_share: obs_secs / step_secs,
        obs_copy_only_steps_per_s: total as f64 / copy_secs,
        ns_per_env_step: step_secs * 1e9 / total as f64,
        ns_per_env_obs_write: obs_secs * 1e9 / total as f64,
        episodes,
        seconds: step_secs,
    })
}
