//! GMAH's goal-conditioned low level `pi_l(a | o, g)` (SPEC §3.1), read top to bottom: config,
//! rollout with intrinsic rewards, HER relabelling, PPO update, training loop.
//!
//! - Input `[normalised obs | one_hot(g)]`; separate actor and critic (PPO's networks).
//! - Every env episode starts with a subgoal drawn uniformly. When it is achieved the agent gets
//!   the intrinsic reward `1 - beta * t / T_M` (t = the env's step count, T_M its horizon), the
//!   sub-episode ends for bootstrapping (terminal), and a new subgoal is drawn uniformly while the
//!   env episode continues. An env termination (DoorKey: toggling the box) is terminal with
//!   reward 0 unless it achieved the subgoal; a truncation bootstraps from `V(final obs, g)`.
//! - HER ("Flexible Update Intervals"): a sub-episode that ends without its subgoal (at the end of
//!   the env episode) is copied once per other subgoal g' it achieved, up to g''s first
//!   achievement, relabelled with g' (reward and termination there); log-probs and values of the
//!   copies are recomputed under g' with the pre-update network, so PPO's ratio is correct for
//!   the relabelled goal. Sub-episodes that began in an earlier rollout are relabelled from the
//!   start of this rollout. `her = false` switches it off.
//! - Logged "episodes" are sub-episodes: return = intrinsic return, success = subgoal achieved.

use std::path::Path;
use std::time::Instant;

use gmah_env::{Action, ParallelEnv, StepInfo};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::algos::ppo::{
    flat_spec, open_stage, update_loop, FlatPolicy, FlatState, Level, LevelState, PpoConfig,
};
use crate::core::dist::sample_row;
use crate::core::gae::{gae, GaeInput};
use crate::core::nn::PolicySpec;
use crate::core::rng::derive;
use crate::error::{Result, TrainerError};
use crate::gmah::her::intrinsic_reward;
use crate::harness::checkpoint::{Meta, RunDir};
use crate::harness::{Extra, RunOpts, RunSummary};
use crate::pool::{EnvPool, Episode};
use crate::rollout::{forward_host, values_host, Rollout, Timing};

/// Low-level hyper-parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LowConfig {
    /// PPO settings. Defaults are SPEC §3.1's: 2 x 64, lr 1e-3 linearly decayed, gamma 0.99,
    /// lambda 0.95, clip 0.1, 10 epochs, minibatch 64 (32 minibatches of a 2048 batch),
    /// entropy 0.01, grad-norm 0.5, advantage and observation normalisation, orthogonal init.
    pub ppo: PpoConfig,
    /// Time decay of the intrinsic reward (paper: beta = 0.5).
    pub beta: f32,
    /// HER relabelling of failed sub-episodes (paper: on).
    pub her: bool,
}

impl Default for LowConfig {
    fn default() -> Self {
        LowConfig {
            ppo: PpoConfig {
                total_frames: 1_000_000,
                n_envs: 16,
                n_steps: 128,
                lr: 1e-3,
                clip_coef: 0.1,
                epochs: 10,
                n_minibatches: 32,
                ..PpoConfig::default()
            },
            beta: 0.5,
            her: true,
        }
    }
}

/// A goal-conditioned policy with its (frozen at use) observation normaliser: a flat policy
/// whose input carries the subgoal one-hot.
pub type GoalPolicy = FlatPolicy;

/// Loads the low level of a run folder.
pub fn load_low(run: &RunDir) -> Result<(GoalPolicy, Meta)> {
    let meta = run.meta_of("gmah-low", "a GMAH low level")?;
    let spec: PolicySpec = meta.extra_as("policy", run)?;
    let policy = FlatPolicy::load(run, &meta, spec)?;
    Ok((policy, meta))
}

/// A sub-episode that ended without its subgoal, for HER (steps are rollout-local).
#[derive(Debug, Clone, PartialEq)]
pub struct Failed {
    pub env: usize,
    pub start: usize,
    pub end: usize,
    /// First step at which each subgoal was achieved within the sub-episode.
    pub first: Vec<Option<usize>>,
}

/// HER copies, before log-probs, values and advantages are computed under the new goals.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Relabelled {
    /// `[rows, input_dim]`: the original input rows with the goal one-hot replaced.
    pub rows: Vec<f32>,
    pub actions: Vec<u32>,
    pub rewards: Vec<f32>,
    pub terminal: Vec<bool>,
    /// `(offset, len)` of each relabelled sub-episode in the rows above.
    pub segments: Vec<(usize, usize)>,
}

/// For each failed sub-episode and each other subgoal `g'` first achieved at step `k` inside
/// it: a copy of steps `start..=k` with goal `g'`, reward `1 - beta * t_k / T_M` and
/// termination at `k`. `ro` is time-major over `n_envs`; `env_t` the env step count per row.
#[allow(clippy::too_many_arguments)]
pub fn her_relabel(
    failed: &[Failed],
    ro: &Rollout,
    env_t: &[u32],
    n_envs: usize,
    obs_dim: usize,
    n_goals: usize,
    beta: f32,
    horizon: u32,
) -> Relabelled {
    let w = ro.input_dim;
    let (n, d) = (n_envs, obs_dim);
    let mut out = Relabelled::default();
    for f in failed {
        for (g, k) in f.first.iter().enumerate() {
            let Some(k) = *k else { continue };
            if k < f.start || k > f.end {
                continue;
            }
            let off = out.actions.len();
            for t in f.start..=k {
                let i = t * n + f.env;
                let base = out.rows.len();
                out.rows.extend_from_slice(&ro.inputs[i * w..(i + 1) * w]);
                let row = &mut out.rows[base..base + w];
                row[d..d + n_goals].iter_mut().for_each(|x| *x = 0.0);
                row[d + g] = 1.0;
                out.actions.push(ro.actions[i]);
                let hit = t == k;
                out.rewards.push(if hit {
                    intrinsic_reward(beta, env_t[i], horizon)
                } else {
                    0.0
                });
                out.terminal.push(hit);
            }
            out.segments.push((off, k + 1 - f.start));
        }
    }
    out
}

/// Per-env low-level state that survives rollouts (and checkpoints).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LowEnvState {
    pub goals: Vec<usize>,
}

/// The rollout, its HER copies appended; returns the rollout and the finished sub-episodes.
// Indexes several parallel per-env buffers at once: explicit indices read clearer here.
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
fn collect_low<E: ParallelEnv>(
    pool: &mut EnvPool<E>,
    policy: &mut GoalPolicy,
    goals: &mut [usize],
    cfg: &LowConfig,
    rng: &mut ChaCha8Rng,
    horizon: u32,
    timing: &mut Timing,
) -> Result<(Rollout, Vec<Episode>, [u64; 2])> {
    let n = pool.len();
    let d = pool.obs_dim;
    let ng = policy.net.spec.n_goals;
    let na = policy.net.spec.n_actions;
    let w = policy.net.input_dim();
    let steps = cfg.ppo.n_steps;
    let rows_total = steps * n;
    let mut ro = Rollout::zeroed(rows_total, w);
    let mut next_values = vec![0.0; rows_total];
    let mut terminal = vec![false; rows_total];
    let mut cut = vec![false; rows_total];
    let mut env_t = vec![0u32; rows_total]; // the env's step count after each step
    let mut scratch = vec![0.0; d.max(na)];
    let mut actions: Vec<Action> = vec![0; n];
    let mut seg_start = vec![0usize; n];
    let mut first: Vec<Vec<Option<usize>>> = vec![vec![None; ng]; n];
    let mut failed = Vec::new();
    let mut finished = Vec::new();
    let mut row = vec![0.0; w];
    let mut her_counts = [0u64; 2];
    for t in 0..steps {
        if let Some(nm) = policy.norm.as_mut() {
            nm.update(&pool.obs);
        }
        for e in 0..n {
            let r = &mut ro.inputs[(t * n + e) * w..(t * n + e + 1) * w];
            policy.write_row(pool.obs_of(e, 0), Some(goals[e]), r, &mut scratch);
        }
        let t0 = Instant::now();
        let (logits, values) =
            forward_host(&policy.net, &ro.inputs[t * n * w..(t + 1) * n * w], n)?;
        timing.forward += t0.elapsed().as_secs_f64();
        for e in 0..n {
            let (a, lp) = sample_row(&logits[e * na..(e + 1) * na], &mut scratch[..na], rng);
            actions[e] = a as Action;
            ro.actions[t * n + e] = a as u32;
            ro.log_probs[t * n + e] = lp;
            ro.values[t * n + e] = values[e];
            env_t[t * n + e] = pool.episode_len(e) + 1;
        }
        let t0 = Instant::now();
        pool.step(&actions)?;
        timing.env += t0.elapsed().as_secs_f64();
        for e in 0..n {
            let i = t * n + e;
            let st = pool.status[e];
            let bits = pool.infos[e].achieved();
            for (g, f) in first[e].iter_mut().enumerate() {
                if f.is_none() && bits & (1 << g) != 0 {
                    *f = Some(t);
                }
            }
            let hit = bits & (1 << goals[e]) != 0;
            let r = if hit {
                intrinsic_reward(cfg.beta, env_t[i], horizon)
            } else {
                0.0
            };
            ro.rewards[i] = r;
            terminal[i] = hit || st.terminated;
            cut[i] = terminal[i] || st.truncated;
            if st.truncated && !terminal[i] {
                let fo = &pool.next_obs[e * d..(e + 1) * d];
                policy.write_row(fo, Some(goals[e]), &mut row, &mut scratch);
                next_values[i] = values_host(&policy.net, &row, 1)?[0];
            }
            if cut[i] {
                finished.push(Episode {
                    env: e,
                    ret: r,
                    len: (t + 1 - seg_start[e]) as u32,
                    success: hit,
                });
                if !hit && cfg.her {
                    failed.push(Failed {
                        env: e,
                        start: seg_start[e],
                        end: t,
                        first: first[e].clone(),
                    });
                }
                goals[e] = rng.gen_range(0..ng);
                seg_start[e] = t + 1;
                first[e].iter_mut().for_each(|f| *f = None);
            }
        }
    }
    // Bootstrap from the observations after the last step, under each env's current goal.
    let mut last_rows = vec![0.0; n * w];
    for e in 0..n {
        policy.write_row(
            pool.obs_of(e, 0),
            Some(goals[e]),
            &mut last_rows[e * w..(e + 1) * w],
            &mut scratch,
        );
    }
    let last_values = values_host(&policy.net, &last_rows, n)?;
    for t in 0..steps {
        for e in 0..n {
            let i = t * n + e;
            if !cut[i] {
                next_values[i] = if t + 1 < steps {
                    ro.values[i + n]
                } else {
                    last_values[e]
                };
            }
        }
    }
    let (gamma, lambda) = (cfg.ppo.gamma, cfg.ppo.gae_lambda);
    ro.compute_gae(n, &next_values, &terminal, &cut, gamma, lambda);

    // HER: relabelled copies of failed sub-episodes.
    let Relabelled {
        rows: h_rows,
        actions: h_actions,
        rewards: h_rewards,
        terminal: h_terminal,
        segments: h_segments,
    } = her_relabel(&failed, &ro, &env_t, n, d, ng, cfg.beta, horizon);
    her_counts[0] = h_segments.len() as u64;
    her_counts[1] = h_actions.len() as u64;
    if !h_actions.is_empty() {
        let m = h_actions.len();
        let (logits, values) = forward_host(&policy.net, &h_rows, m)?;
        let mut lps = vec![0.0; m];
        let mut lsm = vec![0.0; na];
        for j in 0..m {
            crate::core::dist::log_softmax_row(&logits[j * na..(j + 1) * na], &mut lsm);
            lps[j] = lsm[h_actions[j] as usize];
        }
        let mut adv = vec![0.0; m];
        let mut ret = vec![0.0; m];
        for &(off, len) in &h_segments {
            let seg = off..off + len;
            let nv: Vec<f32> = (off..off + len)
                .map(|j| {
                    if j + 1 < off + len {
                        values[j + 1]
                    } else {
                        0.0
                    }
                })
                .collect();
            let cutv: Vec<bool> = (0..len).map(|j| j + 1 == len).collect();
            gae(
                &GaeInput {
                    n_envs: 1,
                    rewards: &h_rewards[seg.clone()],
                    values: &values[seg.clone()],
                    next_values: &nv,
                    terminal: &h_terminal[seg.clone()],
                    cut: &cutv,
                    discounts: &vec![cfg.ppo.gamma; len],
                },
                cfg.ppo.gae_lambda,
                &mut adv[seg.clone()],
                &mut ret[seg],
            );
        }
        ro.inputs.extend_from_slice(&h_rows);
        ro.actions.extend_from_slice(&h_actions);
        ro.log_probs.extend_from_slice(&lps);
        ro.values.extend_from_slice(&values);
        ro.rewards.extend_from_slice(&h_rewards);
        ro.advantages.extend_from_slice(&adv);
        ro.returns.extend_from_slice(&ret);
    }
    Ok((ro, finished, her_counts))
}

/// What the low level keeps beside its learner.
struct LowOwn {
    /// Each env's current subgoal.
    goals: Vec<usize>,
    /// HER segments and rows added in this session (diagnostics).
    her: [u64; 2],
}

impl<E: ParallelEnv> LevelState<E> for LowOwn {
    fn extra(&self, learner: &FlatState<E>) -> serde_json::Value {
        serde_json::json!({
            "policy": learner.policy.net.spec,
            "env_state": LowEnvState { goals: self.goals.clone() },
            "her_segments_last_session": self.her[0],
            "her_rows_last_session": self.her[1],
        })
    }

    fn restore_extra(&mut self, extra: &Extra) -> Result<()> {
        let st: LowEnvState = extra.get("env_state")?;
        self.goals = st.goals;
        Ok(())
    }
}

/// Trains the low level into `out` (resuming a checkpoint there).
pub fn train<E: ParallelEnv>(
    cfg: &LowConfig,
    env_name: &str,
    make_env: &dyn Fn() -> Result<E>,
    out: &Path,
    opts: &RunOpts,
) -> Result<RunSummary> {
    let p = &cfg.ppo;
    let window = p.log_window.max(400);
    let mut run = match open_stage(out, cfg, "gmah-low", env_name, p, window, opts)? {
        Ok(run) => run,
        Err(done) => return Ok(done),
    };
    let pool = EnvPool::from_factory(make_env, p.n_envs, derive(p.seed, &[1]))?;
    let spec = pool.spec();
    if spec.n_agents != 1 || spec.n_subgoals == 0 {
        return Err(TrainerError::Config(
            "the DoorKey low level needs a single-agent env with subgoals".into(),
        ));
    }
    let policy = PolicySpec {
        n_goals: spec.n_subgoals,
        ..flat_spec(spec.observation_dim, spec.n_actions, &p.hidden)
    };
    let mut learner = FlatState::new(pool, policy, p.norm_obs, p.max_grad_norm, window, p.seed)?;
    let goals: Vec<usize> = (0..p.n_envs)
        .map(|_| learner.rng.gen_range(0..spec.n_subgoals))
        .collect();
    let own = LowOwn { goals, her: [0; 2] };
    let mut st = Level { learner, own };
    update_loop(&mut run, &mut st, p, |st, timing| {
        let (l, own) = (&mut st.learner, &mut st.own);
        let (ro, finished, her) = collect_low(
            &mut l.pool,
            &mut l.policy,
            &mut own.goals,
            cfg,
            &mut l.rng,
            spec.max_steps,
            timing,
        )?;
        l.window.extend(&finished);
        own.her[0] += her[0];
        own.her[1] += her[1];
        Ok((ro, p.batch() as u64))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn her_copies_failed_segments_up_to_each_achieved_subgoal() {
        // 2 envs x 4 steps, obs_dim 1, 3 goals: row = [obs, g0, g1, g2], obs = 10 t + env.
        let (n, steps, w) = (2, 4, 4);
        let mut ro = Rollout {
            input_dim: w,
            ..Default::default()
        };
        for t in 0..steps {
            for e in 0..n {
                ro.inputs.extend([(10 * t + e) as f32, 1.0, 0.0, 0.0]); // goal 0 everywhere
                ro.actions.push((t * n + e) as u32);
            }
        }
        let env_t: Vec<u32> = (0..steps * n).map(|i| 100 + i as u32).collect();
        // Env 1 failed goal 0 over steps 1..=3; it achieved goal 2 at step 2 and goal 1 at step 3.
        let failed = [Failed {
            env: 1,
            start: 1,
            end: 3,
            first: vec![None, Some(3), Some(2)],
        }];
        let r = her_relabel(&failed, &ro, &env_t, n, 1, 3, 0.5, 200);
        // Goal 1: steps 1, 2, 3 (rows 3, 5, 7); goal 2: steps 1, 2 (rows 3, 5).
        assert_eq!(r.segments, vec![(0, 3), (3, 2)]);
        assert_eq!(r.actions, vec![3, 5, 7, 3, 5]);
        assert_eq!(r.terminal, vec![false, false, true, false, true]);
        // Reward at the achievement: 1 - 0.5 * env_t / 200 (row 7: t = 107; row 5: t = 105).
        let want = [
            0.0,
            0.0,
            1.0 - 0.5 * 107.0 / 200.0,
            0.0,
            1.0 - 0.5 * 105.0 / 200.0,
        ];
        for (a, b) in r.rewards.iter().zip(want) {
            assert!((a - b).abs() < 1e-6);
        }
        assert_eq!(&r.rows[0..4], &[11.0, 0.0, 1.0, 0.0]);
        assert_eq!(&r.rows[16..20], &[21.0, 0.0, 0.0, 1.0]);
        // Achievements outside the segment are ignored.
        let outside = [Failed {
            env: 0,
            start: 2,
            end: 3,
            first: vec![Some(1), None, None],
        }];
        assert!(her_relabel(&outside, &ro, &env_t, n, 1, 3, 0.5, 200)
            .segments
            .is_empty());
    }
}
