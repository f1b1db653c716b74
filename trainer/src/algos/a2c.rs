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
use serde::{Deserialize, Serialize};

use crate::algos::ppo::{normalize_advantages, FlatPolicy, FlatState};
use crate::core::dist::log_prob_and_entropy;
use crate::core::optim::{linear_lr, Adam};
use crate::error::{Result, TrainerError};
use crate::harness::logger::{LossStats, Row};
use crate::harness::{Run, RunOpts, RunSpec, RunSummary};
use crate::rollout::{collect, Rollout};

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

/// One gradient step on the whole rollout. Its statistics have no KL or clipped fraction (NaN:
/// there is no old policy to compare with).
pub fn a2c_update(
    policy: &FlatPolicy,
    opt: &mut Adam,
    ro: &Rollout,
    cfg: &A2cConfig,
    lr: f64,
) -> Result<LossStats> {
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
    Ok(LossStats {
        policy_loss: pg.to_scalar::<f32>()? as f64,
        value_loss: v.to_scalar::<f32>()? as f64,
        entropy: ent.to_scalar::<f32>()? as f64,
        approx_kl: f64::NAN,
        clip_frac: f64::NAN,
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
    let n_updates = cfg.n_updates();
    let spec = RunSpec::new(
        "a2c",
        env_name,
        cfg.seed,
        n_updates * (cfg.n_envs * cfg.n_steps) as u64,
        opts.env_config.clone(),
    );
    let mut run = match Run::open_single(out, cfg, spec, opts, cfg.log_window)? {
        Ok(run) => run,
        Err(done) => return Ok(done),
    };
    let mut st = FlatState::single_agent(
        make_env,
        cfg.n_envs,
        &cfg.hidden,
        cfg.norm_obs,
        cfg.max_grad_norm,
        cfg.log_window,
        cfg.seed,
        "a2c",
    )?;
    run.restore(&mut st)?;
    // A2C updates are tiny: log a row every ~1k frames rather than every update.
    let log_every = (1024 / (cfg.n_envs * cfg.n_steps).max(1)).max(1) as u64;
    let mut t_block = Instant::now();
    let mut frames_block = 0u64;
    while run.update < n_updates && !run.stop_requested() {
        let lr = linear_lr(cfg.lr, run.update, n_updates, cfg.anneal_lr);
        let ro = collect(
            &mut st.pool,
            &st.policy.net,
            &mut st.policy.norm,
            &mut st.rng,
            cfg.n_steps,
            cfg.gamma,
            cfg.gae_lambda,
            &mut st.window,
            &mut run.timing,
        )?;
        let t0 = Instant::now();
        let stats = a2c_update(&st.policy, &mut st.opt, &ro, cfg, lr)?;
        run.timing.update += t0.elapsed().as_secs_f64();
        run.update += 1;
        run.global_step += ro.len() as u64;
        frames_block += ro.len() as u64;
        if run.update % log_every == 0 || run.update >= n_updates {
            let sps = frames_block as f64 / t_block.elapsed().as_secs_f64();
            let row = Row::of_update(run.global_step, &st.window, &stats, lr, sps);
            run.log(&row, st.window.min_return())?;
            t_block = Instant::now();
            frames_block = 0;
        }
        if run.due(cfg.checkpoint_every) && run.update < n_updates {
            run.checkpoint(&mut st, false)?;
        }
    }
    let finished = run.update >= n_updates;
    run.finish(&mut st, finished)?;
    Ok(run.summary(&st.window, finished))
}
