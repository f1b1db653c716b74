//! Stage 1, the Trash-Grid low level `pi_l(a | o, g, agent)` (SPEC §3.1), read top to bottom:
//! config, rollout with intrinsic rewards, HER, PPO update, training loop.
//!
//! - One "stream" per (env, agent). Each stream carries its own subgoal; when it is achieved the
//!   agent gets `1 - beta * t / T_M` (t = the env's 1-based step, T_M its horizon), the
//!   sub-episode ends (terminal for bootstrapping) and a new subgoal is drawn while the episode
//!   goes on. A sub-episode is also cut (bootstrapped, like a time limit) after `max_sub_steps`
//!   steps, and cut as terminal with reward 0 when its subgoal has become impossible (e.g. the
//!   last small trash was taken by another robot), so streams do not idle on dead goals.
//! - Subgoal draws: `uniform` over the 4 (SPEC) or `feasible` (default, a documented
//!   deviation): uniform over the subgoals the agent can still achieve (see
//!   [`crate::envs::trash::feasible_goals`]: no PutTrash with an empty hand, no pickup when full, no
//!   PickupSTrash when no never-big small trash is left, ...). The intrinsic reward is unchanged.
//! - HER: a sub-episode that ends without its subgoal is copied once per other subgoal it
//!   achieved, up to that subgoal's first achievement, relabelled (reward and termination
//!   there); log-probs and values of the copies are recomputed under the relabelled goal with
//!   the pre-update network ([`crate::gmah::her::relabel_failed`]).
//! - Rollouts are whole episodes: every update plays one episode in each of `n_envs`
//!   environments (seeded `derive(seed, [10, update, env])`), so a checkpoint between updates
//!   needs no environment positions.
//! - Frames are joint env steps; the PPO batch is every agent's rows plus the HER copies, cut
//!   into minibatches of `minibatch_size`.

use std::path::Path;
use std::time::Instant;

use gmah_env::trash_grid::{TrashGrid, TrashGridConfig, N_SUBGOALS};
use gmah_env::ParallelEnv;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::algos::ppo::{ppo_update, LossStats, PpoConfig};
use crate::core::normalize::RunningMeanStd;
use crate::core::optim::{linear_lr, Adam};
use crate::core::rng::rng_for;
use crate::envs::trash::{feasible_goals, make_env, ENV_NAME};
use crate::error::{Result, TrainerError};
use crate::gmah::her::intrinsic_reward;
use crate::gmah::trash::nets::{AgentNets, NetsSpec};
use crate::harness::checkpoint::{Meta, RunDir, MODEL_FILE};
use crate::harness::logger::EpisodeWindow;
use crate::harness::{Extra, Opened, Parts, Run, RunOpts, RunSpec, RunSummary, TrainState};
use crate::rollout::Rollout;

mod rollout;
pub use rollout::*;

/// Algorithm name in `meta.json`.
pub const ALGORITHM: &str = "gmah-trash-low";

/// How a new subgoal is drawn for the low level's training.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GoalSampling {
    /// Uniform over all 4 subgoals (SPEC §3.1).
    Uniform,
    /// Uniform over the subgoals the agent can still achieve (ours; see the module docs).
    Feasible,
}

/// Low-level hyper-parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LowConfig {
    /// PPO settings (SPEC §3.1: 2 x 64, lr 1e-3 linearly decayed, gamma 0.99, lambda 0.95,
    /// clip 0.1, 10 epochs, entropy 0.01, grad-norm 0.5, advantage and observation
    /// normalisation, orthogonal init). `total_frames` counts joint env steps, `n_envs` is the
    /// number of episodes per update; `n_steps` and `n_minibatches` are unused (episodes run to
    /// their end; see `minibatch_size`).
    pub ppo: PpoConfig,
    /// Rows per PPO minibatch (SPEC: 64; ours: 256, see `Default`).
    pub minibatch_size: usize,
    /// Time decay of the intrinsic reward (paper: beta = 0.5).
    pub beta: f32,
    /// HER relabelling of failed sub-episodes (paper: on).
    pub her: bool,
    /// One network shared by the agents with an agent-id input (SPEC default) or one per agent.
    pub shared: bool,
    /// How training draws subgoals (ours: feasible; SPEC: uniform).
    pub goal_sampling: GoalSampling,
    /// A sub-episode is cut (bootstrapped) after this many steps (ours).
    pub max_sub_steps: u32,
    /// Sub-episodes per subgoal in the logged success / steps window.
    pub subgoal_window: usize,
    /// Feed the networks the egocentric transform of the observation (ours; see
    /// [`crate::gmah::trash::nets::egocentric`]) instead of the raw one.
    pub egocentric: bool,
    /// Cost subtracted from the low level's reward on every step the agent walks into another
    /// agent or a trash (the env's own collision event; ours, issue 13: the paper's intrinsic
    /// reward prices no collision, and the committed team collided ~16 times an episode).
    /// Run folders written before it existed read 0 (what they were trained with).
    #[serde(default = "legacy_zero")]
    pub collision_cost: f32,
    /// Cost subtracted on every step of a sub-episode (ours; 0 = the paper's reward, whose only
    /// time pressure is the discount and the `beta * t / T_M` decay). Old folders read 0.
    #[serde(default = "legacy_zero")]
    pub step_cost: f32,
    /// Mask the actions the env's own action mask rules out (a Pickup with no small trash
    /// ahead, a Split with no big trash ahead, a Putdown outside the station: no-ops that only
    /// cost a step), read from the observation ([`crate::envs::trash::action_mask_from_observation`]),
    /// at training and at deployment (ours, issue 13). Old folders read `false`.
    #[serde(default)]
    pub action_mask: bool,
    /// Give both levels the "who is nearer" trash features ([`crate::envs::trash::features::Contest`],
    /// ours, issue 13's allocation lever; needs `egocentric`, and `capacity` must be the env's).
    /// On by default, sorted uncontested first (measured in RECIPE.md: about 2 steps faster per
    /// cleared episode on every seed tried); `null` turns it off. Folders written before it
    /// existed read none (what they were trained with).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub contest: Option<crate::envs::trash::features::Contest>,
    /// Train on seeded layouts whose trash spawns in this block instead of the env's
    /// (`{"rows": [r0, r1], "cols": [c0, c1]}`, inclusive; the station and start cells stay
    /// free), so the low level also meets trash near the walls and the start row (ours, issue
    /// 13's robustness lever; the high level and every evaluation keep the env's layouts). Off
    /// by default; old folders read none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub train_spawn: Option<SpawnBlock>,
}

/// A block of cells where seeded layouts put trash ([`LowConfig::train_spawn`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpawnBlock {
    pub rows: [u8; 2],
    pub cols: [u8; 2],
    /// How many of the `n_envs` training envs use the block (the first ones; the rest keep the
    /// env's layouts). `None`: all of them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub envs: Option<usize>,
}

impl LowConfig {
    /// The environment the low level trains on: `env_cfg`, with [`LowConfig::train_spawn`]'s
    /// block when set (validated like any env config).
    pub fn training_env(&self, env_cfg: &TrashGridConfig) -> Result<TrashGridConfig> {
        let mut cfg = env_cfg.clone();
        if let Some(b) = self.train_spawn {
            cfg.spawn_rows = b.rows;
            cfg.spawn_cols = b.cols;
            cfg.validate()
                .map_err(|e| TrainerError::Config(format!("low.train_spawn: {e}")))?;
        }
        Ok(cfg)
    }
}

/// The value a key added after a run folder was written takes when that folder is read back.
fn legacy_zero() -> f32 {
    0.0
}

impl Default for LowConfig {
    /// SPEC §3.1's PPO settings except where measured here (a documented deviation): SPEC's
    /// 10 epochs of 64-row minibatches at lr 1e-3 with clip 0.1 let the approximate KL blow up
    /// (0.01 -> 4 within 460k frames) and spent 10x more time in updates; 4 epochs of 256 rows
    /// at lr 5e-4, clip 0.2, and 2 x 128 hidden units learned faster per frame and per second.
    fn default() -> Self {
        LowConfig {
            ppo: PpoConfig {
                total_frames: 3_000_000,
                n_envs: 16,
                n_steps: 128,
                lr: 5e-4,
                clip_coef: 0.2,
                epochs: 4,
                n_minibatches: 1,
                hidden: vec![128, 128],
                checkpoint_every: 20,
                ..PpoConfig::default()
            },
            minibatch_size: 256,
            beta: 0.5,
            her: true,
            shared: true,
            goal_sampling: GoalSampling::Feasible,
            max_sub_steps: 48,
            subgoal_window: 200,
            egocentric: true,
            // Measured in RECIPE.md (issue 13): 0.5 / 0.02 against 0.3 / 0.01 and 0.1 / 0.
            collision_cost: 0.5,
            step_cost: 0.02,
            action_mask: true,
            contest: Some(crate::envs::trash::features::Contest {
                capacity: TrashGridConfig::default().capacity,
                free_first: true,
            }),
            train_spawn: None,
        }
    }
}

/// Per-subgoal statistics of recent sub-episodes: success rate and mean steps to achieve.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SubgoalStats {
    /// Per subgoal: recent (achieved, steps) pairs, newest last.
    pub recent: Vec<Vec<(bool, u32)>>,
    pub cap: usize,
}

impl SubgoalStats {
    pub fn new(n_goals: usize, cap: usize) -> Self {
        SubgoalStats {
            recent: vec![Vec::new(); n_goals],
            cap: cap.max(1),
        }
    }

    pub fn push(&mut self, goal: usize, achieved: bool, steps: u32) {
        let v = &mut self.recent[goal];
        if v.len() == self.cap {
            v.remove(0);
        }
        v.push((achieved, steps));
    }

    /// Per subgoal: (success rate, mean steps of the achieved ones, count); NaN when empty.
    pub fn summary(&self) -> Vec<(f64, f64, usize)> {
        self.recent
            .iter()
            .map(|v| {
                let n = v.len();
                let ok: Vec<u32> = v.iter().filter(|x| x.0).map(|x| x.1).collect();
                let rate = if n == 0 {
                    f64::NAN
                } else {
                    ok.len() as f64 / n as f64
                };
                let steps = if ok.is_empty() {
                    f64::NAN
                } else {
                    ok.iter().map(|&s| s as f64).sum::<f64>() / ok.len() as f64
                };
                (rate, steps, n)
            })
            .collect()
    }
}

/// Draws a subgoal for `agent` of `env`; `idle` when no subgoal is achievable (an empty-handed
/// agent with no trash left on the grid): its rows are then left out of the PPO batch.
pub fn draw_goal(
    env: &TrashGrid,
    agent: usize,
    sampling: GoalSampling,
    rng: &mut ChaCha8Rng,
) -> (usize, bool) {
    let mask = match sampling {
        GoalSampling::Uniform => 0b1111,
        GoalSampling::Feasible => feasible_goals(env, agent),
    };
    let options: Vec<usize> = (0..N_SUBGOALS).filter(|g| mask & (1 << g) != 0).collect();
    let idle = feasible_goals(env, agent) == 0;
    if options.is_empty() {
        (rng.gen_range(0..N_SUBGOALS), idle)
    } else {
        (options[rng.gen_range(0..options.len())], idle)
    }
}

/// The low level's reward for one step: the intrinsic reward when the subgoal is achieved,
/// minus the collision and step costs (HER copies get the same costs: they are facts of the
/// step, whatever goal it is relabelled with).
fn low_reward(cfg: &LowConfig, hit: bool, collided: bool, t: u32, horizon: u32) -> f32 {
    let mut r = if hit {
        intrinsic_reward(cfg.beta, t, horizon)
    } else {
        0.0
    };
    if collided {
        r -= cfg.collision_cost;
    }
    r - cfg.step_cost
}

/// The rows of `ro` whose agent is `agent` (for one network per agent).
pub fn split_rollout(ro: &Rollout, row_agent: &[usize], agent: usize) -> Rollout {
    let w = ro.input_dim;
    let mut out = Rollout {
        input_dim: w,
        ..Default::default()
    };
    for (i, _) in row_agent.iter().enumerate().filter(|(_, &a)| a == agent) {
        out.inputs.extend_from_slice(&ro.inputs[i * w..(i + 1) * w]);
        out.actions.push(ro.actions[i]);
        out.log_probs.push(ro.log_probs[i]);
        out.values.push(ro.values[i]);
        out.rewards.push(ro.rewards[i]);
        out.advantages.push(ro.advantages[i]);
        out.returns.push(ro.returns[i]);
        if !ro.logit_bias.is_empty() {
            let k = ro.logit_bias.len() / ro.len().max(1);
            out.logit_bias
                .extend_from_slice(&ro.logit_bias[i * k..(i + 1) * k]);
        }
    }
    out
}

/// PPO epochs over a batch for every network of `nets` (rows split by agent when not shared).
#[allow(clippy::too_many_arguments)]
pub fn update_nets(
    nets: &AgentNets,
    opts: &mut [crate::core::optim::Adam],
    ro: &Rollout,
    row_agent: &[usize],
    ppo: &PpoConfig,
    minibatch_size: usize,
    lr: f64,
    rng: &mut ChaCha8Rng,
) -> Result<LossStats> {
    let mut last = LossStats::default();
    for (k, net) in nets.nets.iter().enumerate() {
        let part;
        let batch = if nets.spec.shared {
            ro
        } else {
            part = split_rollout(ro, row_agent, k);
            &part
        };
        if batch.is_empty() {
            continue;
        }
        let c = PpoConfig {
            n_minibatches: (batch.len() / minibatch_size.max(1)).max(1),
            ..ppo.clone()
        };
        last = ppo_update(net, &mut opts[k], batch, &c, lr, rng)?;
    }
    Ok(last)
}

/// Loads the low level of a run folder (its `low/` stage folder).
pub fn load(run: &RunDir) -> Result<(AgentNets, Meta)> {
    let meta = run.meta_of(ALGORITHM, "a Trash-Grid low level")?;
    let spec: NetsSpec = meta.extra_as("nets", run)?;
    let mut nets = AgentNets::new(&spec, 0)?;
    let model = run.load_checked(MODEL_FILE, &meta)?;
    nets.load(&model, "", &run.file(MODEL_FILE))?;
    nets.norm = meta.obs_norm_for(spec.obs_dim, run)?;
    Ok((nets, meta))
}

/// The low level's training state.
struct LowState {
    nets: AgentNets,
    optims: Vec<Adam>,
    rng: ChaCha8Rng,
    window: EpisodeWindow,
    goal_stats: SubgoalStats,
}

impl TrainState for LowState {
    fn parts(&mut self) -> Parts<'_> {
        let (nets, optims, norm) = self.nets.parts("", &mut self.optims);
        Parts::stage(nets, optims, &mut self.rng, norm, &mut self.window)
    }

    fn extra(&self) -> serde_json::Value {
        let summary: Vec<serde_json::Value> = self
            .goal_stats
            .summary()
            .iter()
            .enumerate()
            .map(|(g, (rate, steps, n))| {
                serde_json::json!({
                    "subgoal": gmah_env::trash_grid::SUBGOAL_NAMES[g],
                    "success_rate": rate, "mean_steps_to_achieve": steps, "sub_episodes": n
                })
            })
            .collect();
        serde_json::json!({
            "nets": self.nets.spec,
            "subgoals": self.goal_stats,
            "subgoal_summary": summary,
        })
    }

    fn restore_extra(&mut self, extra: &Extra) -> Result<()> {
        self.goal_stats = extra.get("subgoals")?;
        Ok(())
    }
}

/// Trains the low level into `out` (resuming a checkpoint there).
pub fn train(
    cfg: &LowConfig,
    env_cfg: &TrashGridConfig,
    out: &Path,
    opts: &RunOpts,
) -> Result<RunSummary> {
    let p = &cfg.ppo;
    if let Some(c) = &cfg.contest {
        if !cfg.egocentric {
            return Err(TrainerError::Config(
                "low: `contest` adds to the egocentric features; it needs `egocentric: true`"
                    .into(),
            ));
        }
        if c.capacity != env_cfg.capacity {
            return Err(TrainerError::Config(format!(
                "low: contest.capacity is {} but the environment's capacity is {}",
                c.capacity, env_cfg.capacity
            )));
        }
    }
    if p.n_envs == 0 || cfg.minibatch_size == 0 || p.epochs == 0 || cfg.max_sub_steps == 0 {
        return Err(TrainerError::Config(
            "low: n_envs, epochs, minibatch_size and max_sub_steps must be at least 1".into(),
        ));
    }
    let train_env = cfg.training_env(env_cfg)?;
    let window = p.log_window.max(400);
    let spec = RunSpec::new(
        ALGORITHM,
        ENV_NAME,
        p.seed,
        p.total_frames,
        serde_json::to_value(env_cfg).unwrap_or_default(),
    );
    let mut run = match Run::open(out, cfg, spec, opts)? {
        Opened::Done(meta) => return Ok(RunSummary::of_finished(&meta, window)),
        Opened::Train(run) => *run,
    };
    let mut envs = (0..p.n_envs)
        .map(|e| {
            let wide = cfg
                .train_spawn
                .is_some_and(|b| b.envs.is_none_or(|k| e < k));
            make_env(if wide { &train_env } else { env_cfg })
        })
        .collect::<Result<Vec<_>>>()?;
    let spec = envs[0].spec();
    let raw = spec.observation_dim;
    let nspec = NetsSpec {
        obs_dim: if cfg.egocentric {
            crate::gmah::trash::nets::egocentric_dim_with(
                spec.n_agents,
                env_cfg.n_trash(),
                env_cfg.n_station_cells(),
                cfg.contest.as_ref(),
            )
        } else {
            raw
        },
        raw_obs_dim: raw,
        env_agents: spec.n_agents,
        env_trash: env_cfg.n_trash(),
        env_small: usize::from(env_cfg.n_small),
        egocentric: cfg.egocentric,
        action_mask: cfg.action_mask,
        n_goals: N_SUBGOALS,
        n_actions: spec.n_actions,
        n_agents: spec.n_agents,
        hidden: p.hidden.clone(),
        shared: cfg.shared,
        contest: cfg.contest,
    };
    let mut nets = AgentNets::new(&nspec, p.seed)?;
    nets.norm = p.norm_obs.then(|| RunningMeanStd::new(nspec.obs_dim));
    let optims = nets.optimizers(p.max_grad_norm)?;
    let mut st = LowState {
        nets,
        optims,
        rng: rng_for(p.seed, 2),
        window: EpisodeWindow::new(window),
        goal_stats: SubgoalStats::new(N_SUBGOALS, cfg.subgoal_window),
    };
    run.restore(&mut st)?;
    while run.global_step < p.total_frames && !run.stop_requested() {
        let t_update = Instant::now();
        let lr = linear_lr(p.lr, run.global_step, p.total_frames, p.anneal_lr);
        let lro = collect(
            &mut envs,
            &mut st.nets,
            cfg,
            run.update,
            &mut st.rng,
            &mut run.timing,
        )?;
        st.window.extend(&lro.sub_episodes);
        for &(g, ok, len) in &lro.per_goal {
            st.goal_stats.push(g, ok, len);
        }
        let t0 = Instant::now();
        let stats = update_nets(
            &st.nets,
            &mut st.optims,
            &lro.rollout,
            &lro.row_agent,
            p,
            cfg.minibatch_size,
            lr,
            &mut st.rng,
        )?;
        run.timing.update += t0.elapsed().as_secs_f64();
        run.end_update(lro.frames, t_update, &st.window, &stats, lr, false)?;
        let succ = st.window.stats().2;
        if opts.quiet && run.update % 10 == 0 {
            let s = st.goal_stats.summary();
            log::info!(
                "low update {} step {}: success {succ:.3}, per goal {:?}, cuts {:?}",
                run.update,
                run.global_step,
                s.iter()
                    .map(|x| (x.0 * 100.0).round() / 100.0)
                    .collect::<Vec<_>>(),
                lro.cut_reasons
            );
        }
        if run.due(p.checkpoint_every) && run.global_step < p.total_frames {
            run.checkpoint(&mut st, false)?;
        }
    }
    let finished = run.global_step >= p.total_frames;
    run.finish(&mut st, finished)?;
    Ok(run.summary(&st.window, finished))
}
