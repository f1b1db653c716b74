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
}

#[derive(Serialize)]
struct Report {
    env: &'static str,
    envs: usize,
    steps: u64,
    env_steps_per_s: f64,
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
        BenchEnv::Trash => bench(&args, "trash", || {
            TrashGrid::new(TrashGridConfig::default()).context("building Trash-Grid")
        })?,
        BenchEnv::Doorkey => bench(&args, "doorkey", || {
            DoorKey::new(DoorKeyConfig::default()).context("building DoorKey")
        })?,
    };
    println!("{}", serde_json::to_string(&report)?);
    Ok(())
}

/// Fills `actions` with uniform actions in `0..n` from a SplitMix64 stream (a few ns each).
#[inline]
fn random_actions(state: &mut u64, n: u64, actions: &mut [Action]) {
    for a in actions {
        *state = splitmix64(*state);
        *a = (((*state >> 32) * n) >> 32) as Action;
    }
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
    let start = Instant::now();
    for _ in 0..vec_steps {
        random_actions(&mut rng, n_actions, &mut actions);
        venv.step(&actions)?;
        black_box(venv.obs());
    }
    let step_secs = start.elapsed().as_secs_f64();
    let episodes = venv.episodes_finished();

    // The same number of env steps doing nothing but writing observations.
    let od = spec.observation_dim;
    let mut obs = vec![0.0f32; args.envs * spec.n_agents * od];
    let start = Instant::now();
    for _ in 0..vec_steps {
        for (env, out) in venv
            .envs()
            .iter()
            .zip(obs.chunks_exact_mut(spec.n_agents * od))
        {
            for (agent, o) in out.chunks_exact_mut(od).enumerate() {
                env.write_observation(agent, o);
            }
        }
        black_box(&mut obs);
    }
    let obs_secs = start.elapsed().as_secs_f64();

    // The memory floor: copying finished observations of the same size.
    let start = Instant::now();
    for _ in 0..vec_steps {
        obs.copy_from_slice(black_box(venv.obs()));
        black_box(&mut obs);
    }
    let copy_secs = start.elapsed().as_secs_f64();

    let env_steps_per_s = total as f64 / step_secs;
    let obs_write_only_steps_per_s = total as f64 / obs_secs;
    Ok(Report {
        env: name,
        envs: args.envs,
        steps: total,
        env_steps_per_s,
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
