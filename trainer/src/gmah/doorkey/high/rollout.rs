//! The DoorKey high level's SMDP rollout: the frozen low level acting on the current subgoal,
//! the scheduler closing segments (achieved, interval, adaptive trigger, episode end), and each
//! closed segment turned into one PPO row with its GAE advantage (see [`super`]).

use super::*;
use crate::algos::ppo::FlatPolicy;
use crate::core::dist::{kl_rows, sample_row};
use crate::core::gae::{gae, GaeInput};
use crate::error::Result;
use crate::gmah::scheduler::{adaptive_fires, SwitchReason};
use crate::harness::logger::EpisodeWindow;
use crate::pool::EnvPool;
use crate::rollout::{forward_host, values_host, Rollout, Timing};
use gmah_env::{Action, ParallelEnv, StepInfo};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

struct Closed {
    env: usize,
    seg: OpenSegment,
    discount: f32,
    terminal: bool,
    cut: bool,
    /// Raw observation to bootstrap from.
    next_obs: Vec<f32>,
}

/// One high-level rollout of `n_steps` env steps per env; returns the SMDP batch.
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
pub(super) fn collect_high<E: ParallelEnv>(
    pool: &mut EnvPool<E>,
    high: &mut FlatPolicy,
    frozen: &Frozen,
    state: &mut HighEnvState,
    cfg: &HighConfig,
    rng: &mut ChaCha8Rng,
    window: &mut EpisodeWindow,
    counts: &mut SwitchCounts,
    timing: &mut Timing,
) -> Result<Rollout> {
    let p = &cfg.ppo;
    let (n, d) = (pool.len(), pool.obs_dim);
    let low = &frozen.low;
    let na = low.net.spec.n_actions;
    let ng = high.net.spec.n_actions;
    let wl = low.net.input_dim();
    let wh = high.net.input_dim();
    let mut low_in = vec![0.0; n * wl];
    let mut scratch = vec![0.0; d.max(na).max(ng)];
    let mut actions: Vec<Action> = vec![0; n];
    let mut goals = vec![0usize; n];
    let mut closed: Vec<Closed> = Vec::new();
    let mut hrow = vec![0.0; wh];
    for _t in 0..p.n_steps {
        // 1. High-level decisions where needed.
        let need: Vec<usize> = (0..n)
            .filter(|&e| state.scheds[e].pending().is_some())
            .collect();
        // A decision at an episode's first step is the `initial` one.
        counts.initial += need.iter().filter(|&&e| pool.episode_len(e) == 0).count() as u64;
        if !need.is_empty() {
            let mut rows = Vec::with_capacity(need.len() * wh);
            let obs: Vec<f32> = need
                .iter()
                .flat_map(|&e| pool.obs_of(e, 0).to_vec())
                .collect();
            if let Some(nm) = high.norm.as_mut() {
                nm.update(&obs);
            }
            for o in obs.chunks_exact(d) {
                high.normalize_into(o, &mut hrow);
                rows.extend_from_slice(&hrow);
            }
            let t0 = Instant::now();
            let (logits, values) = forward_host(&high.net, &rows, need.len())?;
            timing.forward += t0.elapsed().as_secs_f64();
            for (j, &e) in need.iter().enumerate() {
                let (g, lp) = sample_row(&logits[j * ng..(j + 1) * ng], &mut scratch[..ng], rng);
                state.scheds[e].assign(g);
                state.open[e] = Some(OpenSegment {
                    row: rows[j * wh..(j + 1) * wh].to_vec(),
                    goal: g,
                    log_prob: lp,
                    value: values[j],
                    reward: 0.0,
                    steps: 0,
                });
            }
        }
        for e in 0..n {
            goals[e] = state.scheds[e].goal.unwrap_or(0);
        }
        // 2. Low-level actions under the active subgoals.
        let t0 = Instant::now();
        low_rows(low, &pool.obs, &goals, d, &mut low_in, &mut scratch);
        let (logits, _) = forward_host(&low.net, &low_in, n)?;
        timing.forward += t0.elapsed().as_secs_f64();
        for e in 0..n {
            actions[e] =
                sample_row(&logits[e * na..(e + 1) * na], &mut scratch[..na], rng).0 as Action;
        }
        let prev_obs = pool.obs.clone();
        let t0 = Instant::now();
        pool.step(&actions)?;
        timing.env += t0.elapsed().as_secs_f64();
        window.extend(&pool.finished);
        // 3. The adaptive trigger: cosine of consecutive features, then KL of pi_h.
        let mut fired = vec![false; n];
        if let (true, Some(ae)) = (cfg.scheduler.adaptive, &frozen.trigger) {
            let t0 = Instant::now();
            let mut both = low_normalised(low, &prev_obs, d);
            both.extend(low_normalised(low, &pool.next_obs, d));
            let phi = ae.encode_host(&both, 2 * n)?;
            let f = ae.features;
            let cand: Vec<usize> = (0..n)
                .filter(|&e| {
                    crate::gmah::scheduler::cosine(
                        &phi[e * f..(e + 1) * f],
                        &phi[(n + e) * f..(n + e + 1) * f],
                    ) < cfg.trigger.thresholds.eps1
                })
                .collect();
            counts.cosine_fired += cand.len() as u64;
            if !cand.is_empty() {
                let mut rows = Vec::with_capacity(2 * cand.len() * wh);
                for src in [&prev_obs, &pool.next_obs] {
                    for &e in &cand {
                        let o = &src[e * d..(e + 1) * d];
                        high.normalize_into(o, &mut hrow);
                        rows.extend_from_slice(&hrow);
                    }
                }
                let (hl, _) = forward_host(&high.net, &rows, 2 * cand.len())?;
                let m = cand.len();
                for (j, &e) in cand.iter().enumerate() {
                    let pt = &hl[j * ng..(j + 1) * ng];
                    let pn = &hl[(m + j) * ng..(m + j + 1) * ng];
                    let th = &cfg.trigger.thresholds;
                    // Stage 1 already passed for candidates; `adaptive_fires` re-checks it.
                    let (a, b) = (&phi[e * f..(e + 1) * f], &phi[(n + e) * f..(n + e + 1) * f]);
                    fired[e] = adaptive_fires(th, a, b, || kl_rows(pt, pn));
                    counts.kl_fired += fired[e] as u64;
                }
            }
            timing.other += t0.elapsed().as_secs_f64();
        }
        // 4. Scheduling: close segments that end here.
        for e in 0..n {
            let st = pool.status[e];
            if let Some(seg) = state.open[e].as_mut() {
                seg.reward += pool.rewards[e];
                seg.steps += 1;
            }
            let reason =
                state.scheds[e].after_step(&cfg.scheduler, pool.infos[e].achieved(), fired[e]);
            if reason.is_none() && !st.done() {
                continue;
            }
            match reason {
                _ if st.done() => counts.episode_end += 1,
                Some(SwitchReason::Achieved) => counts.achieved += 1,
                Some(SwitchReason::Interval) => counts.interval += 1,
                Some(SwitchReason::Adaptive) => counts.adaptive += 1,
                // `after_step` never returns `Initial`; initial decisions are counted above.
                Some(SwitchReason::Initial) | None => {}
            }
            state.scheds[e].reset();
            if let Some(seg) = state.open[e].take() {
                closed.push(Closed {
                    env: e,
                    discount: p.gamma.powi(seg.steps as i32),
                    seg,
                    terminal: st.terminated,
                    cut: st.done(),
                    next_obs: pool.next_obs[e * d..(e + 1) * d].to_vec(),
                });
            }
        }
    }
    // Bootstrap values of every transition's next observation, then GAE per env stream.
    let m = closed.len();
    let mut ro = Rollout {
        input_dim: wh,
        ..Default::default()
    };
    if m == 0 {
        return Ok(ro);
    }
    let mut rows = Vec::with_capacity(m * wh);
    for c in &closed {
        high.normalize_into(&c.next_obs, &mut hrow);
        rows.extend_from_slice(&hrow);
    }
    let next_v = values_host(&high.net, &rows, m)?;
    let mut by_env: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (k, c) in closed.iter().enumerate() {
        by_env[c.env].push(k);
    }
    for stream in by_env.iter().filter(|s| !s.is_empty()) {
        let pick_f = |f: &dyn Fn(&Closed) -> f32| {
            stream.iter().map(|&k| f(&closed[k])).collect::<Vec<f32>>()
        };
        let rewards = pick_f(&|c| c.seg.reward);
        let values = pick_f(&|c| c.seg.value);
        let discounts = pick_f(&|c| c.discount);
        let nv: Vec<f32> = stream.iter().map(|&k| next_v[k]).collect();
        let terminal: Vec<bool> = stream.iter().map(|&k| closed[k].terminal).collect();
        let cut: Vec<bool> = stream.iter().map(|&k| closed[k].cut).collect();
        let mut adv = vec![0.0; stream.len()];
        let mut ret = vec![0.0; stream.len()];
        gae(
            &GaeInput {
                n_envs: 1,
                rewards: &rewards,
                values: &values,
                next_values: &nv,
                terminal: &terminal,
                cut: &cut,
                discounts: &discounts,
            },
            p.gae_lambda,
            &mut adv,
            &mut ret,
        );
        for (j, &k) in stream.iter().enumerate() {
            let c = &closed[k];
            ro.inputs.extend_from_slice(&c.seg.row);
            ro.actions.push(c.seg.goal as u32);
            ro.log_probs.push(c.seg.log_prob);
            ro.values.push(c.seg.value);
            ro.rewards.push(c.seg.reward);
            ro.advantages.push(adv[j]);
            ro.returns.push(ret[j]);
        }
    }
    Ok(ro)
}
