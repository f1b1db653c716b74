//! The batched GMAH team the training stages run: many Trash-Grid episodes stepped together,
//! each agent's subgoal managed by the shared [`SubgoalScheduler`] (achieved / C steps /
//! adaptive trigger), subgoals chosen from the high-level network's outputs, actions from the
//! frozen low level. Every step is recorded ([`StepRecord`]) so the high level can build SMDP
//! transitions and the mixer joint per-step transitions from the same data.
//!
//! Per step and agent, in this order: (1) if the agent needs a subgoal, choose it from the
//! high-level outputs on `o_t`; (2) the low level acts on `(o_t, g)`; (3) the env steps;
//! (4) the high level is evaluated on `o_{t+1}`; (5) the scheduler decides whether the subgoal
//! ends (achieved, interval, adaptive: `cos(phi(o_t), phi(o_{t+1})) < eps1` and
//! `KL(pi_h(o_t) || pi_h(o_{t+1})) > eps2`). An env episode ending closes every segment.
//! This is the same composition as [`crate::gmah::trash::deploy::TeamEvaluator`], batched.

use std::time::Instant;

use gmah_env::trash_grid::{TrashGrid, N_SUBGOALS};
use gmah_env::{Action, ParallelEnv, Status, StepInfo};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::core::dist::{argmax_row, kl_rows, sample_row, sample_tempered};
use crate::envs::trash::eval::TeamEpisode;
use crate::error::Result;
use crate::gmah::scheduler::{
    adaptive_fires, AdaptiveThresholds, SchedulerConfig, SubgoalScheduler, SwitchReason,
};
use crate::gmah::trash::nets::{AgentNets, SlotKinds};
use crate::gmah::trigger::Autoencoder;
use crate::rollout::Timing;

/// How subgoals are chosen at decision points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DecisionMode {
    /// Sample from `softmax(outputs)` (PPO training).
    Sample,
    /// `argmax` of the outputs (evaluation; the goal values after mixing).
    Greedy,
    /// Uniformly random with probability eps, else argmax (mixer data collection).
    EpsGreedy(f32),
    /// Uniformly random (trigger pre-training data).
    Uniform,
}

/// One joint step of one env.
#[derive(Debug, Clone)]
pub struct StepRecord {
    pub env: usize,
    /// High-level input rows on `o_t`, `[agent][input]`.
    pub rows: Vec<f32>,
    /// High-level input rows on `o_{t+1}`.
    pub next_rows: Vec<f32>,
    /// Global state `s_t` and `s_{t+1}`.
    pub state: Vec<f32>,
    pub next_state: Vec<f32>,
    /// Subgoal active during the step, per agent.
    pub goals: Vec<usize>,
    /// Per agent: a decision was made on `o_t`: (log-prob, value) under the high level.
    pub decided: Vec<Option<(f32, f32)>>,
    /// Per agent: the feasibility mask the decision on `o_t` was taken under (`0b1111` when
    /// the team does not mask).
    pub feasible: Vec<u8>,
    /// Per agent: the feasibility mask on `o_{t+1}` (empty when the team does not mask).
    pub next_feasible: Vec<u8>,
    /// Value of `o_{t+1}` under the high level, per agent.
    pub next_values: Vec<f32>,
    pub rewards: Vec<f32>,
    pub achieved: Vec<u8>,
    /// Per agent: the segment ended after this step (scheduler switch or episode end).
    pub closed: Vec<bool>,
    pub status: Status,
}

/// What the scheduler did, counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SwitchCounts {
    pub initial: u64,
    pub achieved: u64,
    pub interval: u64,
    pub adaptive: u64,
    /// Stage-1 (cosine) firings.
    pub cosine_fired: u64,
}

impl SwitchCounts {
    pub fn add(&mut self, o: &SwitchCounts) {
        self.initial += o.initial;
        self.achieved += o.achieved;
        self.interval += o.interval;
        self.adaptive += o.adaptive;
        self.cosine_fired += o.cosine_fired;
    }
}

/// The frozen and trained pieces a batch of episodes runs with.
pub struct Team<'a> {
    pub low: &'a AgentNets,
    /// Argmax low-level actions instead of sampling.
    pub low_greedy: bool,
    /// High-level network (its `norm` must be the low level's normaliser).
    pub high: &'a AgentNets,
    pub trigger: Option<&'a Autoencoder>,
    pub thresholds: AdaptiveThresholds,
    pub sched: SchedulerConfig,
    /// Temperature of the sampled low-level actions (1: as trained).
    pub low_temperature: f32,
    /// Choose only among the feasible subgoals ([`crate::envs::trash::feasible_goals`]).
    pub mask: bool,
    /// Record every step (training) or only count outcomes (evaluation).
    pub record: bool,
}

/// Chooses a subgoal from `logits` (length 4) among the `feasible` ones (bit g: subgoal g;
/// `0b1111` or 0: all). Random choices are uniform over the feasible subgoals; the log-prob
/// is that of the masked distribution.
pub fn choose(
    logits: &[f32],
    feasible: u8,
    mode: DecisionMode,
    rng: &mut ChaCha8Rng,
) -> (usize, f32) {
    let mut s = [0.0f32; N_SUBGOALS];
    let l = crate::envs::trash::masked(logits, feasible);
    let uniform = |rng: &mut ChaCha8Rng| {
        let all = feasible == 0 || feasible == 0b1111;
        if all {
            rng.gen_range(0..logits.len())
        } else {
            let opts: Vec<usize> = (0..N_SUBGOALS)
                .filter(|g| feasible & (1 << g) != 0)
                .collect();
            opts[rng.gen_range(0..opts.len())]
        }
    };
    match mode {
        DecisionMode::Sample => sample_row(&l, &mut s, rng),
        DecisionMode::Greedy => (argmax_row(&l), 0.0),
        DecisionMode::EpsGreedy(eps) => {
            if rng.gen::<f32>() < eps {
                (uniform(rng), 0.0)
            } else {
                (argmax_row(&l), 0.0)
            }
        }
        DecisionMode::Uniform => (uniform(rng), 0.0),
    }
}

impl Team<'_> {
    /// Plays one episode in each env (env `e` reset with `seeds[e]`).
    pub fn run(
        &self,
        envs: &mut [TrashGrid],
        seeds: &[u64],
        mode: DecisionMode,
        rng: &mut ChaCha8Rng,
        timing: &mut Timing,
    ) -> Result<(Vec<StepRecord>, Vec<TeamEpisode>, SwitchCounts)> {
        let n_envs = envs.len();
        let spec = envs[0].spec();
        let (na, d, sd) = (spec.n_agents, spec.observation_dim, spec.state_dim);
        let n_act = spec.n_actions;
        let wh = self.high.input_dim();
        let wl = self.low.input_dim();
        for (env, &s) in envs.iter_mut().zip(seeds) {
            env.reset_in_place(s);
        }
        // Each episode's slot kinds (which slots started big), from the env itself.
        let kinds: Vec<SlotKinds> = envs.iter().map(SlotKinds::from_env).collect();
        let mut scheds = vec![SubgoalScheduler::new(); n_envs * na];
        let mut running = vec![true; n_envs];
        let mut eps: Vec<TeamEpisode> = vec![TeamEpisode::default(); n_envs];
        let mut records = Vec::new();
        let mut counts = SwitchCounts::default();
        let mut obs = vec![0.0f32; d];
        let mut scratch = vec![0.0f32; d.max(n_act)];
        let mut row = vec![0.0f32; wh.max(wl)];
        let mut rewards = vec![0.0f32; na];
        let mut infos = vec![Default::default(); na];
        let mut actions: Vec<Action> = vec![0; na];
        let agents_all: Vec<usize> = (0..n_envs * na).map(|k| k % na).collect();
        // The networks do not change during a run: host copies for every forward.
        let (mut high, mut low) = (self.high.host()?, self.low.host()?);
        // High-level rows, outputs and trigger features of the current observations.
        let mut cur_rows = vec![0.0f32; n_envs * na * wh];
        let fd = self.low.spec.obs_dim;
        let mut cur_norm = vec![0.0f32; n_envs * na * fd];
        let fill = |envs: &[TrashGrid],
                    kinds: &[SlotKinds],
                    rows: &mut [f32],
                    normed: &mut [f32],
                    obs: &mut [f32],
                    scratch: &mut [f32],
                    row: &mut [f32]| {
            for (e, env) in envs.iter().enumerate().take(n_envs) {
                for ag in 0..na {
                    let k = e * na + ag;
                    env.write_observation(ag, obs);
                    self.high
                        .write_row(obs, &kinds[e], None, ag, &mut row[..wh], scratch);
                    rows[k * wh..(k + 1) * wh].copy_from_slice(&row[..wh]);
                    self.low
                        .normalized_features(obs, &kinds[e], &mut normed[k * fd..(k + 1) * fd]);
                }
            }
        };
        fill(
            envs,
            &kinds,
            &mut cur_rows,
            &mut cur_norm,
            &mut obs,
            &mut scratch,
            &mut row,
        );
        let t0 = Instant::now();
        let (mut cur_logits, mut cur_values) = high.forward(&cur_rows, &agents_all);
        let mut cur_phi = match self.trigger {
            Some(ae) if self.sched.adaptive => ae.encode_host(&cur_norm, n_envs * na)?,
            _ => Vec::new(),
        };
        timing.forward += t0.elapsed().as_secs_f64();
        let f = self.trigger.map_or(0, |ae| ae.features);
        let mut state = vec![0.0f32; sd];
        while running.iter().any(|&r| r) {
            // (1) decisions.
            let mut decided: Vec<Option<(f32, f32)>> = vec![None; n_envs * na];
            let mut feasible = vec![0b1111u8; n_envs * na];
            for e in (0..n_envs).filter(|&e| running[e]) {
                for ag in 0..na {
                    let k = e * na + ag;
                    if scheds[k].pending().is_some() {
                        counts.initial += 1;
                        if self.mask {
                            feasible[k] = crate::envs::trash::feasible_goals(&envs[e], ag);
                        }
                        let logits = &cur_logits[k * N_SUBGOALS..(k + 1) * N_SUBGOALS];
                        let (g, lp) = choose(logits, feasible[k], mode, rng);
                        scheds[k].assign(g);
                        decided[k] = Some((lp, cur_values[k]));
                    }
                }
            }
            // (2) low-level actions for all running agents.
            let live: Vec<usize> = (0..n_envs * na).filter(|&k| running[k / na]).collect();
            let mut lr = Vec::with_capacity(live.len() * wl);
            let mut la = Vec::with_capacity(live.len());
            // The env's action mask per live agent, from the same observation (0b11_1111: all).
            let mut allowed = vec![0b11_1111u8; live.len()];
            for (j, &k) in live.iter().enumerate() {
                let (e, ag) = (k / na, k % na);
                envs[e].write_observation(ag, &mut obs);
                if self.low.spec.action_mask {
                    allowed[j] = crate::envs::trash::action_mask_from_observation(
                        &obs,
                        na,
                        self.low.spec.env_trash,
                        envs[e].config().capacity,
                    );
                }
                let g = scheds[k].goal.expect("assigned above");
                self.low
                    .write_row(&obs, &kinds[e], Some(g), ag, &mut row[..wl], &mut scratch);
                lr.extend_from_slice(&row[..wl]);
                la.push(ag);
            }
            let t0 = Instant::now();
            let (ll, _) = low.forward(&lr, &la);
            timing.forward += t0.elapsed().as_secs_f64();
            let mut acts = vec![0 as Action; n_envs * na];
            let mut lg = vec![0.0f32; n_act];
            for (j, &k) in live.iter().enumerate() {
                lg.copy_from_slice(&ll[j * n_act..(j + 1) * n_act]);
                if self.low.spec.action_mask {
                    crate::envs::trash::mask_in_place(&mut lg, allowed[j]);
                }
                let lg = &lg[..];
                acts[k] = if self.low_greedy {
                    argmax_row(lg) as Action
                } else {
                    sample_tempered(lg, self.low_temperature, &mut scratch[..n_act], rng).0
                        as Action
                };
            }
            // (3) env steps.
            let mut stepped = Vec::new();
            for e in (0..n_envs).filter(|&e| running[e]) {
                if self.record {
                    envs[e].write_state(&mut state);
                }
                actions.copy_from_slice(&acts[e * na..(e + 1) * na]);
                let t0 = Instant::now();
                let st = envs[e].step_in_place(&actions, &mut rewards, &mut infos)?;
                timing.env += t0.elapsed().as_secs_f64();
                let ep = &mut eps[e];
                ep.length += 1;
                ep.team_return += rewards.iter().sum::<f32>() as f64;
                for inf in &infos[..na] {
                    ep.delivered += u32::from(inf.delivered);
                    ep.collisions += u32::from(inf.collided);
                }
                ep.cleared = st.terminated;
                stepped.push((
                    e,
                    st,
                    rewards.clone(),
                    infos.iter().map(|i| i.achieved()).collect::<Vec<u8>>(),
                    if self.record {
                        state.clone()
                    } else {
                        Vec::new()
                    },
                ));
            }
            // (4) high level on the new observations.
            let prev_rows = std::mem::take(&mut cur_rows);
            let prev_logits = std::mem::take(&mut cur_logits);
            let prev_phi = std::mem::take(&mut cur_phi);
            cur_rows = vec![0.0f32; n_envs * na * wh];
            fill(
                envs,
                &kinds,
                &mut cur_rows,
                &mut cur_norm,
                &mut obs,
                &mut scratch,
                &mut row,
            );
            let t0 = Instant::now();
            let (nl, nv) = high.forward(&cur_rows, &agents_all);
            cur_logits = nl;
            cur_values = nv;
            if let (Some(ae), true) = (self.trigger, self.sched.adaptive) {
                cur_phi = ae.encode_host(&cur_norm, n_envs * na)?;
            }
            timing.forward += t0.elapsed().as_secs_f64();
            // (5) scheduling.
            for (e, st, rw, bits, s_t) in stepped {
                let mut goals = vec![0usize; na];
                let mut closed = vec![false; na];
                for ag in 0..na {
                    let k = e * na + ag;
                    goals[ag] = scheds[k].goal.expect("assigned");
                    let fired = match (self.trigger, self.sched.adaptive) {
                        (Some(_), true) => {
                            let (a, b) =
                                (&prev_phi[k * f..(k + 1) * f], &cur_phi[k * f..(k + 1) * f]);
                            let cos_low =
                                crate::gmah::scheduler::cosine(a, b) < self.thresholds.eps1;
                            if cos_low {
                                counts.cosine_fired += 1;
                            }
                            adaptive_fires(&self.thresholds, a, b, || {
                                kl_rows(
                                    &prev_logits[k * N_SUBGOALS..(k + 1) * N_SUBGOALS],
                                    &cur_logits[k * N_SUBGOALS..(k + 1) * N_SUBGOALS],
                                )
                            })
                        }
                        _ => false,
                    };
                    let reason = scheds[k].after_step(&self.sched, bits[ag], fired);
                    match reason {
                        Some(SwitchReason::Achieved) => counts.achieved += 1,
                        Some(SwitchReason::Interval) => counts.interval += 1,
                        Some(SwitchReason::Adaptive) => counts.adaptive += 1,
                        _ => {}
                    }
                    closed[ag] = st.done() || reason.is_some();
                }
                // Reported switches: clear the goal so step (1) decides again.
                for (ag, &c) in closed.iter().enumerate() {
                    if c {
                        scheds[e * na + ag].reset();
                    }
                }
                if st.done() {
                    running[e] = false;
                }
                if self.record {
                    let mut ns = vec![0.0f32; sd];
                    envs[e].write_state(&mut ns);
                    records.push(StepRecord {
                        env: e,
                        rows: prev_rows[e * na * wh..(e + 1) * na * wh].to_vec(),
                        next_rows: cur_rows[e * na * wh..(e + 1) * na * wh].to_vec(),
                        state: s_t,
                        next_state: ns,
                        goals,
                        decided: decided[e * na..(e + 1) * na].to_vec(),
                        feasible: feasible[e * na..(e + 1) * na].to_vec(),
                        next_feasible: if self.mask {
                            (0..na)
                                .map(|ag| crate::envs::trash::feasible_goals(&envs[e], ag))
                                .collect()
                        } else {
                            Vec::new()
                        },
                        next_values: cur_values[e * na..(e + 1) * na].to_vec(),
                        rewards: rw,
                        achieved: bits,
                        closed,
                        status: st,
                    });
                }
            }
        }
        Ok((records, eps, counts))
    }
}
