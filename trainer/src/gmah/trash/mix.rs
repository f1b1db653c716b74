//! Stage 3, the goal mixing network's fine-tuning on Trash-Grid (SPEC §3.4; paper "Fine-Tuning
//! of Goal Mixing Network"), read top to bottom: the TD loss, config, replay, training. The
//! network itself, [`GoalMixer`], is GMAH's shared [`crate::gmah::mixer`].
//!
//! Goal values: the high level's actor outputs are read as `Q_i(o_i, g)` (the paper replaces
//! QMIX's per-agent DRQN by the high-level network), in the form `Q_i(o_i, g) = log pi_h(g |
//! o_i)`, the log-softmax of the actor's logits (ours). Raw PPO logits carry an arbitrary
//! per-observation offset, and a TD update moves only the chosen subgoal's logit, so stale
//! logits of rarely chosen subgoals soon win the argmax: measured here, fine-tuning on raw
//! logits dropped the greedy team from 4.58 to -6.39 team return. The log-softmax couples the
//! subgoals (raising one lowers the others), keeps the greedy choice and the sampling
//! distribution of the PPO policy at the start, and leaves the scale to the mixer. Fine-tuning collects joint per-step
//! transitions `<o_t, g_t, s_t, sum_i r_i, o_{t+1}, s_{t+1}>` with the team acting
//! epsilon-greedily on `Q_i` at its decision points (the scheduler unchanged), stores them in a
//! replay buffer, and minimises `(sum_i r_i + gamma * max_g' Q_tot^target(o', g' | s') -
//! Q_tot(o, g | s))^2` (no bootstrap after termination; truncation bootstraps) over the mixer and
//! the high-level actor; target copies of both are refreshed every `target_interval` updates.
//! Because the mixer is monotonic, `max_g'` of `Q_tot` is every agent's own `max_g' Q_i`.
//! The first `mixer_only_updates` updates train the mixer alone (the high level frozen) so it
//! learns the scale of the PPO outputs before they are moved (ours).
//!
//! Run folder `mix/`: `model.safetensors` holds `mixer.*` and the fine-tuned high level under
//! `high/` (`high/actor.0.weight`, ...); `meta.json` records greedy evaluations of the team
//! before and after fine-tuning (`extra.eval_before`, `extra.eval_after`). A resumed run restores
//! weights, targets, optimisers and counters; the replay buffer is refilled from new episodes.

use std::path::Path;
use std::time::Instant;

use candle_core::{Tensor, D};
use candle_nn::VarMap;
use gmah_env::trash_grid::TrashGridConfig;
use gmah_env::ParallelEnv;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::core::optim::{hard_update, named_vars, Adam, AdamParams};
use crate::core::rng::{derive, rng_for};
use crate::envs::trash::eval::TrashReport;
use crate::envs::trash::{make_env, ENV_NAME};
use crate::error::{Result, TrainerError};
pub use crate::gmah::mixer::{GoalMixer, MixerSpec, STATE_SCALE};
use crate::gmah::trash::nets::AgentNets;
use crate::gmah::trash::team::{DecisionMode, Team};
use crate::gmah::trash::{HIGH_DIR, LOW_DIR};
use crate::harness::checkpoint::{Meta, RunDir, MODEL_FILE};
use crate::harness::logger::{EpisodeWindow, Row};
use crate::harness::{
    Extra, Net, Opened, Optim, Parts, Run, RunOpts, RunSpec, RunSummary, TrainState,
};
use crate::pool::Episode;
use crate::rollout::Timing;

mod replay;
use replay::*;

/// Algorithm name in `meta.json`.
pub const ALGORITHM: &str = "gmah-trash-mix";
// ------------------------------------------------------------------------------------------
// TD loss
// ------------------------------------------------------------------------------------------

/// A batch of joint transitions as tensors.
pub struct TdBatch {
    /// High-level input rows `[B * N, w]` on `o_t`, agent-major within a transition.
    pub rows: Tensor,
    pub next_rows: Tensor,
    /// Chosen subgoals `[B * N]` u32.
    pub goals: Tensor,
    pub states: Tensor,
    pub next_states: Tensor,
    /// Team rewards `[B]`.
    pub rewards: Tensor,
    /// 1 where the episode terminated at this step, else 0 `[B]`.
    pub terminal: Tensor,
    /// Agent of each row (for one network per agent).
    pub agents: Vec<usize>,
    /// For [`MixTarget::Persist`]: `[B * N]`, 1 where the agent keeps its subgoal at the next
    /// step (its segment did not close), else 0. `None`: SPEC's target (max for every agent).
    pub continuing: Option<Tensor>,
    /// `[B * N, 4]` feasibility-mask bias on `o'` ([`crate::envs::trash::mask_bias`]), so the max
    /// runs over the subgoals the agent could choose there. `None`: no mask.
    pub next_bias: Option<Tensor>,
}

/// `Q_i(o_i, .) = log pi_h(. | o_i)` `[rows, 4]`: the log-softmax of the high level's actor
/// outputs (see the module docs for why not the raw logits).
pub fn goal_values(high: &AgentNets, rows: &Tensor, agents: &[usize]) -> Result<Tensor> {
    Ok(candle_nn::ops::log_softmax(
        &actor_outputs(high, rows, agents)?,
        D::Minus1,
    )?)
}

fn actor_outputs(high: &AgentNets, rows: &Tensor, agents: &[usize]) -> Result<Tensor> {
    if high.spec.shared {
        return high.nets[0].logits(rows);
    }
    // One network per agent: rows are agent-major per transition, so gather by agent.
    let n = rows.dim(0)?;
    let mut parts: Vec<Tensor> = Vec::with_capacity(n);
    for (i, &a) in agents.iter().enumerate() {
        parts.push(high.nets[a].logits(&rows.narrow(0, i, 1)?)?);
    }
    Ok(Tensor::cat(&parts, 0)?)
}

/// The TD target `r + gamma * (1 - terminal) * Q_tot^target(max_g' Q_i^target(o', g'), s')`,
/// `[B]`, with no gradient (SPEC §3.4). With `b.continuing` ([`MixTarget::Persist`]), an agent
/// that keeps its subgoal contributes `Q_i^target(o', g_i)` instead of the max.
pub fn td_target(
    target_high: &AgentNets,
    target_mixer: &GoalMixer,
    b: &TdBatch,
    gamma: f64,
) -> Result<Tensor> {
    let n_agents = target_mixer.spec.n_agents;
    let q_all = goal_values(target_high, &b.next_rows, &b.agents)?; // [B*N, 4]
    let q_max = match &b.next_bias {
        Some(bias) => (&q_all + bias)?.max(D::Minus1)?,
        None => q_all.max(D::Minus1)?,
    }; // [B*N]
    let q_next = match &b.continuing {
        None => q_max,
        Some(c) => {
            let q_cur = q_all.gather(&b.goals.unsqueeze(1)?, 1)?.squeeze(1)?;
            (&q_max + (c * (q_cur - &q_max)?)?)?
        }
    };
    let bsz = b.rewards.dim(0)?;
    let q_next = q_next.reshape((bsz, n_agents))?;
    let tot_next = target_mixer.forward(&q_next, &b.next_states)?; // [B]
    let not_done = (1.0 - &b.terminal)?;
    Ok((&b.rewards + ((tot_next * not_done)? * gamma)?)?.detach())
}

/// `Q_tot(o, g | s)` `[B]` of the chosen subgoals.
pub fn q_tot_chosen(high: &AgentNets, mixer: &GoalMixer, b: &TdBatch) -> Result<Tensor> {
    let n_agents = mixer.spec.n_agents;
    let q = goal_values(high, &b.rows, &b.agents)?; // [B*N, 4]
    let chosen = q.gather(&b.goals.unsqueeze(1)?, 1)?.squeeze(1)?; // [B*N]
    let bsz = b.rewards.dim(0)?;
    mixer.forward(&chosen.reshape((bsz, n_agents))?, &b.states)
}

// ------------------------------------------------------------------------------------------
// Config and replay
// ------------------------------------------------------------------------------------------

/// Which next-step value the TD target uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MixTarget {
    /// `max_g' Q_tot^target(o', g' | s')` (SPEC §3.4, the paper's Eq. for `l(theta)`).
    Max,
    /// The kept subgoal's value for agents whose subgoal continues, the max for the others.
    Persist,
}

/// Fine-tuning hyper-parameters (QMIX's defaults from PyMARL where they apply).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MixConfig {
    /// Joint env steps to collect (the paper fine-tunes for 100k steps).
    pub total_frames: u64,
    /// Episodes per collection round.
    pub n_envs: usize,
    /// Exploration at decision points (ours; PyMARL anneals 1 -> 0.05, we start from a
    /// trained policy).
    pub epsilon: f32,
    /// Replay capacity in joint transitions.
    pub buffer_size: usize,
    /// Transitions per TD minibatch (PyMARL: 32 episodes; we sample steps).
    pub batch_size: usize,
    /// Gradient updates per collected joint step.
    pub updates_per_step: f64,
    /// Mixer learning rate (PyMARL: 5e-4).
    pub lr: f64,
    /// High-level learning rate during fine-tuning (ours: small, it starts from PPO).
    pub high_lr: f64,
    /// Updates that train the mixer alone before the high level is unfrozen.
    pub mixer_only_updates: u64,
    pub gamma: f32,
    /// Hard target refresh every this many updates (PyMARL: 200 episodes).
    pub target_interval: u64,
    /// TD target: `max` (SPEC §3.4) or `persist` (ours, an option: agents that keep their
    /// subgoal bootstrap from it, the options framework's "U(s', g)").
    pub target: MixTarget,
    /// Grad-norm clip (PyMARL: 10).
    pub max_grad_norm: f64,
    pub hyper_hidden: usize,
    pub embed: usize,
    /// Episodes of the greedy evaluations before and after fine-tuning.
    pub eval_episodes: usize,
    pub checkpoint_every: u64,
    pub seed: u64,
}

impl Default for MixConfig {
    fn default() -> Self {
        MixConfig {
            // The paper's 100k steps; the high level's learning rate from a sweep (RECIPE.md:
            // 3e-5 harms the team, 1e-5 and 3e-6 are neutral within the noise).
            total_frames: 100_000,
            n_envs: 8,
            epsilon: 0.05,
            buffer_size: 50_000,
            batch_size: 128,
            updates_per_step: 0.125,
            lr: 5e-4,
            high_lr: 3e-6,
            mixer_only_updates: 4_000,
            gamma: 0.99,
            target_interval: 200,
            target: MixTarget::Max,
            max_grad_norm: 10.0,
            hyper_hidden: 64,
            embed: 32,
            eval_episodes: 50,
            checkpoint_every: 10,
            seed: 1,
        }
    }
}

// ------------------------------------------------------------------------------------------
// Training
// ------------------------------------------------------------------------------------------

/// Greedy team evaluation (high level argmax on its outputs) on `episodes` fixed seeds.
pub fn evaluate_team(
    team: &Team,
    env_cfg: &TrashGridConfig,
    episodes: usize,
    seed: u64,
    label: &str,
) -> Result<TrashReport> {
    let batch = 10usize;
    let mut envs = (0..batch.min(episodes.max(1)))
        .map(|_| make_env(env_cfg))
        .collect::<Result<Vec<_>>>()?;
    let mut all = Vec::new();
    let mut rng = rng_for(seed, 50);
    let mut k = 0;
    let mut timing = Timing::default();
    while k < episodes {
        let m = envs.len().min(episodes - k);
        let seeds: Vec<u64> = (k..k + m).map(|i| derive(seed, &[i as u64])).collect();
        let (_, eps, _) = team.run(
            &mut envs[..m],
            &seeds,
            DecisionMode::Greedy,
            &mut rng,
            &mut timing,
        )?;
        all.extend(eps);
        k += m;
    }
    Ok(crate::envs::trash::eval::report(label, seed, &all))
}

/// The fine-tuning's training state. The replay buffer is not checkpointed: a resumed run
/// refills it from fresh episodes (so a resume is not bit-identical to an uninterrupted run).
struct MixState {
    mixer: GoalMixer,
    high: AgentNets,
    target_mixer: GoalMixer,
    target_high: AgentNets,
    opt_mix: Adam,
    opt_high: Vec<Adam>,
    rng: ChaCha8Rng,
    window: EpisodeWindow,
    /// TD gradient steps taken (the target-network schedule counts these).
    grad_steps: u64,
    eval_before: serde_json::Value,
    eval_after: serde_json::Value,
    high_config: serde_json::Value,
}

impl TrainState for MixState {
    fn parts(&mut self) -> Parts<'_> {
        let (high, high_optims, norm) = self.high.parts("high/", &mut self.opt_high);
        let mut nets = vec![Net::plain(&self.mixer.varmap)];
        nets.extend(high);
        let mut targets = vec![Net::plain(&self.target_mixer.varmap)];
        targets.extend(self.target_high.named("high/"));
        let mut optims = vec![Optim::plain(&mut self.opt_mix)];
        optims.extend(high_optims);
        let mut parts = Parts::stage(nets, optims, &mut self.rng, norm, &mut self.window);
        parts.targets = targets;
        parts
    }

    fn extra(&self) -> serde_json::Value {
        serde_json::json!({
            "mixer": self.mixer.spec,
            "nets": self.high.spec,
            "high_config": self.high_config,
            "grad_steps": self.grad_steps,
            "eval_before": self.eval_before,
            "eval_after": self.eval_after,
        })
    }

    fn restore_extra(&mut self, extra: &Extra) -> Result<()> {
        self.grad_steps = extra.get("grad_steps")?;
        self.eval_before = extra.get("eval_before")?;
        Ok(())
    }
}

/// The team the fine-tuning runs: the frozen low level and trigger with the high level `high`.
fn team_of<'a>(
    low: &'a AgentNets,
    high: &'a AgentNets,
    trigger: Option<&'a crate::gmah::trigger::Autoencoder>,
    hcfg: &crate::gmah::trash::high::HighConfig,
) -> Team<'a> {
    Team {
        low,
        low_greedy: hcfg.low_greedy,
        mask: hcfg.mask,
        low_temperature: hcfg.low_temperature,
        high,
        trigger,
        thresholds: hcfg.trigger.thresholds,
        sched: hcfg.scheduler,
        record: true,
    }
}

/// Fine-tunes the high level of the pipeline folder `pipeline` (finished `low/` and `high/`)
/// with the goal mixer into `out` (resuming a checkpoint there).
pub fn train(
    cfg: &MixConfig,
    env_cfg: &TrashGridConfig,
    pipeline: &Path,
    out: &Path,
    opts: &RunOpts,
) -> Result<RunSummary> {
    if cfg.n_envs == 0 || cfg.batch_size == 0 || cfg.buffer_size == 0 {
        return Err(TrainerError::Config(
            "mix: n_envs, batch_size and buffer_size must be at least 1".into(),
        ));
    }
    let (low, _) = crate::gmah::trash::low::load(&RunDir::open(&pipeline.join(LOW_DIR))?)?;
    let high_run = RunDir::open(&pipeline.join(HIGH_DIR))?;
    let loaded = crate::gmah::trash::high::load(&high_run)?;
    if !loaded.meta.finished {
        return Err(TrainerError::BadRun {
            path: high_run.path.clone(),
            msg: "the high level has not finished training (run `trash high` first)".into(),
        });
    }
    let hcfg = loaded.cfg.clone();
    let trigger = loaded.trigger;
    let spec = RunSpec::new(
        ALGORITHM,
        ENV_NAME,
        cfg.seed,
        cfg.total_frames,
        serde_json::to_value(env_cfg).unwrap_or_default(),
    );
    let mut run = match Run::open(out, cfg, spec, opts)? {
        Opened::Done(meta) => return Ok(RunSummary::of_finished(&meta, 100)),
        Opened::Train(run) => *run,
    };
    let mut envs = (0..cfg.n_envs)
        .map(|_| make_env(env_cfg))
        .collect::<Result<Vec<_>>>()?;
    let spec = envs[0].spec();
    let mspec = MixerSpec {
        state_dim: spec.state_dim,
        n_agents: spec.n_agents,
        hyper_hidden: cfg.hyper_hidden,
        embed: cfg.embed,
    };
    let mixer = GoalMixer::new(&mspec, cfg.seed)?;
    let adam = |vm: &VarMap| {
        Adam::new(
            vm,
            AdamParams {
                max_grad_norm: Some(cfg.max_grad_norm),
                eps: 1e-8,
                ..Default::default()
            },
        )
    };
    let high = loaded.nets;
    let mut st = MixState {
        target_mixer: mixer.deep_clone()?,
        target_high: high.deep_clone()?,
        opt_mix: adam(&mixer.varmap)?,
        opt_high: high.varmaps.iter().map(adam).collect::<Result<_>>()?,
        mixer,
        high,
        rng: rng_for(cfg.seed, 2),
        window: EpisodeWindow::new(100),
        grad_steps: 0,
        eval_before: serde_json::Value::Null,
        eval_after: serde_json::Value::Null,
        high_config: serde_json::to_value(&hcfg).unwrap_or_default(),
    };
    let n_agents = spec.n_agents;
    let eval_seed = derive(cfg.seed, &[60]);
    if !run.restore(&mut st)? {
        let rep = evaluate_team(
            &team_of(&low, &st.high, trigger.as_ref(), &hcfg),
            env_cfg,
            cfg.eval_episodes,
            eval_seed,
            "gmah-before-mix",
        )?;
        log::info!("mix: before fine-tuning: {}", rep.line());
        st.eval_before = serde_json::to_value(&rep).unwrap_or_default();
    }
    let mut replay = Replay::new(cfg.buffer_size);
    let mut last_loss = f64::NAN;
    let mut owed = 0.0f64;
    while run.global_step < cfg.total_frames && !run.stop_requested() {
        let t_round = Instant::now();
        let seeds: Vec<u64> = (0..envs.len())
            .map(|e| derive(cfg.seed, &[70, run.update, e as u64]))
            .collect();
        let (recs, eps, _) = team_of(&low, &st.high, trigger.as_ref(), &hcfg).run(
            &mut envs,
            &seeds,
            DecisionMode::EpsGreedy(cfg.epsilon),
            &mut st.rng,
            &mut run.timing,
        )?;
        for (e, ep) in eps.iter().enumerate() {
            st.window.push(Episode {
                env: e,
                ret: ep.team_return as f32,
                len: ep.length,
                success: ep.cleared,
            });
        }
        let frames = recs.len() as u64;
        for r in &recs {
            replay.push(transition(r));
        }
        owed += frames as f64 * cfg.updates_per_step;
        let t0 = Instant::now();
        let mut loss_sum = 0.0;
        let mut k = 0.0;
        while owed >= 1.0 {
            owed -= 1.0;
            let b = replay.sample(
                cfg.batch_size,
                n_agents,
                cfg.target == MixTarget::Persist,
                &mut st.rng,
            )?;
            let y = td_target(&st.target_high, &st.target_mixer, &b, cfg.gamma as f64)?;
            let q = q_tot_chosen(&st.high, &st.mixer, &b)?;
            let loss = (q - y)?.sqr()?.mean_all()?;
            let grads = loss.backward()?;
            st.opt_mix.step(&grads, cfg.lr)?;
            if st.grad_steps >= cfg.mixer_only_updates {
                for o in st.opt_high.iter_mut() {
                    o.step(&grads, cfg.high_lr)?;
                }
            }
            st.grad_steps += 1;
            if st.grad_steps.is_multiple_of(cfg.target_interval.max(1)) {
                hard_update(
                    &named_vars(&st.target_mixer.varmap),
                    &named_vars(&st.mixer.varmap),
                )?;
                for (d, s) in st.target_high.varmaps.iter().zip(&st.high.varmaps) {
                    hard_update(&named_vars(d), &named_vars(s))?;
                }
            }
            loss_sum += loss.to_scalar::<f32>()? as f64;
            k += 1.0;
        }
        if k > 0.0 {
            last_loss = loss_sum / k;
        }
        run.timing.update += t0.elapsed().as_secs_f64();
        run.update += 1;
        run.global_step += frames;
        let (ret, len, succ) = st.window.stats();
        let row = Row {
            global_step: run.global_step,
            episodic_return: ret,
            episodic_length: len,
            success_rate: succ,
            value_loss: last_loss,
            learning_rate: cfg.lr,
            steps_per_s: frames as f64 / t_round.elapsed().as_secs_f64(),
            ..Default::default()
        };
        run.log(&row, f64::NAN)?;
        if opts.quiet && run.update % 5 == 0 {
            log::info!(
                "mix round {} step {} grad {}: td loss {last_loss:.4}, return {ret:.3}, clear {succ:.2}, len {len:.1}",
                run.update, run.global_step, st.grad_steps
            );
        }
        if run.due(cfg.checkpoint_every) && run.global_step < cfg.total_frames {
            run.checkpoint(&mut st, false)?;
        }
    }
    let finished = run.global_step >= cfg.total_frames;
    if finished {
        let rep = evaluate_team(
            &team_of(&low, &st.high, trigger.as_ref(), &hcfg),
            env_cfg,
            cfg.eval_episodes,
            eval_seed,
            "gmah-after-mix",
        )?;
        log::info!("mix: after fine-tuning: {}", rep.line());
        st.eval_after = serde_json::to_value(&rep).unwrap_or_default();
    }
    run.finish(&mut st, finished)?;
    Ok(run.summary(&st.window, finished))
}

/// Loads the fine-tuned high level and the mixer of a `mix/` run folder. The high level's
/// spec comes from `meta.json`.
pub fn load(run: &RunDir) -> Result<(AgentNets, GoalMixer, Meta)> {
    let meta = run.meta_of(ALGORITHM, "a Trash-Grid goal mixer")?;
    let ms: MixerSpec = meta.extra_as("mixer", run)?;
    let hs: crate::gmah::trash::nets::NetsSpec = meta.extra_as("nets", run)?;
    let model = run.load_checked(MODEL_FILE, &meta)?;
    let mixer = GoalMixer::new(&ms, 0)?;
    mixer.load(&model, &run.file(MODEL_FILE))?;
    let mut high = AgentNets::new(&hs, 0)?;
    high.load(&model, "high/", &run.file(MODEL_FILE))?;
    high.norm = meta.obs_norm_for(hs.obs_dim, run)?;
    Ok((high, mixer, meta))
}
