//! A2C (Mnih et al. 2016, synchronous), in the style of Stable-Baselines3's `A2C` defaults, read
//! top to bottom: config, loss, training loop. Networks and rollouts are PPO's.
//!
//! One gradient step per rollout on `policy_loss - ent_coef * entropy + vf_coef * value_loss`
//! with `policy_loss = -mean(A * log pi(a|s))` and `value_loss = mean((R - V)^2)`.
//! Deviation: Adam instead of RMSprop (candle has no RMSprop, SPEC §4.5); see `lr`.

use std::path::Path;
use std::time::Instant;

use candle_core::{Device, Tensor};
use gmah_env::ParallelEnv;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::algos::ppo::{build_policy, normalize_advantages, FlatPolicy};
use crate::checkpoint::{load_into_varmap, varmap_tensors, Meta, MODEL_FILE, OPTIM_FILE};
use crate::core::dist::log_prob_and_entropy;
use crate::core::normalize::RunningMeanStd;
use crate::core::optim::{linear_lr, Adam, AdamParams};
use crate::core::rng::{derive, rng_for, RngState};
use crate::error::{Result, TrainerError};
use crate::harness::{open_run, RunOpts, RunSummary};
use crate::logger::{EpisodeWindow, Row};
use crate::pool::EnvPool;
use crate::rollout::{collect, Rollout, Timing};

/// A2C hyper-parameters. Defaults follow SB3's A2C (`n_steps` 5, `gae_lambda` 1, `ent_coef`
/// 0.0 -> ours 0.01 as the paper uses the same hyper-parameters for all methods, `vf_coef` 0.5,
/// `max_grad_norm` 0.5, lr 7e-4) except where noted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct A2cConfig {
    /// Environment frames to train for (the budget: 1M).
    pub total_frames: u64,
    /// Parallel environments (ours: 16, as PPO).
    pub n_envs: usize,
    /// Steps per env per update (SB3: 5; ours 8 so one update sees 128 frames).
    pub n_steps: usize,
    /// Learning rate (SB3: 7e-4 with RMSprop; the same value with Adam here).
    pub lr: f64,
    /// Linear decay to 0 (SB3: constant; ours: decayed like PPO).
    pub anneal_lr: bool,
    /// Discount (SB3: 0.99).
    pub gamma: f32,
    /// GAE lambda (SB3: 1.0, i.e. n-step returns).
    pub gae_lambda: f32,
    /// Entropy bonus (SB3: 0.0; ours 0.01, PPO's value, as the paper uses one set for all).
    pub ent_coef: f32,
    /// Value-loss weight (SB3: 0.5).
    pub vf_coef: f32,
    /// Global grad-norm clip (SB3: 0.5).
    pub max_grad_norm: f64,
    /// Normalise advantages per batch (SB3: false).
    pub norm_adv: bool,
    /// Hidden layer sizes (PPO's 2 x 64, the paper's "same network").
    pub hidden: Vec<usize>,
    /// Running observation normalisation (ours, as PPO).
    pub norm_obs: bool,
    /// Checkpoint every this many updates (and at the end).
    pub checkpoint_every: u64,
    /// Episodes averaged in each log row.
    pub log_window: usize,
    /// Run seed (network init, env layouts, sampling).
    pub seed: u64,
}

impl Default for A2cConfig {
    fn default() -> Self {
        A2cConfig {
            total_frames: 1_000_000,
            n_envs: 16,
            n_steps: 8,
            lr: 7e-4,
            anneal_lr: true,
            gamma: 0.99,
            gae_lambda: 1.0,
            ent_coef: 0.01,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            norm_adv: false,
            hidden: vec![64, 64],
            norm_obs: true,
            checkpoint_every: 400,
            log_window: 100,
            seed: 1,
        }
    }
}

impl A2cConfig {
    pub fn n_updates(&self) -> u64 {
        (self.total_frames / (self.n_envs * self.n_steps).max(1) as u64).max(1)
    }

    pub fn validate(&self) -> Result<()> {
        if self.n_envs == 0
            || self.n_steps == 0
            || self.lr.is_nan()
            || self.lr <= 0.0
            || self.hidden.is_empty()
        {
            return Err(TrainerError::Config(
                "a2c: n_envs, n_steps, lr and hidden must be positive / non-empty".into(),
            ));
        }
        Ok(())
    }
}

/// Statistics of one A2C step.
#[derive(Debug, Clone, Copy, Default)]
pub struct A2cStats {
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
}

/// One gradient step on the whole rollout.
pub fn a2c_update(
    policy: &FlatPolicy,
    opt: &mut Adam,
    ro: &Rollout,
    cfg: &A2cConfig,
    lr: f64,
) -> Result<A2cStats> {
    let dev = Device::Cpu;
    let n = ro.len();
    let x = Tensor::from_slice(&ro.inputs, (n, ro.input_dim), &dev)?; // [n, input_dim]
    let mut adv = ro.advantages.clone();
    if cfg.norm_adv {
        normalize_advantages(&mut adv);
    }
    let adv = Tensor::from_vec(adv, n, &dev)?;
    let returns = Tensor::from_slice(&ro.returns, n, &dev)?;
    let actions = Tensor::from_slice(&ro.actions, n, &dev)?;
    let (log_p, entropy) = log_prob_and_entropy(&policy.net.logits(&x)?, &actions)?;
    let pg = (log_p * adv)?.mean_all()?.neg()?;
    let v = ((policy.net.value(&x)? - returns)?.sqr()?).mean_all()?;
    let ent = entropy.mean_all()?;
    let loss = ((&pg - (&ent * cfg.ent_coef as f64)?)? + (&v * cfg.vf_coef as f64)?)?;
    opt.step(&loss.backward()?, lr)?;
    Ok(A2cStats {
        policy_loss: pg.to_scalar::<f32>()? as f64,
        value_loss: v.to_scalar::<f32>()? as f64,
        entropy: ent.to_scalar::<f32>()? as f64,
    })
}

/// Trains A2C into the run folder `out` (resuming it if it holds a checkpoint).
pub fn train<E: ParallelEnv>(
    cfg: &A2cConfig,
    env_name: &str,
    make_env: &dyn Fn() -> Result<E>,
    out: &Path,
    opts: &RunOpts,
) -> Result<RunSummary> {
    cfg.validate()?;
    let label = if opts.label.is_empty() {
        "a2c"
    } else {
        &opts.label
    };
    let (run, meta, mut log, progress) =
        open_run(out, cfg, "a2c", opts.quiet, cfg.total_frames, label)?;
    let envs = (0..cfg.n_envs)
        .map(|_| make_env())
        .collect::<Result<Vec<E>>>()?;
    let spec = envs[0].spec();
    if spec.n_agents != 1 {
        return Err(TrainerError::Config("a2c here is single-agent".into()));
    }
    let mut pool = EnvPool::new(envs, derive(cfg.seed, &[1]))?;
    let mut policy = build_policy(spec.observation_dim, spec.n_actions, &cfg.hidden, cfg.seed)?;
    policy.norm = cfg
        .norm_obs
        .then(|| RunningMeanStd::new(spec.observation_dim));
    let mut opt = Adam::new(
        &policy.varmap,
        AdamParams {
            max_grad_norm: Some(cfg.max_grad_norm),
            ..Default::default()
        },
    )?;
    let mut rng = rng_for(cfg.seed, 2);
    let mut window = EpisodeWindow::new(cfg.log_window);
    let (mut global_step, mut update, mut wall_before) = (0u64, 0u64, 0.0f64);
    let mut timing = Timing::default();
    if let Some(meta) = &meta {
        let model = run.load_checked(MODEL_FILE, meta)?;
        load_into_varmap(&policy.varmap, &model, &run.file(MODEL_FILE), false)?;
        opt.load_state(&run.load_checked(OPTIM_FILE, meta)?, &run.file(OPTIM_FILE))?;
        opt.step_t = meta.optimizer_step;
        policy.norm = meta.obs_norm.clone();
        rng = meta.resume_rng(&run)?;
        if let Some(ps) = &meta.pool {
            pool.restore(ps)?;
        }
        window.extend(&meta.recent);
        global_step = meta.global_step;
        update = meta.update;
        wall_before = meta.wall_time_s;
        if let Ok(t) = serde_json::from_value::<Timing>(meta.extra["timing"].clone()) {
            timing = t;
        }
    }
    let n_updates = cfg.n_updates();
    let start = Instant::now();
    let save = |update: u64,
                global_step: u64,
                finished: bool,
                rng: &ChaCha8Rng,
                opt: &Adam,
                policy: &FlatPolicy,
                pool: &EnvPool<E>,
                window: &EpisodeWindow,
                timing: &Timing|
     -> Result<()> {
        let meta = Meta {
            algorithm: "a2c".into(),
            env: env_name.into(),
            global_step,
            update,
            seed: cfg.seed,
            obs_norm: policy.norm.clone(),
            optimizer_step: opt.step_t,
            rng: RngState::of(rng),
            pool: Some(pool.state()),
            wall_time_s: wall_before + start.elapsed().as_secs_f64(),
            finished,
            recent: window.episodes(),
            extra: serde_json::json!({ "timing": timing, "obs_dim": policy.net.spec.obs_dim,
                                        "n_actions": policy.net.spec.n_actions,
                                        "hidden": cfg.hidden,
                                        "env_config": opts.env_config }),
        };
        run.save(
            &varmap_tensors(&[&policy.varmap]),
            Some(&opt.state_tensors()?),
            &meta,
        )
    };
    let log_every = (1024 / (cfg.n_envs * cfg.n_steps).max(1)).max(1) as u64;
    let mut t_block = Instant::now();
    let mut frames_block = 0u64;
    while update < n_updates {
        if opts.stop_after_updates.is_some_and(|s| update >= s) {
            break;
        }
        let lr = linear_lr(cfg.lr, update, n_updates, cfg.anneal_lr);
        let ro = collect(
            &mut pool,
            &policy.net,
            &mut policy.norm,
            &mut rng,
            cfg.n_steps,
            cfg.gamma,
            cfg.gae_lambda,
            &mut window,
            &mut timing,
        )?;
        let t0 = Instant::now();
        let stats = a2c_update(&policy, &mut opt, &ro, cfg, lr)?;
        timing.update += t0.elapsed().as_secs_f64();
        update += 1;
        global_step += ro.len() as u64;
        frames_block += ro.len() as u64;
        let done = update >= n_updates;
        // A2C updates are tiny: log a row every ~1k frames rather than every update.
        if update % log_every == 0 || done {
            let (ret, len, succ) = window.stats();
            let row = Row {
                global_step,
                episodic_return: ret,
                episodic_length: len,
                success_rate: succ,
                value_loss: stats.value_loss,
                policy_loss: stats.policy_loss,
                entropy: stats.entropy,
                approx_kl: f64::NAN,
                learning_rate: lr,
                steps_per_s: frames_block as f64 / t_block.elapsed().as_secs_f64(),
            };
            log.write_with_min(&row, window.min_return())?;
            progress.update(&row);
            t_block = Instant::now();
            frames_block = 0;
        }
        if update % cfg.checkpoint_every.max(1) == 0 || done {
            save(
                update,
                global_step,
                done,
                &rng,
                &opt,
                &policy,
                &pool,
                &window,
                &timing,
            )?;
        }
    }
    if opts.stop_after_updates.is_some() && update < n_updates {
        save(
            update,
            global_step,
            false,
            &rng,
            &opt,
            &policy,
            &pool,
            &window,
            &timing,
        )?;
    }
    progress.finish();
    let wall = wall_before + start.elapsed().as_secs_f64();
    let (ret, _, succ) = window.stats();
    Ok(RunSummary {
        global_step,
        updates: update,
        final_return: ret,
        final_success_rate: succ,
        wall_time_s: wall,
        frames_per_s: global_step as f64 / wall.max(1e-9),
        timing,
        finished: update >= n_updates,
    })
}
