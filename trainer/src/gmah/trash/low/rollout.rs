//! Stage 1's rollout: every (env, agent) stream playing its own subgoal with the intrinsic
//! reward, collision and step costs, cuts of impossible or over-long sub-episodes, and HER copies
//! of the failed ones (see [`super`] for the rules), turned into GAE-ready rows.

use super::*;
use crate::core::dist::{log_softmax_row, sample_row};
use crate::core::gae::{gae, GaeInput};
use crate::core::rng::derive;
use crate::envs::trash::{action_mask_from_observation, feasible_goals, mask_in_place};
use crate::error::Result;
use crate::gmah::her::relabel_failed;
use crate::gmah::trash::nets::{AgentNets, SlotKinds};
use crate::pool::Episode;
use crate::rollout::{Rollout, Timing};
use gmah_env::trash_grid::{TrashGrid, N_SUBGOALS};
use gmah_env::{Action, ParallelEnv, StepInfo};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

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
    let mut host = nets.host()?;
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
        let (logits, values) = host.forward(&step_rows, &step_agents);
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
            let (_, v) = host.forward(&br, &ba);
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
        let (logits, values) = host.forward(&h.inputs, &h.agent);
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
