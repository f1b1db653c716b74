//! MAPPO (Yu et al. 2022, "The Surprising Effectiveness of PPO in Cooperative Multi-Agent
//! Games"): one actor shared by all agents on `[obs_i | agent one-hot]`, a centralised critic
//! V(s) on the global state, PPO with GAE, value normalisation (running mean/std of the returns;
//! the critic predicts normalised values), Huber value loss, advantage normalisation, masked
//! unavailable actions, separate actor and critic Adam optimisers with gradient-norm clipping.
//!
//! The team reward (sum of the agents' rewards, EPyMARL's `common_reward`) is what V(s) predicts,
//! so every agent of an env step shares one advantage. [`train_with`] with
//! [`CriticInput::Local`] is IPPO (see [`crate::algos::ippo`]): the same code with a critic on
//! each agent's own observation.
//!
//! Entropy bonus 0.1 (the paper: 0.01): with 0.01 MAPPO and IPPO settle on turning in place
//! before they see a delivery; evaluation samples unless `--greedy` (argmax walks into the same
//! obstacle again and again). Measurements: `trainer/results/marl_tuning.md`.
//!
//! Deviations from the MAPPO code: MLP actor and critic (the paper's MLP variant, not rMAPPO's
//! GRU; Trash-Grid's observation is nearly complete), no value clipping, no layer-norm on inputs
//! (inputs are scaled to [-1, 1], see [`crate::algos::marl`]), ReLU (SPEC §4.5).

use std::path::Path;

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{VarBuilder, VarMap};
use gmah_env::trash_grid::TrashGridConfig;
use gmah_env::Action;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};

use crate::algos::marl::{
    mask_tensor, write_state_row, Actor, Encoding, MarlRun, MarlSummary, ObsEncoder, Opened, Parts,
    TeamEnvs, UpdateStats,
};
use crate::core::dist::log_prob_and_entropy;
use crate::core::gae::{gae, GaeInput};
use crate::core::nn::Mlp;
use crate::core::normalize::RunningMeanStd;
use crate::core::optim::{linear_lr, Adam, AdamParams};
use crate::core::rng::rng_for;
use crate::error::{Result, TrainerError};
use crate::harness::RunOpts;

/// What the critic sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CriticInput {
    /// MAPPO: V(s) on the global state (106 values), one value per env step.
    Global,
    /// IPPO: V(o_i, i) on the agent's own observation and id, one value per agent.
    Local,
}

/// Which reward each value learns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RewardMode {
    /// The sum of the agents' rewards (SPEC §2.1's global reward), shared by all agents.
    Team,
    /// Each agent's own reward (only with a local critic).
    Individual,
}

/// MAPPO hyper-parameters. Defaults: the MAPPO paper's (Yu et al. 2022, Tables of common and
/// SMAC hyper-parameters) unless noted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MappoConfig {
    /// Environment configuration (SPEC §2.1 defaults, T = 128).
    pub env: TrashGridConfig,
    /// Joint env steps to train for (the budget: 1,000,000).
    pub total_steps: u64,
    pub seed: u64,
    /// Parallel envs (MAPPO: `n_rollout_threads` 8).
    pub n_envs: usize,
    /// Steps per env per rollout (ours: one Trash-Grid horizon, 128; MAPPO SMAC: 400).
    pub n_steps: usize,
    /// Hidden layers of actor and critic (MAPPO: 64 wide; two layers).
    pub hidden: Vec<usize>,
    /// Actor and critic learning rate (MAPPO: 5e-4), linearly decayed if `anneal_lr`.
    pub lr: f64,
    /// MAPPO: off (constant lr).
    pub anneal_lr: bool,
    /// Discount (MAPPO: 0.99).
    pub gamma: f32,
    /// GAE lambda (MAPPO: 0.95).
    pub gae_lambda: f32,
    /// PPO clip (MAPPO: 0.2).
    pub clip: f32,
    /// Epochs per rollout (MAPPO SMAC hard maps: 5).
    pub epochs: usize,
    /// Minibatches per epoch (MAPPO: 1).
    pub minibatches: usize,
    /// Entropy bonus. Ours: 0.1 (the MAPPO paper's 0.01 converges on Trash-Grid within ~40k
    /// steps to "never collide, never deliver", team return -3.84, like EPyMARL's MAPPO; see the
    /// module docs for the measurements).
    pub ent_coef: f32,
    /// Value-loss weight (MAPPO: 1).
    pub vf_coef: f32,
    /// Huber delta of the value loss (MAPPO: 10).
    pub huber_delta: f32,
    /// Gradient-norm clip per network (MAPPO: 10).
    pub max_grad_norm: f64,
    /// Mask unavailable actions in sampling and in the loss (MAPPO and EPyMARL use the env's
    /// available actions whenever it provides them; Trash-Grid does, SPEC §2.1 rule 8).
    pub use_action_mask: bool,
    /// Normalise the critic's targets by running return statistics (MAPPO: on).
    pub value_norm: bool,
    /// What the critic sees (MAPPO: global; IPPO: local).
    pub critic: CriticInput,
    /// Reward each value learns (MAPPO: team).
    pub reward: RewardMode,
    /// How actor and local critic see an observation (ours: `raw`, the baselines' own input;
    /// `features`: GMAH's low-level features, issue 14's second encoding).
    pub encoding: Encoding,
    /// Checkpoint every this many updates (and at the end).
    pub save_every: u64,
}

impl Default for MappoConfig {
    fn default() -> Self {
        MappoConfig {
            env: TrashGridConfig::default(),
            total_steps: 1_000_000,
            seed: 1,
            n_envs: 8,
            n_steps: 128,
            hidden: vec![64, 64],
            lr: 5e-4,
            anneal_lr: false,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip: 0.2,
            epochs: 5,
            minibatches: 1,
            ent_coef: 0.1,
            vf_coef: 1.0,
            huber_delta: 10.0,
            max_grad_norm: 10.0,
            use_action_mask: true,
            value_norm: true,
            critic: CriticInput::Global,
            reward: RewardMode::Team,
            encoding: Encoding::Raw,
            save_every: 50,
        }
    }
}

/// The critic: an MLP under `critic.*` on the global state (MAPPO) or `[obs_i | id]` (IPPO).
#[derive(Debug, Clone)]
pub struct Critic {
    pub net: Mlp,
    pub input: CriticInput,
}

impl Critic {
    pub fn new(
        cfg: &MappoConfig,
        dims: crate::algos::marl::Dims,
        varmap: &VarMap,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Result<Self> {
        let vb = VarBuilder::from_varmap(varmap, DType::F32, &Device::Cpu);
        let width = match cfg.critic {
            CriticInput::Global => dims.state_dim,
            CriticInput::Local => {
                ObsEncoder::new(cfg.encoding, &cfg.env, dims).width() + dims.n_agents
            }
        };
        let mut sizes = vec![width];
        sizes.extend(&cfg.hidden);
        sizes.push(1);
        let net = Mlp::new(vb.pp("critic"), &sizes)?;
        net.init_orthogonal(varmap, 2f64.sqrt(), 1.0, rng)?;
        Ok(Critic {
            net,
            input: cfg.critic,
        })
    }

    /// `[rows, in] -> [rows]` (normalised) values.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(self.net.forward(x)?.squeeze(1)?)
    }

    /// Host helper: values of `rows` (row-major, `in_dim` wide).
    pub fn values(&self, rows: &[f32]) -> Result<Vec<f32>> {
        let w = self.net.in_dim();
        let x = Tensor::from_slice(rows, (rows.len() / w, w), &Device::Cpu)?;
        Ok(self.forward(&x)?.to_vec1::<f32>()?)
    }
}

/// Huber loss per element, `0.5 m^2 + delta (|e| - m)` with `m = min(|e|, delta)`.
pub fn huber(err: &Tensor, delta: f32) -> Result<Tensor> {
    let a = err.abs()?;
    let m = a.clamp(0f32, delta)?;
    Ok(((m.sqr()? * 0.5)? + ((a - &m)? * delta as f64)?)?)
}

impl MappoConfig {
    pub fn validate(&self) -> Result<()> {
        if self.n_envs == 0 || self.n_steps == 0 || self.epochs == 0 || self.minibatches == 0 {
            return Err(TrainerError::Config(
                "n_envs, n_steps, epochs and minibatches must be positive".into(),
            ));
        }
        if self.critic == CriticInput::Global && self.reward == RewardMode::Individual {
            return Err(TrainerError::Config(
                "a global critic V(s) learns the team reward: use reward = \"team\"".into(),
            ));
        }
        Ok(())
    }
}

/// Trains MAPPO into `out` (resuming it if it holds a checkpoint; see [`crate::algos::marl`]).
pub fn train(cfg: &MappoConfig, out: &Path, opts: &RunOpts) -> Result<MarlSummary> {
    train_with(cfg, "mappo", out, opts)
}

/// The PPO loop for MAPPO and IPPO (`algorithm` names the run; the critic comes from the config).
pub fn train_with(
    cfg: &MappoConfig,
    algorithm: &str,
    out: &Path,
    opts: &RunOpts,
) -> Result<MarlSummary> {
    cfg.validate()?;
    let mut run = match MarlRun::open(
        out,
        cfg,
        algorithm,
        cfg.seed,
        &cfg.env,
        cfg.total_steps,
        opts,
    )? {
        Opened::Done(summary) => return Ok(summary),
        Opened::Train(run) => *run,
    };
    let mut rng = rng_for(cfg.seed, 0);
    let mut envs = TeamEnvs::new(&cfg.env, cfg.n_envs, cfg.seed, true)?;
    let dims = envs.dims;
    let (n_envs, n_agents, na) = (cfg.n_envs, dims.n_agents, dims.n_actions);
    let actor_vm = VarMap::new();
    let critic_vm = VarMap::new();
    let encoder = ObsEncoder::new(cfg.encoding, &cfg.env, dims);
    let actor = Actor::new(dims, encoder.clone(), &cfg.hidden, &actor_vm, &mut rng)?;
    let critic = Critic::new(cfg, dims, &critic_vm, &mut rng)?;
    let params = AdamParams {
        max_grad_norm: Some(cfg.max_grad_norm),
        ..AdamParams::default()
    };
    let mut actor_opt = Adam::new(&actor_vm, params)?;
    let mut critic_opt = Adam::new(&critic_vm, params)?;
    let mut ret_norm = RunningMeanStd::new(1);
    if let Some((r, extra)) = run.restore(
        &[&actor_vm, &critic_vm],
        &[],
        &mut [&mut actor_opt, &mut critic_opt],
        &mut envs,
    )? {
        rng = r;
        ret_norm = serde_json::from_value(extra["ret_norm"].clone()).map_err(|e| {
            TrainerError::BadRun {
                path: run.dir.file(crate::harness::checkpoint::META_FILE),
                msg: format!("extra.ret_norm: {e}"),
            }
        })?;
    }

    // Value units: one per env (global critic) or one per (env, agent) (local critic).
    let per_env = match cfg.critic {
        CriticInput::Global => 1,
        CriticInput::Local => n_agents,
    };
    let units = n_envs * per_env;
    let (aw, sw) = (actor.in_dim(), dims.state_dim);
    let cw = critic.net.in_dim();
    let samples = cfg.n_steps * n_envs * n_agents;
    let steps_per_update = (cfg.n_steps * n_envs) as u64;
    let n_updates = cfg.total_steps.div_ceil(steps_per_update);

    // Rollout buffers, time-major: agent rows [t][env][agent], value units [t][unit].
    let mut b_actor = vec![0.0f32; samples * aw];
    let mut b_critic = vec![0.0f32; cfg.n_steps * units * cw];
    let mut b_avail = vec![false; samples * na];
    let mut b_act = vec![0u32; samples];
    let mut b_logp = vec![0.0f32; samples];
    let mut b_val = vec![0.0f32; cfg.n_steps * units];
    let mut b_next = vec![0.0f32; cfg.n_steps * units];
    let mut b_rew = vec![0.0f32; cfg.n_steps * units];
    let mut b_term = vec![false; cfg.n_steps * units];
    let mut b_cut = vec![false; cfg.n_steps * units];
    let mut rows = Vec::new();
    let mut crow = vec![0.0f32; units * cw];
    let mut actions = vec![0 as Action; n_envs * n_agents];
    let mut logps = vec![0.0f32; n_envs * n_agents];

    let denorm = |v: f32, n: &RunningMeanStd| -> f32 {
        if cfg.value_norm {
            v * (n.var[0] + n.eps).sqrt() as f32 + n.mean[0] as f32
        } else {
            v
        }
    };
    // Critic rows for the current (or final) views.
    let critic_rows = |state: &[f32], obs: &[f32], out: &mut [f32]| match cfg.critic {
        CriticInput::Global => {
            for e in 0..n_envs {
                write_state_row(&mut out[e * cw..(e + 1) * cw], &state[e * sw..(e + 1) * sw]);
            }
        }
        CriticInput::Local => {
            let d = dims.obs_dim;
            for r in 0..n_envs * n_agents {
                encoder.write_row(
                    &mut out[r * cw..(r + 1) * cw],
                    &obs[r * d..(r + 1) * d],
                    r % n_agents,
                );
            }
        }
    };

    // What a checkpoint holds (a macro: the borrows must end before the next rollout).
    macro_rules! parts {
        () => {
            Parts {
                nets: vec![&actor_vm, &critic_vm],
                targets: vec![],
                optims: vec![&mut actor_opt, &mut critic_opt],
                rng: &mut rng,
                envs: &mut envs,
                extra: serde_json::json!({ "ret_norm": ret_norm }),
                blob: None,
            }
        };
    }
    while run.update < n_updates && !run.stop_requested() {
        let update = run.update;
        let lr = linear_lr(cfg.lr, update, n_updates, cfg.anneal_lr);
        // ---- rollout ----
        for t in 0..cfg.n_steps {
            actor.rows(&envs.obs, &mut rows);
            actor.act(
                &rows,
                &envs.avail,
                cfg.use_action_mask,
                false,
                &mut rng,
                &mut actions,
                &mut logps,
            )?;
            let s0 = t * n_envs * n_agents;
            b_actor[s0 * aw..(s0 + n_envs * n_agents) * aw].copy_from_slice(&rows);
            b_avail[s0 * na..(s0 + n_envs * n_agents) * na].copy_from_slice(&envs.avail);
            for (i, (&a, &lp)) in actions.iter().zip(&logps).enumerate() {
                b_act[s0 + i] = a as u32;
                b_logp[s0 + i] = lp;
            }
            critic_rows(&envs.state, &envs.obs, &mut crow);
            let v = critic.values(&crow)?;
            let u0 = t * units;
            b_critic[u0 * cw..(u0 + units) * cw].copy_from_slice(&crow);
            for (u, &x) in v.iter().enumerate() {
                b_val[u0 + u] = denorm(x, &ret_norm);
                if t > 0 && !b_cut[u0 - units + u] {
                    b_next[u0 - units + u] = b_val[u0 + u];
                }
            }
            envs.step(&actions)?;
            run.global_step += n_envs as u64;
            run.window.extend(&envs.finished);
            let truncated: Vec<bool> = envs
                .status
                .iter()
                .map(|s| s.truncated && !s.terminated)
                .collect();
            let final_v = if truncated.iter().any(|&x| x) {
                critic_rows(&envs.final_state, &envs.final_obs, &mut crow);
                Some(critic.values(&crow)?)
            } else {
                None
            };
            for e in 0..n_envs {
                let st = envs.status[e];
                let team: f32 = envs.rewards[e * n_agents..(e + 1) * n_agents].iter().sum();
                for k in 0..per_env {
                    let u = u0 + e * per_env + k;
                    b_rew[u] = match cfg.reward {
                        RewardMode::Team => team,
                        RewardMode::Individual => envs.rewards[e * n_agents + k],
                    };
                    b_term[u] = st.terminated;
                    b_cut[u] = st.done();
                    b_next[u] = match &final_v {
                        Some(fv) if truncated[e] => denorm(fv[e * per_env + k], &ret_norm),
                        _ => 0.0,
                    };
                }
            }
        }
        // Bootstrap the last step from the current views.
        critic_rows(&envs.state, &envs.obs, &mut crow);
        let v = critic.values(&crow)?;
        let last = (cfg.n_steps - 1) * units;
        for (u, &x) in v.iter().enumerate() {
            if !b_cut[last + u] {
                b_next[last + u] = denorm(x, &ret_norm);
            }
        }
        let discounts = vec![cfg.gamma; b_rew.len()];
        let mut adv = vec![0.0f32; b_rew.len()];
        let mut ret = vec![0.0f32; b_rew.len()];
        gae(
            &GaeInput {
                n_envs: units,
                rewards: &b_rew,
                values: &b_val,
                next_values: &b_next,
                terminal: &b_term,
                cut: &b_cut,
                discounts: &discounts,
            },
            cfg.gae_lambda,
            &mut adv,
            &mut ret,
        );
        if cfg.value_norm {
            ret_norm.update(&ret);
        }
        let target: Vec<f32> = ret
            .iter()
            .map(|&r| {
                if cfg.value_norm {
                    ((r as f64 - ret_norm.mean[0]) / (ret_norm.var[0] + ret_norm.eps).sqrt()) as f32
                } else {
                    r
                }
            })
            .collect();
        // Advantage per agent sample (a global critic's advantage is shared by the env's agents),
        // normalised over the batch.
        let mut sample_adv: Vec<f32> = (0..samples)
            .map(|s| {
                let (t, r) = (s / (n_envs * n_agents), s % (n_envs * n_agents));
                let u = match cfg.critic {
                    CriticInput::Global => r / n_agents,
                    CriticInput::Local => r,
                };
                adv[t * units + u]
            })
            .collect();
        let mean = sample_adv.iter().sum::<f32>() / samples as f32;
        let std = (sample_adv.iter().map(|a| (a - mean).powi(2)).sum::<f32>() / samples as f32)
            .sqrt()
            + 1e-8;
        sample_adv.iter_mut().for_each(|a| *a = (*a - mean) / std);

        // ---- update ----
        let mut stats = UpdateStats {
            learning_rate: lr,
            epsilon: f64::NAN,
            ..Default::default()
        };
        let mut n_mb = 0.0;
        let mut actor_idx: Vec<usize> = (0..samples).collect();
        let mut critic_idx: Vec<usize> = (0..b_rew.len()).collect();
        let dev = Device::Cpu;
        for _ in 0..cfg.epochs {
            actor_idx.shuffle(&mut rng);
            critic_idx.shuffle(&mut rng);
            let (amb, cmb) = (
                samples.div_ceil(cfg.minibatches),
                b_rew.len().div_ceil(cfg.minibatches),
            );
            for m in 0..cfg.minibatches {
                let ai = &actor_idx[(m * amb).min(samples)..((m + 1) * amb).min(samples)];
                let ci = &critic_idx[(m * cmb).min(b_rew.len())..((m + 1) * cmb).min(b_rew.len())];
                if ai.is_empty() || ci.is_empty() {
                    continue;
                }
                let gather = |src: &[f32], w: usize, idx: &[usize]| -> Vec<f32> {
                    let mut v = Vec::with_capacity(idx.len() * w);
                    idx.iter()
                        .for_each(|&i| v.extend_from_slice(&src[i * w..(i + 1) * w]));
                    v
                };
                let x = Tensor::from_vec(gather(&b_actor, aw, ai), (ai.len(), aw), &dev)?;
                let avail: Vec<bool> = ai
                    .iter()
                    .flat_map(|&i| b_avail[i * na..(i + 1) * na].iter().copied())
                    .collect();
                let mask = mask_tensor(&avail, ai.len(), na, cfg.use_action_mask)?;
                let logits = (actor.net.forward(&x)? + mask)?;
                let acts = Tensor::from_vec(
                    ai.iter().map(|&i| b_act[i]).collect::<Vec<u32>>(),
                    ai.len(),
                    &dev,
                )?;
                let (logp, ent) = log_prob_and_entropy(&logits, &acts)?;
                let old = Tensor::from_vec(
                    ai.iter().map(|&i| b_logp[i]).collect::<Vec<f32>>(),
                    ai.len(),
                    &dev,
                )?;
                let a = Tensor::from_vec(
                    ai.iter().map(|&i| sample_adv[i]).collect::<Vec<f32>>(),
                    ai.len(),
                    &dev,
                )?;
                let log_ratio = (&logp - &old)?;
                let ratio = log_ratio.exp()?;
                let s1 = (&ratio * &a)?;
                let s2 = (ratio.clamp(1.0 - cfg.clip, 1.0 + cfg.clip)? * &a)?;
                let pg = s1.minimum(&s2)?.mean_all()?.neg()?;
                let ent_m = ent.mean_all()?;
                let actor_loss = (&pg - (&ent_m * cfg.ent_coef as f64)?)?;
                let approx_kl = (((&ratio - 1.0)? - &log_ratio)?.mean_all()?).to_scalar::<f32>()?;

                let cx = Tensor::from_vec(gather(&b_critic, cw, ci), (ci.len(), cw), &dev)?;
                let tgt = Tensor::from_vec(
                    ci.iter().map(|&i| target[i]).collect::<Vec<f32>>(),
                    ci.len(),
                    &dev,
                )?;
                let vpred = critic.forward(&cx)?;
                let vloss = huber(&(vpred - tgt)?, cfg.huber_delta)?.mean_all()?;
                let loss = (actor_loss + (&vloss * cfg.vf_coef as f64)?)?;
                let grads = loss.backward()?;
                actor_opt.step(&grads, lr)?;
                critic_opt.step(&grads, lr)?;
                stats.policy_loss += pg.to_scalar::<f32>()? as f64;
                stats.value_loss += vloss.to_scalar::<f32>()? as f64;
                stats.entropy += ent_m.to_scalar::<f32>()? as f64;
                stats.approx_kl += approx_kl as f64;
                n_mb += 1.0;
            }
        }
        if n_mb > 0.0 {
            stats.policy_loss /= n_mb;
            stats.value_loss /= n_mb;
            stats.entropy /= n_mb;
            stats.approx_kl /= n_mb;
        }
        if run.end_update(&stats, cfg.save_every)? {
            run.checkpoint(parts!(), false)?;
        }
    }
    run.finish(parts!())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn huber_matches_hand_values() {
        // delta 1: e = 0.5 -> 0.125; e = -3 -> 0.5 + 2 = 2.5.
        let e = Tensor::new(&[0.5f32, -3.0], &Device::Cpu).unwrap();
        let h = huber(&e, 1.0).unwrap().to_vec1::<f32>().unwrap();
        assert!(
            (h[0] - 0.125).abs() < 1e-6 && (h[1] - 2.5).abs() < 1e-6,
            "{h:?}"
        );
    }

    #[test]
    fn global_critic_reads_the_state_only() {
        let cfg = MappoConfig::default();
        let envs = TeamEnvs::new(&cfg.env, 1, 0, true).unwrap();
        let vm = VarMap::new();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let c = Critic::new(&cfg, envs.dims, &vm, &mut rng).unwrap();
        assert_eq!(c.net.in_dim(), envs.dims.state_dim);
        assert_eq!(vm.data().lock().unwrap()["critic.0.weight"].dims()[1], 106);
        let mut row = vec![0.0; 106];
        write_state_row(&mut row, &envs.state);
        let v0 = c.values(&row).unwrap()[0];
        row[0] += 1.0; // another cell code in the state's first cell
        let v1 = c.values(&row).unwrap()[0];
        assert!((v0 - v1).abs() > 1e-7, "{v0} vs {v1}");
    }
}
