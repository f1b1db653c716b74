//! COMA (Foerster et al. 2018, "Counterfactual Multi-Agent Policy Gradients"): decentralised
//! actors (one MLP shared by the agents, on `[obs_i | agent one-hot]`), a centralised critic that
//! outputs, for agent `a`, `Q(s, u_-a, u'_a)` for every own action `u'_a` in one pass, and the
//! counterfactual advantage
//! `A_a(s, u) = Q(s, u) - sum_{u'_a} pi_a(u'_a | o_a) Q(s, (u_-a, u'_a))`,
//! which marginalises agent `a`'s action with the others' held fixed.
//!
//! Critic input (as EPyMARL's `COMACritic`): `[state / 4 | obs_a / 9 | agent one-hot | joint
//! action one-hot with agent a's own block zeroed]`. The critic learns TD(lambda) targets from a
//! target critic (hard-copied every `target_update_episodes` episodes); batches are whole
//! episodes of `n_envs` parallel envs, the critic is updated first, then the actors with the
//! advantages of the updated critic (EPyMARL's order).
//!
//! The critic steps once per time step (EPyMARL's `_train_critic`), advantages are normalised
//! and the entropy bonus is 0.1 (EPyMARL: 0.01, which stays on "never collide, never deliver");
//! evaluation samples, as the greedy team turns in place. Measurements:
//! `trainer/results/marl_tuning.md`.
//!
//! Deviations: advantage normalisation (above), MLP actors rather than EPyMARL's GRU agents (the observation is nearly complete),
//! no last-action input to the critic, truncation at T treated as terminal in the TD(lambda)
//! targets (as EPyMARL does; the step penalty makes the bias small), masked unavailable actions.
//!
//! Speed (issue 14): ~12.7-13.7k env steps/s at the defaults (40k-step runs, niced, load 4-5 on
//! the 2 cores), already above the 5,000; the 2.5k predates the host Adam and
//! the host rollout forwards. Its profile: gemm ~29%, `Adam::step` (reading and writing the
//! variables around each of the 128 critic steps) ~17%, candle's elementwise maps and copies most
//! of the rest. Left on candle's autograd; see `trainer/README.md`, "QMIX and COMA speed".

use std::path::Path;

use candle_core::{DType, Device, Module, Tensor, D};
use candle_nn::{VarBuilder, VarMap};
use gmah_env::trash_grid::TrashGridConfig;
use gmah_env::Action;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};

use crate::algos::marl::{
    episode_counters, mask_tensor, write_state_row, Actor, Dims, Encoding, MarlRun, MarlSummary,
    ObsEncoder, Opened, Parts, TeamEnvs, UpdateStats,
};
use crate::core::dist::log_prob_and_entropy;
use crate::core::gae::{gae, GaeInput};
use crate::core::nn::Mlp;
use crate::core::optim::{hard_update, named_vars, Adam, AdamParams};
use crate::core::rng::rng_for;
use crate::error::{Result, TrainerError};
use crate::harness::RunOpts;

/// COMA hyper-parameters. Defaults follow EPyMARL's `coma.yaml` / `default.yaml` where noted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ComaConfig {
    pub env: TrashGridConfig,
    /// Joint env steps (issue budget 1,000,000).
    pub total_steps: u64,
    pub seed: u64,
    /// Episodes collected in parallel per update (EPyMARL `batch_size_run` 10; ours 8).
    pub n_envs: usize,
    /// Actor hidden layers (EPyMARL agents: 64).
    pub actor_hidden: Vec<usize>,
    /// Critic hidden layers (EPyMARL `COMACritic`: 128, 128).
    pub critic_hidden: Vec<usize>,
    /// Actor learning rate (EPyMARL: 5e-4).
    pub lr: f64,
    /// Critic learning rate (EPyMARL `critic_lr` 5e-4).
    pub critic_lr: f64,
    /// Discount (0.99).
    pub gamma: f32,
    /// TD(lambda) of the critic targets (EPyMARL `td_lambda` 0.8).
    pub td_lambda: f32,
    /// Target critic hard update interval in episodes (EPyMARL `target_update_interval` 200).
    pub target_update_episodes: u64,
    /// Entropy bonus on the actors (ours 0.01; EPyMARL's COMA uses none or 0.001 by version).
    pub ent_coef: f32,
    /// Gradient-norm clip (EPyMARL `grad_norm_clip` 10).
    pub max_grad_norm: f64,
    /// Critic gradient steps per batch, each on a random share of the batch's rows (EPyMARL's
    /// `_train_critic` takes one step per time step of the episode batch: T = 128 steps).
    pub critic_steps: usize,
    /// Mask unavailable actions (EPyMARL uses the env's available actions).
    pub use_action_mask: bool,
    /// Normalise the advantages over the batch (ours, not EPyMARL's: Trash-Grid's advantages
    /// are ~0.01-0.1, and without it 5e-4 barely moves the actors in 1M steps; see the module
    /// docs).
    pub normalize_advantages: bool,
    /// Checkpoint every this many updates (and at the end).
    pub save_every: u64,
    /// How actor and critic see an agent's observation (ours: `raw`; `features`: GMAH's
    /// low-level features, issue 14's second encoding; see [`crate::algos::marl::Encoding`]).
    pub encoding: Encoding,
}

impl Default for ComaConfig {
    fn default() -> Self {
        ComaConfig {
            env: TrashGridConfig::default(),
            total_steps: 1_000_000,
            seed: 1,
            n_envs: 8,
            actor_hidden: vec![64, 64],
            critic_hidden: vec![128, 128],
            lr: 5e-4,
            critic_lr: 5e-4,
            gamma: 0.99,
            td_lambda: 0.8,
            target_update_episodes: 200,
            ent_coef: 0.1,
            max_grad_norm: 10.0,
            critic_steps: 128,
            use_action_mask: true,
            normalize_advantages: true,
            save_every: 50,
            encoding: Encoding::Raw,
        }
    }
}

impl ComaConfig {
    pub fn validate(&self) -> Result<()> {
        if self.n_envs == 0 || self.critic_steps == 0 {
            return Err(TrainerError::Config(
                "n_envs and critic_steps must be positive".into(),
            ));
        }
        Ok(())
    }
}

/// Width of the critic's input, the observation encoded by `enc`.
pub fn critic_in(d: Dims, enc: &ObsEncoder) -> usize {
    d.state_dim + enc.width() + d.n_agents + d.n_agents * d.n_actions
}

/// Writes agent `agent`'s critic row: `[state / 4 | encoded obs | one_hot(agent) | u one-hot
/// with agent's own block zeroed]` (the raw encoding is `obs / 9`). `joint` is the joint action
/// of the env step.
#[allow(clippy::too_many_arguments)]
pub fn write_critic_row(
    row: &mut [f32],
    d: Dims,
    enc: &ObsEncoder,
    raw_state: &[f32],
    raw_obs: &[f32],
    agent: usize,
    joint: &[Action],
) {
    let (s, o) = (d.state_dim, enc.width());
    write_state_row(&mut row[..s], raw_state);
    enc.write_row(&mut row[s..s + o + d.n_agents], raw_obs, agent);
    let acts = &mut row[s + o + d.n_agents..];
    acts.iter_mut().for_each(|x| *x = 0.0);
    for (j, &u) in joint.iter().enumerate() {
        if j != agent {
            acts[j * d.n_actions + u as usize] = 1.0;
        }
    }
}

/// The counterfactual advantages `[rows]`: `q[taken] - sum_u pi[u] q[u]` per row, where `q`
/// (`[rows, n_actions]`) holds `Q(s, (u_-a, u))` for each own action `u` of the row's agent, `pi`
/// (`[rows, n_actions]`) that agent's policy and `taken` (`[rows]` u32) the action it took.
pub fn counterfactual_advantages(q: &Tensor, pi: &Tensor, taken: &Tensor) -> Result<Tensor> {
    let baseline = (q * pi)?.sum(1)?;
    let q_taken = q.gather(&taken.unsqueeze(1)?, 1)?.squeeze(1)?;
    Ok((q_taken - baseline)?)
}

/// The centralised critic under `critic.*`: `[rows, critic_in] -> [rows, n_actions]`.
pub struct ComaCritic {
    pub net: Mlp,
}

impl ComaCritic {
    pub fn new(
        d: Dims,
        enc: &ObsEncoder,
        hidden: &[usize],
        varmap: &VarMap,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Result<Self> {
        let vb = VarBuilder::from_varmap(varmap, DType::F32, &Device::Cpu);
        let mut sizes = vec![critic_in(d, enc)];
        sizes.extend(hidden);
        sizes.push(d.n_actions);
        let net = Mlp::new(vb.pp("critic"), &sizes)?;
        net.init_orthogonal(varmap, 2f64.sqrt(), 1.0, rng)?;
        Ok(ComaCritic { net })
    }
}

/// Trains COMA into `out` (resuming it if it holds a checkpoint; see [`crate::algos::marl`]).
pub fn train(cfg: &ComaConfig, out: &Path, opts: &RunOpts) -> Result<MarlSummary> {
    cfg.validate()?;
    let mut run = match MarlRun::open(out, cfg, "coma", cfg.seed, &cfg.env, cfg.total_steps, opts)?
    {
        Opened::Done(summary) => return Ok(summary),
        Opened::Train(run) => *run,
    };
    let mut rng = rng_for(cfg.seed, 0);
    let mut envs = TeamEnvs::new(&cfg.env, cfg.n_envs, cfg.seed, false)?;
    let d = envs.dims;
    let (n_envs, n, na) = (cfg.n_envs, d.n_agents, d.n_actions);
    let actor_vm = VarMap::new();
    let critic_vm = VarMap::new();
    let target_vm = VarMap::new();
    let enc = ObsEncoder::new(cfg.encoding, &cfg.env, d);
    let actor = Actor::new(d, enc.clone(), &cfg.actor_hidden, &actor_vm, &mut rng)?;
    let critic = ComaCritic::new(d, &enc, &cfg.critic_hidden, &critic_vm, &mut rng)?;
    let target = ComaCritic::new(d, &enc, &cfg.critic_hidden, &target_vm, &mut rng)?;
    let (critic_vars, target_vars) = (named_vars(&critic_vm), named_vars(&target_vm));
    hard_update(&target_vars, &critic_vars)?;
    let params = AdamParams {
        max_grad_norm: Some(cfg.max_grad_norm),
        ..AdamParams::default()
    };
    let mut actor_opt = Adam::new(&actor_vm, params)?;
    let mut critic_opt = Adam::new(&critic_vm, params)?;
    let (aw, cw) = (actor.in_dim(), critic_in(d, &enc));
    let t_max = cfg.env.max_steps as usize;
    let mut episodes_done = 0u64;
    let mut last_target_update = 0u64;
    if let Some((r, extra)) = run.restore(
        &[&actor_vm, &critic_vm],
        &[&target_vm],
        &mut [&mut actor_opt, &mut critic_opt],
        &mut envs,
    )? {
        rng = r;
        (episodes_done, last_target_update) = episode_counters(&run, &extra)?;
    }
    // What a checkpoint holds (a macro: the borrows must end before the next batch).
    macro_rules! parts {
        () => {
            Parts {
                nets: vec![&actor_vm, &critic_vm],
                targets: vec![&target_vm],
                optims: vec![&mut actor_opt, &mut critic_opt],
                rng: &mut rng,
                envs: &mut envs,
                extra: serde_json::json!({
                    "episodes_done": episodes_done,
                    "last_target_update": last_target_update,
                }),
                blob: None,
            }
        };
    }
    let mut rows = Vec::new();
    let mut actions = vec![0 as Action; n_envs * n];
    let mut logps = vec![0.0f32; n_envs * n];
    let dev = Device::Cpu;

    while run.global_step < cfg.total_steps && !run.stop_requested() {
        // ---- collect one episode per env; samples are (t, env, agent) of live steps ----
        let mut s_actor: Vec<f32> = Vec::new();
        let mut s_critic: Vec<f32> = Vec::new();
        let mut s_avail: Vec<bool> = Vec::new();
        let mut s_act: Vec<u32> = Vec::new();
        // Per (env, agent) trajectory: indices of its samples in time order, rewards, terminals.
        let mut traj: Vec<Vec<usize>> = vec![Vec::new(); n_envs * n];
        let mut rew: Vec<Vec<f32>> = vec![Vec::new(); n_envs];
        let mut crow = vec![0.0f32; cw];
        for _ in 0..t_max {
            if envs.all_done() {
                break;
            }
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
            let live: Vec<bool> = (0..n_envs).map(|e| envs.running(e)).collect();
            for e in (0..n_envs).filter(|&e| live[e]) {
                let joint = &actions[e * n..(e + 1) * n];
                for a in 0..n {
                    let r = e * n + a;
                    write_critic_row(
                        &mut crow,
                        d,
                        &enc,
                        &envs.state[e * d.state_dim..(e + 1) * d.state_dim],
                        &envs.obs[r * d.obs_dim..(r + 1) * d.obs_dim],
                        a,
                        joint,
                    );
                    traj[r].push(s_act.len());
                    s_critic.extend_from_slice(&crow);
                    s_actor.extend_from_slice(&rows[r * aw..(r + 1) * aw]);
                    s_avail.extend_from_slice(&envs.avail[r * na..(r + 1) * na]);
                    s_act.push(actions[r] as u32);
                }
            }
            envs.step(&actions)?;
            for e in (0..n_envs).filter(|&e| live[e]) {
                run.global_step += 1;
                rew[e].push(envs.rewards[e * n..(e + 1) * n].iter().sum());
            }
            run.window.extend(&envs.finished);
        }
        episodes_done += n_envs as u64;
        let m = s_act.len();
        let cx = Tensor::from_vec(s_critic, (m, cw), &dev)?;
        let acts = Tensor::from_vec(s_act.clone(), m, &dev)?;

        // ---- TD(lambda) targets from the target critic: G = r + g((1-l) Q'(next) + l G') ----
        let q_t = target.net.forward(&cx)?; // [m, n_actions]
        let q_taken = q_t
            .gather(&acts.unsqueeze(1)?, 1)?
            .squeeze(1)?
            .to_vec1::<f32>()?;
        let mut targets = vec![0.0f32; m];
        for (r, idx) in traj.iter().enumerate() {
            let e = r / n;
            let len = idx.len();
            if len == 0 {
                continue;
            }
            let values: Vec<f32> = idx.iter().map(|&i| q_taken[i]).collect();
            let mut next = vec![0.0f32; len];
            next[..len - 1].copy_from_slice(&values[1..]);
            let mut terminal = vec![false; len];
            terminal[len - 1] = true;
            let (mut adv, mut ret) = (vec![0.0; len], vec![0.0; len]);
            gae(
                &GaeInput {
                    n_envs: 1,
                    rewards: &rew[e][..len],
                    values: &values,
                    next_values: &next,
                    terminal: &terminal,
                    cut: &terminal,
                    discounts: &vec![cfg.gamma; len],
                },
                cfg.td_lambda,
                &mut adv,
                &mut ret,
            );
            for (k, &i) in idx.iter().enumerate() {
                targets[i] = ret[k];
            }
        }
        let tgt = Tensor::from_vec(targets, m, &dev)?;
        let mut stats = UpdateStats {
            learning_rate: cfg.lr,
            epsilon: f64::NAN,
            ..Default::default()
        };
        // ---- critic ----
        let mut order: Vec<u32> = (0..m as u32).collect();
        order.shuffle(&mut rng);
        let mb = m.div_ceil(cfg.critic_steps);
        let mut vloss = 0.0;
        for chunk in order.chunks(mb) {
            let idx = Tensor::from_slice(chunk, chunk.len(), &dev)?;
            let q = critic
                .net
                .forward(&cx.index_select(&idx, 0)?)?
                .gather(&acts.index_select(&idx, 0)?.unsqueeze(1)?, 1)?
                .squeeze(1)?;
            let loss = (q - tgt.index_select(&idx, 0)?)?.sqr()?.mean_all()?;
            critic_opt.step(&loss.backward()?, cfg.critic_lr)?;
            vloss += loss.to_scalar::<f32>()? as f64 * chunk.len() as f64;
        }
        stats.value_loss = vloss / m as f64;
        // ---- actors with the counterfactual advantage of the updated critic ----
        let q = critic.net.forward(&cx)?.detach(); // [m, n_actions]
        let ax = Tensor::from_vec(s_actor, (m, aw), &dev)?;
        let mask = mask_tensor(&s_avail, m, na, cfg.use_action_mask)?;
        let logits = (actor.net.forward(&ax)? + mask)?;
        let pi = candle_nn::ops::softmax(&logits, D::Minus1)?.detach();
        let mut advantage = counterfactual_advantages(&q, &pi, &acts)?;
        if cfg.normalize_advantages {
            let mean = advantage.mean_all()?;
            let centred = advantage.broadcast_sub(&mean)?;
            let std = (centred.sqr()?.mean_all()?.sqrt()? + 1e-8)?;
            advantage = centred.broadcast_div(&std)?;
        }
        let (logp, ent) = log_prob_and_entropy(&logits, &acts)?;
        let pg = (advantage * &logp)?.mean_all()?.neg()?;
        let ent_m = ent.mean_all()?;
        let loss = (&pg - (&ent_m * cfg.ent_coef as f64)?)?;
        actor_opt.step(&loss.backward()?, cfg.lr)?;
        stats.policy_loss = pg.to_scalar::<f32>()? as f64;
        stats.entropy = ent_m.to_scalar::<f32>()? as f64;

        if episodes_done - last_target_update >= cfg.target_update_episodes {
            hard_update(&target_vars, &critic_vars)?;
            last_target_update = episodes_done;
        }
        envs.reset_all();
        if run.end_update(&stats, cfg.save_every)? {
            run.checkpoint(parts!(), false)?;
        }
    }
    run.finish(parts!())
}

#[cfg(test)]
mod tests {
    use super::*;

    // Hand example: Q(s, (u_-a, u')) = [1, 2, 4] over the agent's three actions, pi = [0.5,
    // 0.25, 0.25]. Baseline = 0.5 + 0.5 + 1 = 2; the advantage of action 2 is 4 - 2 = 2, of
    // action 0 is 1 - 2 = -1.
    // Third row: a deterministic policy on the taken action has zero advantage.
    #[test]
    fn counterfactual_advantage_hand_example() {
        let dev = Device::Cpu;
        let q = Tensor::new(
            &[[1.0f32, 2.0, 4.0], [1.0, 2.0, 4.0], [1.0, 2.0, 4.0]],
            &dev,
        )
        .unwrap();
        let pi = Tensor::new(
            &[[0.5f32, 0.25, 0.25], [0.5, 0.25, 0.25], [0.0, 1.0, 0.0]],
            &dev,
        )
        .unwrap();
        let taken = Tensor::new(&[2u32, 0, 1], &dev).unwrap();
        let a = counterfactual_advantages(&q, &pi, &taken)
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        for (got, want) in a.iter().zip([2.0f32, -1.0, 0.0]) {
            assert!((got - want).abs() < 1e-6, "{a:?}");
        }
    }

    #[test]
    fn critic_row_holds_the_others_actions_not_its_own() {
        let d = Dims {
            n_agents: 3,
            obs_dim: 2,
            state_dim: 1,
            n_actions: 2,
        };
        let enc = ObsEncoder::new(Encoding::Raw, &TrashGridConfig::default(), d);
        let mut row = vec![9.0; critic_in(d, &enc)];
        write_critic_row(&mut row, d, &enc, &[4.0], &[9.0, 0.0], 1, &[1, 0, 0]);
        // [s/4 | o/9 | id 1 | agent0: u=1 | agent1: zeroed | agent2: u=0]
        assert_eq!(
            row,
            vec![1.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0]
        );
    }
}
