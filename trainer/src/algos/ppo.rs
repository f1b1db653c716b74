//! PPO (Schulman et al. 2017) in the style of CleanRL's `ppo.py`, read top to bottom:
//! config, networks, rollout, loss, update, training loop.
//!
//! Single agent, discrete actions, separate actor and critic MLPs. Differences from CleanRL's
//! defaults, each deliberate: ReLU instead of tanh (candle's tanh is scalar, SPEC §4.5), running
//! observation normalisation (MiniGrid's integer codes span 0..10), truncation bootstraps from
//! the final observation's value instead of being treated as termination.
//!
//! [`ppo_update`] (the minibatch epochs over a batch of rows) is reused by GMAH's two levels.

use std::path::Path;
use std::time::Instant;

use candle_core::{Device, Tensor};
use gmah_env::ParallelEnv;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{de::DeserializeOwned, Deserialize, Serialize};

pub use crate::algos::flat::{flat_spec, load_flat_policy, FlatPolicy, FlatState};
use crate::core::dist::log_prob_and_entropy;
use crate::core::nn::ActorCritic;
use crate::core::optim::{linear_lr, Adam};
use crate::error::{Result, TrainerError};
use crate::harness::{Extra, Parts, Run, RunOpts, RunSpec, RunSummary, TrainState};
use crate::rollout::{collect, Rollout, Timing};

mod host;

// ------------------------------------------------------------------------------------------
// Config
// ------------------------------------------------------------------------------------------

/// PPO hyper-parameters. Defaults are CleanRL `ppo.py`'s (the reference measured on DoorKey in
/// the issue: 16 envs x 128 steps, 4 epochs, 4 minibatches, 2 x 64 MLP) unless noted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PpoConfig {
    /// Environment frames to train for (CleanRL `total_timesteps`; the budget: 1M).
    pub total_frames: u64,
    /// Parallel environments (CleanRL `num_envs`: 4; the DoorKey reference run used 16).
    pub n_envs: usize,
    /// Steps per env per rollout (CleanRL `num_steps`: 128).
    pub n_steps: usize,
    /// Learning rate (CleanRL: 2.5e-4).
    pub lr: f64,
    /// Decay the learning rate linearly to 0 (CleanRL `anneal_lr`: true).
    pub anneal_lr: bool,
    /// Discount (CleanRL: 0.99).
    pub gamma: f32,
    /// GAE lambda (CleanRL: 0.95).
    pub gae_lambda: f32,
    /// Minibatches per epoch (CleanRL `num_minibatches`: 4).
    pub n_minibatches: usize,
    /// Epochs per update (CleanRL `update_epochs`: 4).
    pub epochs: usize,
    /// Normalise advantages per minibatch (CleanRL `norm_adv`: true).
    pub norm_adv: bool,
    /// Surrogate clipping coefficient (CleanRL `clip_coef`: 0.2).
    pub clip_coef: f32,
    /// Clip the value loss around the old values (CleanRL `clip_vloss`: true).
    pub clip_vloss: bool,
    /// Entropy bonus (CleanRL `ent_coef`: 0.01).
    pub ent_coef: f32,
    /// Value-loss weight (CleanRL `vf_coef`: 0.5).
    pub vf_coef: f32,
    /// Global grad-norm clip (CleanRL `max_grad_norm`: 0.5).
    pub max_grad_norm: f64,
    /// Stop the epochs early when the approximate KL exceeds this (CleanRL `target_kl`: None).
    pub target_kl: Option<f32>,
    /// Hidden layer sizes (CleanRL: [64, 64]).
    pub hidden: Vec<usize>,
    /// Running observation normalisation (ours: true; CleanRL's DoorKey run used raw codes).
    pub norm_obs: bool,
    /// Checkpoint every this many updates (and at the end).
    pub checkpoint_every: u64,
    /// Episodes averaged in each log row.
    pub log_window: usize,
    /// Run seed (network init, env layouts, sampling).
    pub seed: u64,
    /// Which implementation of [`ppo_update`] runs (ours; see [`UpdatePath`]).
    pub update: UpdatePath,
}

/// The two implementations of the same PPO update.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum UpdatePath {
    /// On the host ([`host`]; issue 18): 2-3x faster than `autograd`.
    #[default]
    Host,
    /// Through candle's autograd ([`ppo_update_autograd`]): the same update to float rounding,
    /// and bit for bit the update of runs made before the host one (e.g. the committed
    /// `checkpoints/gmah_trash`, which `"update": "autograd"` in both levels' `ppo` reproduces).
    Autograd,
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            total_frames: 1_000_000,
            n_envs: 16,
            n_steps: 128,
            lr: 2.5e-4,
            anneal_lr: true,
            gamma: 0.99,
            gae_lambda: 0.95,
            n_minibatches: 4,
            epochs: 4,
            norm_adv: true,
            clip_coef: 0.2,
            clip_vloss: true,
            ent_coef: 0.01,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            target_kl: None,
            hidden: vec![64, 64],
            norm_obs: true,
            checkpoint_every: 25,
            log_window: 100,
            seed: 1,
            update: UpdatePath::Host,
        }
    }
}

impl PpoConfig {
    /// Frames per update (`n_envs * n_steps`).
    pub fn batch(&self) -> usize {
        self.n_envs * self.n_steps
    }

    /// Number of updates the budget allows (CleanRL `num_iterations`).
    pub fn n_updates(&self) -> u64 {
        (self.total_frames / self.batch().max(1) as u64).max(1)
    }

    pub fn validate(&self) -> Result<()> {
        let bad = |m: &str| Err(TrainerError::Config(format!("ppo: {m}")));
        if self.n_envs == 0 || self.n_steps == 0 {
            return bad("n_envs and n_steps must be at least 1");
        }
        if self.n_minibatches == 0 || self.n_minibatches > self.batch() {
            return bad("n_minibatches must be in 1..=n_envs*n_steps");
        }
        if self.lr.is_nan()
            || self.lr <= 0.0
            || self.clip_coef.is_nan()
            || self.clip_coef <= 0.0
            || self.epochs == 0
        {
            return bad("lr, clip_coef and epochs must be positive");
        }
        if !(0.0..=1.0).contains(&self.gamma) || !(0.0..=1.0).contains(&self.gae_lambda) {
            return bad("gamma and gae_lambda must be in [0, 1]");
        }
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return bad("hidden must list at least one non-zero layer size");
        }
        Ok(())
    }
}

// ------------------------------------------------------------------------------------------
// Loss
// ------------------------------------------------------------------------------------------

pub use crate::harness::logger::LossStats;

/// One minibatch, as tensors: `actions [mb] u32`, the rest `[mb] f32`.
pub struct MiniBatch {
    pub actions: Tensor,
    pub old_log_probs: Tensor,
    pub advantages: Tensor,
    pub returns: Tensor,
    pub old_values: Tensor,
}

/// CleanRL's PPO loss from the network outputs (`logits [mb, n_actions]`, `values [mb]`):
/// `pg - ent_coef * entropy + vf_coef * v_loss` with the clipped surrogate
/// `pg = mean(max(-A r, -A clip(r, 1-c, 1+c)))`, `r = exp(logp - old_logp)`, and
/// `v_loss = 0.5 mean(max((v - R)^2, (old_v + clip(v - old_v, -c, c) - R)^2))` (or the
/// unclipped square). Advantages are used as given (normalise before).
pub fn ppo_loss(
    logits: &Tensor,
    values: &Tensor,
    mb: &MiniBatch,
    cfg: &PpoConfig,
) -> Result<(Tensor, LossStats)> {
    let (log_p, entropy) = log_prob_and_entropy(logits, &mb.actions)?;
    let log_ratio = (log_p - &mb.old_log_probs)?;
    let ratio = log_ratio.exp()?;
    let c = cfg.clip_coef as f64;
    let pg1 = (mb.advantages.neg()? * &ratio)?;
    let pg2 = (mb.advantages.neg()? * ratio.clamp(1.0 - c, 1.0 + c)?)?;
    let pg_loss = pg1.maximum(&pg2)?.mean_all()?;
    let v_unclipped = (values - &mb.returns)?.sqr()?;
    let v_loss = if cfg.clip_vloss {
        let delta = (values - &mb.old_values)?.clamp(-c, c)?;
        let v_clipped = ((&mb.old_values + delta)? - &mb.returns)?.sqr()?;
        (v_unclipped.maximum(&v_clipped)?.mean_all()? * 0.5)?
    } else {
        (v_unclipped.mean_all()? * 0.5)?
    };
    let ent = entropy.mean_all()?;
    let loss = ((&pg_loss - (&ent * cfg.ent_coef as f64)?)? + (&v_loss * cfg.vf_coef as f64)?)?;
    // Diagnostics, CleanRL's "k3" estimator of KL(old || new) and the clipped fraction.
    let ratio_h = ratio.to_vec1::<f32>()?;
    let logr_h = log_ratio.to_vec1::<f32>()?;
    let n = ratio_h.len().max(1) as f64;
    let approx_kl = ratio_h
        .iter()
        .zip(&logr_h)
        .map(|(&r, &l)| ((r - 1.0) - l) as f64)
        .sum::<f64>()
        / n;
    let clip_frac = ratio_h
        .iter()
        .filter(|&&r| ((r - 1.0).abs() as f64) > c)
        .count() as f64
        / n;
    let stats = LossStats {
        policy_loss: pg_loss.to_scalar::<f32>()? as f64,
        value_loss: v_loss.to_scalar::<f32>()? as f64,
        entropy: ent.to_scalar::<f32>()? as f64,
        approx_kl,
        clip_frac,
    };
    Ok((loss, stats))
}

// ------------------------------------------------------------------------------------------
// Update
// ------------------------------------------------------------------------------------------

/// Normalises `adv` in place (`(a - mean) / (std + 1e-8)`, unbiased std as `torch.std`).
pub fn normalize_advantages(adv: &mut [f32]) {
    let n = adv.len();
    if n < 2 {
        return;
    }
    let mean = adv.iter().map(|&a| a as f64).sum::<f64>() / n as f64;
    let var = adv.iter().map(|&a| (a as f64 - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    let std = var.sqrt();
    adv.iter_mut()
        .for_each(|a| *a = ((*a as f64 - mean) / (std + 1e-8)) as f32);
}

/// One minibatch of a rollout's rows, gathered on the host: `inputs [m, input_dim]`,
/// `logit_bias [m, n_actions]` (empty without an action mask), the rest `[m]`, advantages
/// already normalised when the config asks for it.
#[derive(Debug, Default)]
pub struct Rows {
    pub m: usize,
    pub inputs: Vec<f32>,
    pub logit_bias: Vec<f32>,
    pub actions: Vec<u32>,
    pub old_log_probs: Vec<f32>,
    pub advantages: Vec<f32>,
    pub returns: Vec<f32>,
    pub old_values: Vec<f32>,
}

impl Rows {
    fn gather(&mut self, ro: &Rollout, chunk: &[usize], norm_adv: bool) {
        let w = ro.input_dim;
        self.m = chunk.len();
        self.inputs.clear();
        for &i in chunk {
            self.inputs
                .extend_from_slice(&ro.inputs[i * w..(i + 1) * w]);
        }
        self.logit_bias.clear();
        if !ro.logit_bias.is_empty() {
            let k = ro.logit_bias.len() / ro.len();
            for &i in chunk {
                self.logit_bias
                    .extend_from_slice(&ro.logit_bias[i * k..(i + 1) * k]);
            }
        }
        let pick = |dst: &mut Vec<f32>, v: &[f32]| {
            dst.clear();
            dst.extend(chunk.iter().map(|&i| v[i]));
        };
        self.actions.clear();
        self.actions.extend(chunk.iter().map(|&i| ro.actions[i]));
        pick(&mut self.old_log_probs, &ro.log_probs);
        pick(&mut self.advantages, &ro.advantages);
        pick(&mut self.returns, &ro.returns);
        pick(&mut self.old_values, &ro.values);
        if norm_adv {
            normalize_advantages(&mut self.advantages);
        }
    }
}

/// CleanRL's update loop: `epochs` passes of shuffled minibatches over the rollout's rows,
/// `step` taking one gradient step on each. Returns the mean loss statistics of the last epoch
/// (and stops early past `target_kl`).
fn minibatch_epochs(
    ro: &Rollout,
    cfg: &PpoConfig,
    rng: &mut ChaCha8Rng,
    mut step: impl FnMut(&Rows) -> Result<LossStats>,
) -> Result<LossStats> {
    let n = ro.len();
    let mb_size = (n / cfg.n_minibatches.max(1)).max(1);
    let mut idx: Vec<usize> = (0..n).collect();
    let mut last = LossStats::default();
    let mut rows = Rows::default();
    for _epoch in 0..cfg.epochs {
        idx.shuffle(rng);
        let mut sum = LossStats::default();
        let mut count = 0.0;
        for chunk in idx.chunks(mb_size) {
            rows.gather(ro, chunk, cfg.norm_adv);
            let stats = step(&rows)?;
            sum.policy_loss += stats.policy_loss;
            sum.value_loss += stats.value_loss;
            sum.entropy += stats.entropy;
            sum.approx_kl += stats.approx_kl;
            sum.clip_frac += stats.clip_frac;
            count += 1.0;
        }
        last = LossStats {
            policy_loss: sum.policy_loss / count,
            value_loss: sum.value_loss / count,
            entropy: sum.entropy / count,
            approx_kl: sum.approx_kl / count,
            clip_frac: sum.clip_frac / count,
        };
        if let Some(kl) = cfg.target_kl {
            if last.approx_kl > kl as f64 {
                break;
            }
        }
    }
    Ok(last)
}

/// The PPO update every PPO-trained policy here uses: [`minibatch_epochs`] with each step
/// on the host ([`host`]: gemm forward and backward, the loss gradient in closed form, Adam on
/// the parameter buffers, written back to the variables once at the end). The same update as
/// [`ppo_update_autograd`] to float rounding (tested), 3-5x faster.
pub fn ppo_update(
    net: &ActorCritic,
    opt: &mut Adam,
    ro: &Rollout,
    cfg: &PpoConfig,
    lr: f64,
    rng: &mut ChaCha8Rng,
) -> Result<LossStats> {
    if cfg.update == UpdatePath::Autograd {
        return ppo_update_autograd(net, opt, ro, cfg, lr, rng);
    }
    let mut learner = host::HostLearner::new(net, opt)?;
    let stats = minibatch_epochs(ro, cfg, rng, |rows| Ok(learner.step(opt, rows, cfg, lr)))?;
    learner.finish(opt)?;
    Ok(stats)
}

/// The same update through candle's autograd ([`ppo_loss`] and `backward`): the reference
/// [`ppo_update`] is tested against, and the "before" of `gmah-train bench-update`.
pub fn ppo_update_autograd(
    net: &ActorCritic,
    opt: &mut Adam,
    ro: &Rollout,
    cfg: &PpoConfig,
    lr: f64,
    rng: &mut ChaCha8Rng,
) -> Result<LossStats> {
    let dev = Device::Cpu;
    let w = ro.input_dim;
    minibatch_epochs(ro, cfg, rng, |rows| {
        let m = rows.m;
        let mb = MiniBatch {
            actions: Tensor::from_slice(&rows.actions, m, &dev)?,
            old_log_probs: Tensor::from_slice(&rows.old_log_probs, m, &dev)?,
            advantages: Tensor::from_slice(&rows.advantages, m, &dev)?,
            returns: Tensor::from_slice(&rows.returns, m, &dev)?,
            old_values: Tensor::from_slice(&rows.old_values, m, &dev)?,
        };
        let x = Tensor::from_slice(&rows.inputs, (m, w), &dev)?; // [mb, input_dim]
        let mut logits = net.logits(&x)?;
        if !rows.logit_bias.is_empty() {
            // The action mask the rollout was sampled under, so ratios compare like with like.
            let k = rows.logit_bias.len() / m;
            logits = (logits + Tensor::from_slice(&rows.logit_bias, (m, k), &dev)?)?;
        }
        let (loss, stats) = ppo_loss(&logits, &net.value(&x)?, &mb, cfg)?;
        opt.step(&loss.backward()?, lr)?;
        Ok(stats)
    })
}

// ------------------------------------------------------------------------------------------
// Training loop
// ------------------------------------------------------------------------------------------

/// A state [`update_loop`] trains: the flat learner ([`FlatState`]: one actor-critic with its
/// optimiser, RNG, env pool and episode window), alone (PPO) or beside a GMAH level's own state.
pub trait PpoState<E: ParallelEnv>: TrainState {
    fn learner(&mut self) -> &mut FlatState<E>;
}

impl<E: ParallelEnv> PpoState<E> for FlatState<E> {
    fn learner(&mut self) -> &mut FlatState<E> {
        self
    }
}

/// What a GMAH level keeps beside its [`FlatState`] learner, and how it goes into the
/// checkpoint's `extra`.
pub trait LevelState<E: ParallelEnv> {
    /// The level's `extra` keys (`learner`: the policy it is kept beside).
    fn extra(&self, learner: &FlatState<E>) -> serde_json::Value;
    /// Restores what [`LevelState::extra`] saved.
    fn restore_extra(&mut self, extra: &Extra) -> Result<()>;
}

/// The training state of a PPO-trained GMAH level: the learner and the level's own state.
pub struct Level<E: ParallelEnv, X> {
    pub learner: FlatState<E>,
    pub own: X,
}

impl<E: ParallelEnv, X: LevelState<E>> PpoState<E> for Level<E, X> {
    fn learner(&mut self) -> &mut FlatState<E> {
        &mut self.learner
    }
}

impl<E: ParallelEnv, X: LevelState<E>> TrainState for Level<E, X> {
    fn parts(&mut self) -> Parts<'_> {
        self.learner.single_parts()
    }

    fn extra(&self) -> serde_json::Value {
        self.own.extra(&self.learner)
    }

    fn restore_extra(&mut self, extra: &Extra) -> Result<()> {
        self.own.restore_extra(extra)
    }
}

/// Opens the run folder `out` of a PPO-trained stage named `algorithm` (`cfg` its whole config,
/// `p` its PPO settings, `window` the episodes its averages are taken over): the run to train,
/// or (`Err`) the summary of a folder that had already finished.
pub fn open_stage<C: Serialize + DeserializeOwned>(
    out: &Path,
    cfg: &C,
    algorithm: &str,
    env_name: &str,
    p: &PpoConfig,
    window: usize,
    opts: &RunOpts,
) -> Result<std::result::Result<Run, RunSummary>> {
    p.validate()?;
    let total = p.n_updates() * p.batch() as u64;
    let spec = RunSpec::new(algorithm, env_name, p.seed, total, opts.env_config.clone());
    Run::open_single(out, cfg, spec, opts, window)
}

/// The update loop of every PPO-trained single-policy stage (PPO itself and both DoorKey GMAH
/// levels): restore `st` from the folder, then per update a rollout from `collect` (which
/// returns it with the env frames it took), one PPO update (none on an empty rollout), a log
/// row and a checkpoint on schedule; then finish and summarise.
pub fn update_loop<E: ParallelEnv, S: PpoState<E>>(
    run: &mut Run,
    st: &mut S,
    p: &PpoConfig,
    mut collect: impl FnMut(&mut S, &mut Timing) -> Result<(Rollout, u64)>,
) -> Result<RunSummary> {
    let n_updates = p.n_updates();
    run.restore(st)?;
    while run.update < n_updates && !run.stop_requested() {
        let t_update = Instant::now();
        let lr = linear_lr(p.lr, run.update, n_updates, p.anneal_lr);
        let (ro, frames) = collect(st, &mut run.timing)?;
        let t0 = Instant::now();
        let l = st.learner();
        let stats = if ro.is_empty() {
            LossStats::default()
        } else {
            ppo_update(&l.policy.net, &mut l.opt, &ro, p, lr, &mut l.rng)?
        };
        run.timing.update += t0.elapsed().as_secs_f64();
        run.end_update(frames, t_update, &l.window, &stats, lr, true)?;
        if run.due(p.checkpoint_every) && run.update < n_updates {
            run.checkpoint(st, false)?;
        }
    }
    let finished = run.update >= n_updates;
    run.finish(st, finished)?;
    Ok(run.summary(&st.learner().window, finished))
}

/// Trains PPO on envs from `make_env` into the run folder `out` (resuming it if it holds a
/// checkpoint). `env_name` goes into `meta.json`.
pub fn train<E: ParallelEnv>(
    cfg: &PpoConfig,
    env_name: &str,
    make_env: &dyn Fn() -> Result<E>,
    out: &Path,
    opts: &RunOpts,
) -> Result<RunSummary> {
    let mut run = match open_stage(out, cfg, "ppo", env_name, cfg, cfg.log_window, opts)? {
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
        "ppo",
    )?;
    update_loop(&mut run, &mut st, cfg, |st, timing| {
        let ro = collect(
            &mut st.pool,
            &st.policy.net,
            &mut st.policy.norm,
            &mut st.rng,
            cfg.n_steps,
            cfg.gamma,
            cfg.gae_lambda,
            &mut st.window,
            timing,
        )?;
        let frames = ro.len() as u64;
        Ok((ro, frames))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    // Two samples, two actions, clip 0.2, ent 0.01, vf 0.5, no advantage normalisation:
    // row 0: logits [0, 0], a = 0: logp = ln 0.5, old = ln 0.25 -> ratio 2, A = 1:
    //        max(-2, -1.2) = -1.2
    // row 1: logits [ln 3, 0], a = 1: logp = ln 0.25, old = ln 0.5 -> ratio 0.5, A = -1:
    //        max(0.5, 0.8) = 0.8                               => pg = (-1.2 + 0.8)/2 = -0.2
    // v = [0.5, 2], R = [1, 1], old v = [0.4, 1]: row 0 max(0.25, (0.5-1)^2 = 0.25) = 0.25;
    //        row 1 max(1, (1.2-1)^2 = 0.04) = 1               => v_loss = 0.5 * 0.625 = 0.3125
    // entropy: ln 2 = 0.693147 and -(0.75 ln 0.75 + 0.25 ln 0.25) = 0.562335 => mean 0.627741
    // loss = -0.2 - 0.01 * 0.627741 + 0.5 * 0.3125 = -0.05002741
    // approx_kl = mean((2-1) - ln 2, (0.5-1) - ln 0.5) = mean(0.306853, 0.193147) = 0.25
    #[test]
    fn loss_matches_hand_computation() {
        let dev = Device::Cpu;
        let logits = Tensor::new(&[[0.0f32, 0.0], [3f32.ln(), 0.0]], &dev).unwrap();
        let values = Tensor::new(&[0.5f32, 2.0], &dev).unwrap();
        let mb = MiniBatch {
            actions: Tensor::new(&[0u32, 1], &dev).unwrap(),
            old_log_probs: Tensor::new(&[0.25f32.ln(), 0.5f32.ln()], &dev).unwrap(),
            advantages: Tensor::new(&[1.0f32, -1.0], &dev).unwrap(),
            returns: Tensor::new(&[1.0f32, 1.0], &dev).unwrap(),
            old_values: Tensor::new(&[0.4f32, 1.0], &dev).unwrap(),
        };
        let (loss, s) = ppo_loss(&logits, &values, &mb, &PpoConfig::default()).unwrap();
        let loss = loss.to_scalar::<f32>().unwrap() as f64;
        assert!((loss + 0.050_027_41).abs() < 1e-5, "{loss}");
        assert!((s.policy_loss + 0.2).abs() < 1e-6);
        assert!((s.value_loss - 0.3125).abs() < 1e-6);
        assert!((s.entropy - 0.627_741).abs() < 1e-5);
        assert!((s.approx_kl - 0.25).abs() < 1e-5);
        assert_eq!(s.clip_frac, 1.0);
    }

    /// The host update against candle's autograd on the same rows, minibatch order and starting
    /// point: with and without the action mask, value clipping and advantage normalisation, the
    /// parameters after two epochs of four minibatches agree to float rounding, and so do the
    /// loss statistics.
    #[test]
    fn host_update_matches_autograd() {
        use crate::core::nn::PolicySpec;
        use crate::core::rng::rng_for;
        use candle_nn::VarMap;
        use rand::SeedableRng;
        let spec = PolicySpec {
            obs_dim: 9,
            n_goals: 2,
            n_agent_ids: 1,
            n_actions: 5,
            hidden: vec![16, 8],
        };
        for (mask, clip_vloss, norm_adv) in [
            (false, true, true),
            (true, false, false),
            (true, true, true),
        ] {
            let cfg = PpoConfig {
                epochs: 2,
                n_minibatches: 4,
                clip_vloss,
                norm_adv,
                ..PpoConfig::default()
            };
            let mut ro = Rollout::synthetic(96, 12, 5, 7);
            if mask {
                // Action 4 masked in every row, action 0 in every third (never the taken one).
                ro.logit_bias = (0..96 * 5)
                    .map(|i| {
                        let (row, a) = (i / 5, i % 5);
                        let masked = a == 4 || (a == 0 && row % 3 == 0);
                        if masked {
                            crate::envs::trash::MASKED_LOGIT
                        } else {
                            0.0
                        }
                    })
                    .collect();
                for (row, a) in ro.actions.iter_mut().enumerate() {
                    if *a == 4 || (*a == 0 && row % 3 == 0) {
                        *a = 2;
                    }
                }
            }
            let run = |host: bool| {
                let varmap = VarMap::new();
                let net = ActorCritic::new(&spec, &varmap, &mut rng_for(3, 0)).unwrap();
                let mut opt = Adam::clipped(&varmap, cfg.max_grad_norm).unwrap();
                let mut rng = ChaCha8Rng::seed_from_u64(11);
                // A larger rate than training's so the parameters move well past rounding.
                let stats = if host {
                    ppo_update(&net, &mut opt, &ro, &cfg, 1e-2, &mut rng).unwrap()
                } else {
                    ppo_update_autograd(&net, &mut opt, &ro, &cfg, 1e-2, &mut rng).unwrap()
                };
                (opt.read_params().unwrap(), opt.param_names(), stats)
            };
            let (hp, names, hs) = run(true);
            let (ap, _, as_) = run(false);
            // `update: autograd` selects the autograd path itself, bit for bit.
            let via_config = {
                let varmap = VarMap::new();
                let net = ActorCritic::new(&spec, &varmap, &mut rng_for(3, 0)).unwrap();
                let mut opt = Adam::clipped(&varmap, cfg.max_grad_norm).unwrap();
                let c = PpoConfig {
                    update: UpdatePath::Autograd,
                    ..cfg.clone()
                };
                ppo_update(
                    &net,
                    &mut opt,
                    &ro,
                    &c,
                    1e-2,
                    &mut ChaCha8Rng::seed_from_u64(11),
                )
                .unwrap();
                opt.read_params().unwrap()
            };
            assert_eq!(via_config, ap);
            let start = {
                let varmap = VarMap::new();
                ActorCritic::new(&spec, &varmap, &mut rng_for(3, 0)).unwrap();
                Adam::clipped(&varmap, 0.5).unwrap().read_params().unwrap()
            };
            let mut moved = 0.0f32;
            for ((h, a), (s0, name)) in hp.iter().zip(&ap).zip(start.iter().zip(&names)) {
                for ((x, y), z) in h.iter().zip(a).zip(s0) {
                    assert!(
                        (x - y).abs() < 2e-5,
                        "{name} ({mask}, {clip_vloss}): {x} vs {y}"
                    );
                    moved = moved.max((x - z).abs());
                }
            }
            assert!(
                moved > 1e-2,
                "the update must move the parameters ({moved})"
            );
            for (h, a) in [
                (hs.policy_loss, as_.policy_loss),
                (hs.value_loss, as_.value_loss),
                (hs.entropy, as_.entropy),
                (hs.approx_kl, as_.approx_kl),
                (hs.clip_frac, as_.clip_frac),
            ] {
                assert!(
                    (h - a).abs() < 1e-4 * (1.0 + a.abs()),
                    "stats: {hs:?} vs {as_:?}"
                );
            }
        }
    }

    #[test]
    fn advantage_normalisation_uses_unbiased_std() {
        // [1, 2, 3]: mean 2, unbiased std 1 -> [-1, 0, 1].
        let mut a = [1.0, 2.0, 3.0];
        normalize_advantages(&mut a);
        assert!((a[0] + 1.0).abs() < 1e-6 && a[1].abs() < 1e-6 && (a[2] - 1.0).abs() < 1e-6);
    }
}
