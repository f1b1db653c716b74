//! `gmah-train bench-update`: the PPO update and the batch-1 forward alone, timed, so that they
//! can be set side by side with PyTorch (`scripts/bench-vs-pytorch`, issue 18).
//!
//! The update is the real [`ppo_update`] with [`PpoConfig::default`] (DoorKey's PPO: 16 envs x
//! 128 steps = 2048 rows, 4 epochs of 4 minibatches of 512, Adam eps 1e-5, grad-norm clip 0.5,
//! separate actor and critic ReLU MLPs of `hidden`) on a synthetic rollout of DoorKey's input
//! width: timing does not depend on the values, only on the shapes. The same update through
//! candle's autograd ([`ppo_update_autograd`], the path before the host update) is timed
//! alternately with it, on its own copy of the optimiser state. The forward is the actor's
//! logits for one input row (a robot's per-step decision shape). One thread
//! (`RAYON_NUM_THREADS=1`, which `gmah-train` sets unless told otherwise). Prints one JSON object.

use std::time::Instant;

use anyhow::{bail, Result};
use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use clap::Args;
use gmah_env::doorkey::{DoorKey, DoorKeyConfig};
use gmah_env::ParallelEnv;
use serde::Serialize;

use crate::algos::ppo::{ppo_update, ppo_update_autograd, PpoConfig};
use crate::core::nn::{ActorCritic, PolicySpec};
use crate::core::optim::Adam;
use crate::core::rng::rng_for;
use crate::rollout::Rollout;

#[derive(Debug, Args)]
pub struct BenchUpdateArgs {
    /// Timed updates (after one untimed warm-up update).
    #[arg(long, default_value_t = 10)]
    pub updates: usize,
    /// Timed batch-1 forwards (after 1000 untimed ones).
    #[arg(long, default_value_t = 20_000)]
    pub forwards: usize,
    /// Hidden layer sizes of both MLPs (default: PPO's DoorKey default).
    #[arg(long, value_delimiter = ',')]
    pub hidden: Option<Vec<usize>>,
    /// Seed of the synthetic rollout and the network.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// What `bench-update` prints. Times are medians over the timed repetitions.
#[derive(Debug, Serialize)]
pub struct UpdateReport {
    pub framework: &'static str,
    pub input_dim: usize,
    pub hidden: Vec<usize>,
    pub n_actions: usize,
    /// Rows per update (`n_envs * n_steps`).
    pub batch: usize,
    pub minibatch: usize,
    pub epochs: usize,
    pub updates: usize,
    pub forwards: usize,
    pub threads: String,
    /// One whole update (all epochs and minibatches), median, ms.
    pub update_ms: f64,
    pub update_ms_min: f64,
    /// One minibatch gradient step (forward, loss, backward, clip, Adam), from the median.
    pub minibatch_step_ms: f64,
    /// The same update through candle's autograd ([`ppo_update_autograd`], the path before the
    /// host update), median and best, ms.
    pub autograd_update_ms: f64,
    pub autograd_update_ms_min: f64,
    /// One batch-1 actor forward, median of batches of 100, µs.
    pub forward_us: f64,
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

pub fn run(args: &BenchUpdateArgs) -> Result<UpdateReport> {
    if args.updates == 0 || args.forwards == 0 {
        bail!("--updates and --forwards must be at least 1");
    }
    let cfg = PpoConfig {
        hidden: args
            .hidden
            .clone()
            .unwrap_or_else(|| PpoConfig::default().hidden),
        ..PpoConfig::default()
    };
    cfg.validate()?;
    let spec = DoorKey::new(DoorKeyConfig::default())?.spec();
    let pspec = PolicySpec {
        obs_dim: spec.observation_dim,
        n_goals: 0,
        n_agent_ids: 0,
        n_actions: spec.n_actions,
        hidden: cfg.hidden.clone(),
    };
    let varmap = VarMap::new();
    let net = ActorCritic::new(&pspec, &varmap, &mut rng_for(args.seed, 0))?;
    let mut opt = Adam::clipped(&varmap, cfg.max_grad_norm)?;
    let ro = Rollout::synthetic(cfg.batch(), net.input_dim(), spec.n_actions, args.seed);
    let mut rng = rng_for(args.seed, 3);

    // The two update paths alternate, each after an untimed warm-up, so load on this shared
    // machine falls on both alike.
    let mut autograd_opt = Adam::clipped(&varmap, cfg.max_grad_norm)?;
    ppo_update(&net, &mut opt, &ro, &cfg, cfg.lr, &mut rng)?;
    ppo_update_autograd(&net, &mut autograd_opt, &ro, &cfg, cfg.lr, &mut rng)?;
    let mut times = Vec::with_capacity(args.updates);
    let mut autograd_times = Vec::with_capacity(args.updates);
    for _ in 0..args.updates {
        let start = Instant::now();
        ppo_update(&net, &mut opt, &ro, &cfg, cfg.lr, &mut rng)?;
        times.push(start.elapsed().as_secs_f64() * 1e3);
        let start = Instant::now();
        ppo_update_autograd(&net, &mut autograd_opt, &ro, &cfg, cfg.lr, &mut rng)?;
        autograd_times.push(start.elapsed().as_secs_f64() * 1e3);
    }
    let min = |t: &[f64]| t.iter().cloned().fold(f64::INFINITY, f64::min);
    let update_ms_min = min(&times);
    let update_ms = median(&mut times);
    let autograd_update_ms_min = min(&autograd_times);
    let autograd_update_ms = median(&mut autograd_times);

    let x = Tensor::from_slice(
        &ro.inputs[..net.input_dim()],
        (1, net.input_dim()),
        &Device::Cpu,
    )?;
    for _ in 0..1000 {
        std::hint::black_box(net.logits(&x)?);
    }
    const PER_BATCH: usize = 100;
    let batches = args.forwards.div_ceil(PER_BATCH);
    let mut fwd = Vec::with_capacity(batches);
    for _ in 0..batches {
        let start = Instant::now();
        for _ in 0..PER_BATCH {
            std::hint::black_box(net.logits(&x)?);
        }
        fwd.push(start.elapsed().as_secs_f64() * 1e6 / PER_BATCH as f64);
    }
    let minibatch = cfg.batch() / cfg.n_minibatches;
    let steps = cfg.epochs * cfg.batch().div_ceil(minibatch);
    Ok(UpdateReport {
        framework: "candle",
        input_dim: net.input_dim(),
        hidden: cfg.hidden.clone(),
        n_actions: spec.n_actions,
        batch: cfg.batch(),
        minibatch,
        epochs: cfg.epochs,
        updates: args.updates,
        forwards: batches * PER_BATCH,
        threads: std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "unset".into()),
        update_ms,
        update_ms_min,
        minibatch_step_ms: update_ms / steps as f64,
        autograd_update_ms,
        autograd_update_ms_min,
        forward_us: median(&mut fwd),
    })
}
