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
//!   [`crate::trash::feasible_goals`]: no PutTrash with an empty hand, no pickup when full, no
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
use gmah_env::{Action, ParallelEnv, StepInfo};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::algos::ppo::{ppo_update, LossStats, PpoConfig};
use crate::checkpoint::{Meta, RunDir, META_FILE, MODEL_FILE};
use crate::core::dist::{log_softmax_row, sample_row};
use crate::core::gae::{gae, GaeInput};
use crate::core::normalize::RunningMeanStd;
use crate::core::optim::{linear_lr, Adam};
use crate::core::rng::{derive, rng_for};
use crate::error::{Result, TrainerError};
use crate::gmah::her::{intrinsic_reward, relabel_failed};
use crate::harness::{Extra, Opened, Parts, Run, RunOpts, RunSpec, RunSummary, TrainState};
use crate::logger::EpisodeWindow;
use crate::pool::Episode;
use crate::rollout::{Rollout, Timing};
use crate::trash::nets::{AgentNets, NetsSpec, SlotKinds};
use crate::trash::{
    action_mask_from_observation, feasible_goals, make_env, mask_in_place, ENV_NAME,
};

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
    /// [`crate::trash::nets::egocentric`]) instead of the raw one.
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
    /// cost a step), read from the observation ([`crate::trash::action_mask_from_observation`]),
    /// at training and at deployment (ours, issue 13). Old folders read `false`.
    #[serde(default)]
    pub action_mask: bool,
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

/// Flat per-row buffers of one rollout (rows in the order they were produced).
#[derive(Default)]
struct Rows {
    inputs: Vec<f32>,
    agent: Vec<usize>,
    actions: Vec<u32>,
    log_probs: Vec<f32>,
    values: Vec<f32>,
    rewards: Vec<f32>,
    next_values: Vec<f32>,
    terminal: Vec<bool>,
    cut: Vec<bool>,
    env_t: Vec<u32>,
    /// The agent walked into an agent or a trash on this row's step.
    collided: Vec<bool>,
    /// `[rows, n_actions]` action-mask bias, empty without `action_mask`.
    bias: Vec<f32>,
}

/// GAE over `streams` (each a list of row indices in time order) of `rows`.
fn gae_streams(
    streams: &[Vec<usize>],
    rows: &Rows,
    gamma: f32,
    lambda: f32,
    adv: &mut [f32],
    ret: &mut [f32],
) {
    for s in streams {
        if s.is_empty() {
            continue;
        }
        let g = |v: &[f32]| s.iter().map(|&i| v[i]).collect::<Vec<f32>>();
        let gb = |v: &[bool]| s.iter().map(|&i| v[i]).collect::<Vec<bool>>();
        let (r, v, nv) = (g(&rows.rewards), g(&rows.values), g(&rows.next_values));
        let (term, mut cut) = (gb(&rows.terminal), gb(&rows.cut));
        if let Some(last) = cut.last_mut() {
            *last = true;
        }
        let mut a = vec![0.0; s.len()];
        let mut rt = vec![0.0; s.len()];
        gae(
            &GaeInput {
                n_envs: 1,
                rewards: &r,
                values: &v,
                next_values: &nv,
                terminal: &term,
                cut: &cut,
                discounts: &vec![gamma; s.len()],
            },
            lambda,
            &mut a,
            &mut rt,
        );
        for (k, &i) in s.iter().enumerate() {
            adv[i] = a[k];
            ret[i] = rt[k];
        }
    }
}

/// What one rollout produced besides the PPO rows.
pub struct LowRollout {
    pub rollout: Rollout,
    /// Agent of each PPO row (for one network per agent).
    pub row_agent: Vec<usize>,
    pub frames: u64,
    pub sub_episodes: Vec<Episode>,
    /// (goal, achieved, steps) of each finished sub-episode.
    pub per_goal: Vec<(usize, bool, u32)>,
    pub her_rows: usize,
    pub env_episodes: Vec<Episode>,
    /// Why sub-episodes ended: [achieved, timeout, goal became impossible, episode end].
    pub cut_reasons: [u64; 4],
}

/// Plays one episode in each env with the current policy and builds the PPO batch.
pub fn collect(
    envs: &mut [TrashGrid],
    nets: &mut AgentNets,
    cfg: &LowConfig,
    update: u64,
    rng: &mut ChaCha8Rng,
    timing: &mut Timing,
) -> Result<LowRollout> {
    let n_envs = envs.len();
    let spec = envs[0].spec();
    let (na_agents, d, ng) = (spec.n_agents, spec.observation_dim, N_SUBGOALS);
    let fd = nets.spec.obs_dim;
    let n_act = spec.n_actions;
    let w = nets.input_dim();
    let horizon = spec.max_steps;
    let capacity = envs[0].config().capacity;
    for (e, env) in envs.iter_mut().enumerate() {
        env.reset_in_place(derive(cfg.ppo.seed, &[10, update, e as u64]));
    }
    // Each episode's slot kinds (which slots started big), from the env itself.
    let kinds: Vec<SlotKinds> = envs.iter().map(SlotKinds::from_env).collect();
    let n_streams = n_envs * na_agents;
    let drawn: Vec<(usize, bool)> = (0..n_streams)
        .map(|k| draw_goal(&envs[k / na_agents], k % na_agents, cfg.goal_sampling, rng))
        .collect();
    let mut goals: Vec<usize> = drawn.iter().map(|x| x.0).collect();
    let mut idle: Vec<bool> = drawn.iter().map(|x| x.1).collect();
    let mut skip: Vec<bool> = Vec::new();
    let mut rows = Rows::default();
    let mut streams: Vec<Vec<usize>> = vec![Vec::new(); n_streams];
    let mut seg: Vec<Vec<usize>> = vec![Vec::new(); n_streams];
    let mut seg_bits: Vec<Vec<u8>> = vec![Vec::new(); n_streams];
    let mut failed: Vec<(usize, Vec<usize>, Vec<u8>)> = Vec::new(); // (goal, rows, bits)
    let mut out_sub = Vec::new();
    let mut per_goal = Vec::new();
    let mut env_eps = Vec::new();
    let mut running: Vec<bool> = vec![true; n_envs];
    let mut ep_ret = vec![0.0f32; n_envs];
    let mut obs = vec![0.0f32; d];
    let mut scratch = vec![0.0f32; d.max(n_act)];
    let mut row = vec![0.0f32; w];
    let mut rewards = vec![0.0f32; na_agents];
    let mut infos = vec![Default::default(); na_agents];
    let mut actions: Vec<Action> = vec![0; na_agents];
    let mut frames = 0u64;
    let mut reasons = [0u64; 4];
    let mut lg = vec![0.0f32; n_act];
    let mut step_rows: Vec<f32> = Vec::new();
    let mut step_agents: Vec<usize> = Vec::new();
    let mut step_index: Vec<usize> = Vec::new();
    while running.iter().any(|&r| r) {
        // Normaliser update with this step's observations, then the input rows.
        step_rows.clear();
        step_agents.clear();
        step_index.clear();
        let mut batch_obs = Vec::new();
        let mut batch_feat = Vec::new();
        let mut feat = vec![0.0f32; fd];
        for e in (0..n_envs).filter(|&e| running[e]) {
            for ag in 0..na_agents {
                envs[e].write_observation(ag, &mut obs);
                batch_obs.extend_from_slice(&obs);
                nets.features(&obs, &kinds[e], &mut feat);
                batch_feat.extend_from_slice(&feat);
            }
        }
        if let Some(nm) = nets.norm.as_mut() {
            nm.update(&batch_feat);
        }
        let mut k = 0;
        for e in (0..n_envs).filter(|&e| running[e]) {
            for ag in 0..na_agents {
                let s = e * na_agents + ag;
                nets.write_row(
                    &batch_obs[k * d..(k + 1) * d],
                    &kinds[e],
                    Some(goals[s]),
                    ag,
                    &mut row,
                    &mut scratch,
                );
                step_rows.extend_from_slice(&row);
                step_agents.push(ag);
                step_index.push(s);
                k += 1;
            }
        }
        let t0 = Instant::now();
        let (logits, values) = nets.forward(&step_rows, &step_agents)?;
        timing.forward += t0.elapsed().as_secs_f64();
        let mut bootstrap: Vec<(usize, usize, Vec<f32>)> = Vec::new(); // (row, agent, input)
        let mut j = 0;
        for e in 0..n_envs {
            if !running[e] {
                continue;
            }
            let base = j;
            for ag in 0..na_agents {
                lg.copy_from_slice(&logits[(j + ag) * n_act..(j + ag + 1) * n_act]);
                if cfg.action_mask {
                    let raw = &batch_obs[(j + ag) * d..(j + ag + 1) * d];
                    let allowed =
                        action_mask_from_observation(raw, na_agents, nets.spec.env_trash, capacity);
                    mask_in_place(&mut lg, allowed);
                    let start = rows.bias.len();
                    rows.bias.resize(start + n_act, 0.0);
                    mask_in_place(&mut rows.bias[start..], allowed);
                }
                let (a, lp) = sample_row(&lg, &mut scratch[..n_act], rng);
                actions[ag] = a as Action;
                let s = step_index[j + ag];
                let i = rows.actions.len();
                rows.inputs
                    .extend_from_slice(&step_rows[(j + ag) * w..(j + ag + 1) * w]);
                rows.agent.push(ag);
                rows.actions.push(a as u32);
                rows.log_probs.push(lp);
                rows.values.push(values[j + ag]);
                rows.rewards.push(0.0);
                rows.next_values.push(0.0);
                rows.terminal.push(false);
                rows.cut.push(false);
                rows.env_t.push(envs[e].step_count() + 1);
                rows.collided.push(false);
                skip.push(idle[s]);
                // The previous row of this stream bootstraps from this one (same sub-episode).
                if let Some(&prev) = streams[s].last() {
                    if !rows.cut[prev] {
                        rows.next_values[prev] = values[j + ag];
                    }
                }
                streams[s].push(i);
                seg[s].push(i);
            }
            j += na_agents;
            let t0 = Instant::now();
            let st = envs[e].step_in_place(&actions, &mut rewards, &mut infos)?;
            timing.env += t0.elapsed().as_secs_f64();
            frames += 1;
            ep_ret[e] += rewards.iter().sum::<f32>();
            for (ag, info) in infos.iter().enumerate().take(na_agents) {
                let s = e * na_agents + ag;
                let i = *streams[s].last().expect("row pushed above");
                let bits = info.achieved();
                seg_bits[s].push(bits);
                let goal = goals[s];
                let hit = bits & (1 << goal) != 0;
                let feasible = feasible_goals(&envs[e], ag) & (1 << goal) != 0;
                rows.collided[i] = info.collided;
                rows.rewards[i] = low_reward(cfg, hit, info.collided, rows.env_t[i], horizon);
                let dead = !hit && !feasible && !st.done();
                let timeout = seg[s].len() as u32 >= cfg.max_sub_steps;
                rows.terminal[i] = hit || st.terminated || dead;
                rows.cut[i] = rows.terminal[i] || st.truncated || timeout;
                if rows.cut[i] && !rows.terminal[i] {
                    envs[e].write_observation(ag, &mut obs);
                    nets.write_row(&obs, &kinds[e], Some(goal), ag, &mut row, &mut scratch);
                    bootstrap.push((i, ag, row.clone()));
                }
                if rows.cut[i] {
                    let len = seg[s].len() as u32;
                    let why = if hit {
                        0
                    } else if dead {
                        2
                    } else if st.done() {
                        3
                    } else {
                        1
                    };
                    if !idle[s] {
                        reasons[why] += 1;
                    }
                    if !idle[s] {
                        out_sub.push(Episode {
                            env: e,
                            ret: rows.rewards[i],
                            len,
                            success: hit,
                        });
                    }
                    if why != 3 && !idle[s] {
                        per_goal.push((goal, hit, len));
                    }
                    let seg_rows = std::mem::take(&mut seg[s]);
                    let bits = std::mem::take(&mut seg_bits[s]);
                    if !hit && cfg.her && !idle[s] {
                        failed.push((goal, seg_rows, bits));
                    }
                    if !st.done() {
                        (goals[s], idle[s]) = draw_goal(&envs[e], ag, cfg.goal_sampling, rng);
                    }
                }
            }
            let _ = base;
            if st.done() {
                running[e] = false;
                env_eps.push(Episode {
                    env: e,
                    ret: ep_ret[e],
                    len: envs[e].step_count(),
                    success: st.terminated,
                });
            }
        }
        if !bootstrap.is_empty() {
            let mut br = Vec::with_capacity(bootstrap.len() * w);
            let mut ba = Vec::with_capacity(bootstrap.len());
            for (_, ag, r) in &bootstrap {
                br.extend_from_slice(r);
                ba.push(*ag);
            }
            let (_, v) = nets.forward(&br, &ba)?;
            for (k, (i, _, _)) in bootstrap.iter().enumerate() {
                rows.next_values[*i] = v[k];
            }
        }
    }
    let n = rows.actions.len();
    let mut adv = vec![0.0; n];
    let mut ret = vec![0.0; n];
    gae_streams(
        &streams,
        &rows,
        cfg.ppo.gamma,
        cfg.ppo.gae_lambda,
        &mut adv,
        &mut ret,
    );
    let keep: Vec<usize> = (0..n).filter(|&i| !skip[i]).collect();
    let pick = |v: &[f32]| keep.iter().map(|&i| v[i]).collect::<Vec<f32>>();
    let mut ro = Rollout {
        input_dim: w,
        inputs: keep
            .iter()
            .flat_map(|&i| rows.inputs[i * w..(i + 1) * w].iter().copied())
            .collect(),
        actions: keep.iter().map(|&i| rows.actions[i]).collect(),
        log_probs: pick(&rows.log_probs),
        values: pick(&rows.values),
        rewards: pick(&rows.rewards),
        advantages: pick(&adv),
        returns: pick(&ret),
        logit_bias: if cfg.action_mask {
            keep.iter()
                .flat_map(|&i| rows.bias[i * n_act..(i + 1) * n_act].iter().copied())
                .collect()
        } else {
            Vec::new()
        },
    };
    let mut row_agent: Vec<usize> = keep.iter().map(|&i| rows.agent[i]).collect();

    // HER copies.
    let mut h = Rows::default();
    let mut h_streams = Vec::new();
    for (goal, seg_rows, bits) in &failed {
        for rl in relabel_failed(bits, *goal, ng) {
            let mut s = Vec::new();
            for (k, &i) in seg_rows[..=rl.end].iter().enumerate() {
                row.copy_from_slice(&rows.inputs[i * w..(i + 1) * w]);
                row[fd..fd + ng].iter_mut().for_each(|x| *x = 0.0);
                row[fd + rl.goal] = 1.0;
                let hit = k == rl.end;
                s.push(h.actions.len());
                h.inputs.extend_from_slice(&row);
                h.agent.push(rows.agent[i]);
                h.actions.push(rows.actions[i]);
                h.rewards.push(low_reward(
                    cfg,
                    hit,
                    rows.collided[i],
                    rows.env_t[i],
                    horizon,
                ));
                h.terminal.push(hit);
                h.cut.push(hit);
                h.env_t.push(rows.env_t[i]);
                if cfg.action_mask {
                    h.bias
                        .extend_from_slice(&rows.bias[i * n_act..(i + 1) * n_act]);
                }
            }
            h_streams.push(s);
        }
    }
    let m = h.actions.len();
    if m > 0 {
        let (logits, values) = nets.forward(&h.inputs, &h.agent)?;
        let mut lsm = vec![0.0; n_act];
        let mut lg = vec![0.0; n_act];
        h.log_probs = (0..m)
            .map(|j| {
                lg.copy_from_slice(&logits[j * n_act..(j + 1) * n_act]);
                if cfg.action_mask {
                    for (l, b) in lg.iter_mut().zip(&h.bias[j * n_act..(j + 1) * n_act]) {
                        *l += b;
                    }
                }
                log_softmax_row(&lg, &mut lsm);
                lsm[h.actions[j] as usize]
            })
            .collect();
        h.values = values;
        h.next_values = vec![0.0; m];
        for s in &h_streams {
            for w2 in s.windows(2) {
                h.next_values[w2[0]] = h.values[w2[1]];
            }
        }
        let mut hadv = vec![0.0; m];
        let mut hret = vec![0.0; m];
        gae_streams(
            &h_streams,
            &h,
            cfg.ppo.gamma,
            cfg.ppo.gae_lambda,
            &mut hadv,
            &mut hret,
        );
        ro.inputs.extend_from_slice(&h.inputs);
        ro.actions.extend_from_slice(&h.actions);
        ro.log_probs.extend_from_slice(&h.log_probs);
        ro.values.extend_from_slice(&h.values);
        ro.rewards.extend_from_slice(&h.rewards);
        ro.advantages.extend_from_slice(&hadv);
        ro.returns.extend_from_slice(&hret);
        ro.logit_bias.extend_from_slice(&h.bias);
        row_agent.extend_from_slice(&h.agent);
    }
    Ok(LowRollout {
        rollout: ro,
        row_agent,
        frames,
        sub_episodes: out_sub,
        per_goal,
        her_rows: m,
        env_episodes: env_eps,
        cut_reasons: reasons,
    })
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
    let meta = run.meta()?;
    if meta.algorithm != ALGORITHM {
        return Err(TrainerError::BadRun {
            path: run.path.clone(),
            msg: format!(
                "holds a `{}` run, not a Trash-Grid low level",
                meta.algorithm
            ),
        });
    }
    let spec: NetsSpec =
        serde_json::from_value(meta.extra["nets"].clone()).map_err(|e| TrainerError::BadRun {
            path: run.file(META_FILE),
            msg: format!("extra.nets: {e}"),
        })?;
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
        Parts {
            nets,
            targets: Vec::new(),
            optims,
            rng: &mut self.rng,
            obs_norm: Some(norm),
            pool: None,
            window: Some(&mut self.window),
        }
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
    if p.n_envs == 0 || cfg.minibatch_size == 0 || p.epochs == 0 || cfg.max_sub_steps == 0 {
        return Err(TrainerError::Config(
            "low: n_envs, epochs, minibatch_size and max_sub_steps must be at least 1".into(),
        ));
    }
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
        .map(|_| make_env(env_cfg))
        .collect::<Result<Vec<_>>>()?;
    let spec = envs[0].spec();
    let raw = spec.observation_dim;
    let nspec = NetsSpec {
        obs_dim: if cfg.egocentric {
            crate::trash::nets::egocentric_dim(
                spec.n_agents,
                env_cfg.n_trash(),
                env_cfg.n_station_cells(),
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
