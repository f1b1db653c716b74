//! On-policy rollouts for flat (non-hierarchical) policies, shared by PPO and A2C: `n_steps`
//! batched steps of an [`EnvPool`], with observation normalisation, seeded sampling, and the
//! per-step values GAE needs (truncation bootstraps from the final observation's value).
//!
//! Buffers are time-major `[step][env * agent]`; `inputs` rows are the normalised observations
//! (plus the agent-id one-hot when the policy is shared by several agents).

use std::time::Instant;

use candle_core::{Device, Tensor};
use gmah_env::{Action, ParallelEnv};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::core::dense::HostActorCritic;
use crate::core::dist::sample_row;
use crate::core::gae::{gae, GaeInput};
use crate::core::nn::{write_input_row, ActorCritic};
use crate::core::normalize::RunningMeanStd;
use crate::core::rng::rng_for;
use crate::error::Result;
use crate::harness::logger::EpisodeWindow;
use crate::pool::EnvPool;

pub use crate::harness::logger::Timing;

/// `[batch, in]` host rows through both heads: `(logits [batch * n_actions], values [batch])`.
pub fn forward_host(net: &ActorCritic, rows: &[f32], batch: usize) -> Result<(Vec<f32>, Vec<f32>)> {
    let x = Tensor::from_slice(rows, (batch, net.input_dim()), &Device::Cpu)?;
    let logits = net.logits(&x)?.flatten_all()?.to_vec1::<f32>()?;
    let values = net.value(&x)?.to_vec1::<f32>()?;
    Ok((logits, values))
}

/// `[batch, in]` host rows through the critic only.
pub fn values_host(net: &ActorCritic, rows: &[f32], batch: usize) -> Result<Vec<f32>> {
    let x = Tensor::from_slice(rows, (batch, net.input_dim()), &Device::Cpu)?;
    Ok(net.value(&x)?.to_vec1::<f32>()?)
}

/// One rollout, time-major, `rows = n_steps * n_envs * n_agents` entries.
#[derive(Debug, Clone, Default)]
pub struct Rollout {
    pub input_dim: usize,
    /// `[rows, input_dim]`.
    pub inputs: Vec<f32>,
    pub actions: Vec<u32>,
    pub log_probs: Vec<f32>,
    pub values: Vec<f32>,
    pub rewards: Vec<f32>,
    pub advantages: Vec<f32>,
    pub returns: Vec<f32>,
    /// `[rows, n_actions]` added to the policy's logits before the loss (an action mask:
    /// 0 where allowed, a large negative number where not), or empty for no mask.
    pub logit_bias: Vec<f32>,
}

impl Rollout {
    /// A rollout of `rows` synthetic rows: inputs in [-2, 2] (normalised observations), uniform
    /// actions with their uniform-policy log-probs, and advantages, values and returns in [-1, 1]:
    /// the PPO update's benchmark and tests, whose timing depends only on the shapes.
    pub fn synthetic(rows: usize, input_dim: usize, n_actions: usize, seed: u64) -> Rollout {
        let mut rng = rng_for(seed, 1);
        let mut uniform = |n: usize, lo: f32, hi: f32| -> Vec<f32> {
            (0..n).map(|_| rng.gen_range(lo..hi)).collect()
        };
        let inputs = uniform(rows * input_dim, -2.0, 2.0);
        let advantages = uniform(rows, -1.0, 1.0);
        let values = uniform(rows, -1.0, 1.0);
        let returns = uniform(rows, -1.0, 1.0);
        let rewards = uniform(rows, -1.0, 1.0);
        let mut rng = rng_for(seed, 2);
        let actions = (0..rows)
            .map(|_| rng.gen_range(0..n_actions as u32))
            .collect();
        Rollout {
            input_dim,
            inputs,
            actions,
            log_probs: vec![-(n_actions as f32).ln(); rows],
            values,
            rewards,
            advantages,
            returns,
            logit_bias: Vec::new(),
        }
    }

    /// `rows` zeroed rows of `input_dim` inputs each, without an action mask.
    pub fn zeroed(rows: usize, input_dim: usize) -> Self {
        Rollout {
            input_dim,
            inputs: vec![0.0; rows * input_dim],
            actions: vec![0; rows],
            log_probs: vec![0.0; rows],
            values: vec![0.0; rows],
            rewards: vec![0.0; rows],
            advantages: vec![0.0; rows],
            returns: vec![0.0; rows],
            logit_bias: Vec::new(),
        }
    }

    /// Fills `advantages` and `returns` by GAE over the rollout's rewards and values (`n_envs`
    /// streams, time-major) with one discount `gamma`.
    pub fn compute_gae(
        &mut self,
        n_envs: usize,
        next_values: &[f32],
        terminal: &[bool],
        cut: &[bool],
        gamma: f32,
        lambda: f32,
    ) {
        let discounts = vec![gamma; self.rewards.len()];
        gae(
            &GaeInput {
                n_envs,
                rewards: &self.rewards,
                values: &self.values,
                next_values,
                terminal,
                cut,
                discounts: &discounts,
            },
            lambda,
            &mut self.advantages,
            &mut self.returns,
        );
    }

    pub fn len(&self) -> usize {
        self.actions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }
}

/// Writes the policy input rows for the pool's current observations (updating `norm` first if
/// `update_norm`), one row per (env, agent).
pub fn write_rows<E: ParallelEnv>(
    pool: &EnvPool<E>,
    obs: &[f32],
    norm: &mut Option<RunningMeanStd>,
    update_norm: bool,
    agent_ids: bool,
    rows: &mut [f32],
    scratch: &mut [f32],
) {
    let (a, d) = (pool.n_agents, pool.obs_dim);
    let n_ids = if agent_ids { a } else { 0 };
    let w = d + n_ids;
    if let (Some(n), true) = (norm.as_mut(), update_norm) {
        n.update(obs);
    }
    for (k, o) in obs.chunks_exact(d).enumerate() {
        let row = &mut rows[k * w..(k + 1) * w];
        let src = match norm {
            Some(n) => {
                n.normalize(o, scratch);
                &scratch[..d]
            }
            None => o,
        };
        let agent = agent_ids.then_some(k % a);
        write_input_row(row, src, None, 0, agent, n_ids);
    }
}

/// Collects `n_steps` steps from every env of `pool` with `net`, then computes GAE with
/// `gamma` and `lambda`. Finished episodes go into `window`.
#[allow(clippy::too_many_arguments)]
pub fn collect<E: ParallelEnv>(
    pool: &mut EnvPool<E>,
    net: &ActorCritic,
    norm: &mut Option<RunningMeanStd>,
    rng: &mut ChaCha8Rng,
    n_steps: usize,
    gamma: f32,
    lambda: f32,
    window: &mut EpisodeWindow,
    timing: &mut Timing,
) -> Result<Rollout> {
    let (n_envs, a, d) = (pool.len(), pool.n_agents, pool.obs_dim);
    let agent_ids = net.spec.n_agent_ids > 0;
    let w = net.input_dim();
    let na = net.spec.n_actions;
    let b = n_envs * a;
    let rows_total = n_steps * b;
    let mut ro = Rollout::zeroed(rows_total, w);
    let mut next_values = vec![0.0; rows_total];
    let mut terminal = vec![false; rows_total];
    let mut cut = vec![false; rows_total];
    let mut scratch = vec![0.0; d.max(na)];
    let mut actions: Vec<Action> = vec![0; b];
    let mut final_rows = vec![0.0; a * w];
    let mut host = HostActorCritic::of(net)?;
    for t in 0..n_steps {
        let rows = &mut ro.inputs[t * b * w..(t + 1) * b * w];
        let obs = pool.obs.clone();
        write_rows(pool, &obs, norm, true, agent_ids, rows, &mut scratch);
        let t0 = Instant::now();
        let (logits, values) = host.forward(rows, b);
        timing.forward += t0.elapsed().as_secs_f64();
        for k in 0..b {
            let (act, lp) = sample_row(&logits[k * na..(k + 1) * na], &mut scratch[..na], rng);
            actions[k] = act as Action;
            ro.actions[t * b + k] = act as u32;
            ro.log_probs[t * b + k] = lp;
            ro.values[t * b + k] = values[k];
        }
        let t0 = Instant::now();
        pool.step(&actions)?;
        timing.env += t0.elapsed().as_secs_f64();
        window.extend(&pool.finished);
        for e in 0..n_envs {
            let st = pool.status[e];
            for ag in 0..a {
                let i = t * b + e * a + ag;
                ro.rewards[i] = pool.rewards[e * a + ag];
                terminal[i] = st.terminated;
                cut[i] = st.done();
            }
            if st.truncated && !st.terminated {
                // Bootstrap the truncated episode from its final observation's value.
                let fo = pool.next_obs[e * a * d..(e + 1) * a * d].to_vec();
                let mut no_update = norm.clone();
                write_rows(
                    pool,
                    &fo,
                    &mut no_update,
                    false,
                    agent_ids,
                    &mut final_rows,
                    &mut scratch,
                );
                let v = host.values(&final_rows, a);
                for ag in 0..a {
                    next_values[t * b + e * a + ag] = v[ag];
                }
            }
        }
    }
    // Bootstrap values of the observations after the last step.
    let mut last_rows = vec![0.0; b * w];
    let obs = pool.obs.clone();
    let mut frozen = norm.clone();
    write_rows(
        pool,
        &obs,
        &mut frozen,
        false,
        agent_ids,
        &mut last_rows,
        &mut scratch,
    );
    let last_values = host.values(&last_rows, b).to_vec();
    for t in 0..n_steps {
        for (k, &last) in last_values.iter().enumerate() {
            let i = t * b + k;
            if cut[i] {
                continue; // terminal: unused; truncated: already set above
            }
            next_values[i] = if t + 1 < n_steps {
                ro.values[i + b]
            } else {
                last
            };
        }
    }
    ro.compute_gae(b, &next_values, &terminal, &cut, gamma, lambda);
    Ok(ro)
}
