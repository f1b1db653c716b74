//! The in-process team evaluator: a loaded [`super::Pipeline`] playing whole Trash-Grid
//! episodes exactly as the ROS graph does (the same per-robot and coordinator rules, the same
//! seeds), with an optional per-step trace ([`StepTrace`]).

use super::*;
use crate::core::rng::derive;
use crate::envs::trash::eval::TeamEpisode;
use crate::error::{Result, TrainerError};
use crate::gmah::scheduler::{SubgoalScheduler, SwitchReason};
use gmah_env::trash_grid::{TrashGrid, TrashGridConfig, N_SUBGOALS};
use gmah_env::{Action, ParallelEnv, StepInfo};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// One step of a traced episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepTrace {
    /// 1-based step index.
    pub t: u32,
    /// Subgoal per agent during the step.
    pub goals: Vec<usize>,
    /// Why each agent got a new subgoal at the start of this step (`None`: kept).
    pub reasons: Vec<Option<SwitchReason>>,
    pub actions: Vec<Action>,
    /// `Q_tot` of the active subgoals on the state before the step (fine-tuned pipelines).
    pub q_tot: Option<f32>,
    pub rewards: Vec<f32>,
}

/// The in-process team: the same pieces the ROS graph runs, composed with the scheduler.
pub struct TeamEvaluator<'a> {
    pub pipeline: &'a Pipeline,
    pub mode: ActMode,
}

/// An observation of an env with `k_env` trash slots as one with `k_pipe >= k_env` slots: the
/// extra slots read (0, 0, 0), exactly what a slot whose trash is gone reads (SPEC §2.1 rule
/// 2), so a pipeline trained with K1 + K2 = 10 can be evaluated on layouts with fewer trash.
pub fn pad_trash_slots(raw: &[f32], n_agents: usize, k_env: usize, k_pipe: usize) -> Vec<f32> {
    let head = 4 * n_agents + 3 * k_env;
    let mut out = Vec::with_capacity(raw.len() + 3 * (k_pipe - k_env));
    out.extend_from_slice(&raw[..head]);
    out.resize(head + 3 * (k_pipe - k_env), 0.0);
    out.extend_from_slice(&raw[head..]);
    out
}

impl<'a> TeamEvaluator<'a> {
    pub fn new(pipeline: &'a Pipeline, mode: ActMode) -> Self {
        TeamEvaluator { pipeline, mode }
    }

    /// Plays episode `episode` from `env`'s current (freshly reset) state, with the slot kinds
    /// of `env`'s episode. With `trace`, every step is recorded.
    pub fn run_episode(
        &self,
        env: &mut TrashGrid,
        episode: u64,
        mut trace: Option<&mut Vec<StepTrace>>,
    ) -> Result<TeamEpisode> {
        let p = self.pipeline;
        let n = env.n_agents();
        if n != p.low.nets.spec.n_agents {
            return Err(TrainerError::Config(format!(
                "the env has {n} agents, the pipeline {}",
                p.low.nets.spec.n_agents
            )));
        }
        let mut rngs: Vec<(ChaCha8Rng, ChaCha8Rng)> = (0..n)
            .map(|i| agent_rngs(self.mode.seed, episode, i))
            .collect();
        let mut scheds = vec![SubgoalScheduler::new(); n];
        let mut pending: Vec<Option<SwitchReason>> = vec![Some(SwitchReason::Initial); n];
        let k_env = env.trash().len();
        let k_pipe = p.low.nets.spec.env_trash;
        if k_env > k_pipe {
            return Err(TrainerError::Config(format!(
                "the env has {k_env} trash slots, the pipeline's networks read {k_pipe}: \
                 layouts with fewer trash are padded, more cannot be read"
            )));
        }
        let kinds = SlotKinds::from_env(env);
        let observe = |env: &TrashGrid| -> Vec<Vec<f32>> {
            let raw = env.observations();
            if k_env == k_pipe {
                raw
            } else {
                raw.iter()
                    .map(|o| pad_trash_slots(o, n, k_env, k_pipe))
                    .collect()
            }
        };
        let mut obs: Vec<Vec<f32>> = observe(env);
        let mut q: Vec<[f32; N_SUBGOALS]> = (0..n)
            .map(|i| p.high.goal_values(i, &obs[i], &kinds))
            .collect::<Result<_>>()?;
        let mut phi: Vec<Vec<f32>> = match (&p.trigger, p.sched.adaptive) {
            (Some(_), true) => (0..n)
                .map(|i| p.phi(&obs[i], &kinds))
                .collect::<Result<_>>()?,
            _ => Vec::new(),
        };
        let mut ep = TeamEpisode::default();
        let mut rewards = vec![0.0f32; n];
        let mut infos = vec![Default::default(); n];
        let mut actions: Vec<Action> = vec![0; n];
        while env.is_running() {
            let mut reasons = vec![None; n];
            for i in 0..n {
                if scheds[i].goal.is_none() {
                    let rng = self.mode.high_sampled.then_some(&mut rngs[i].0);
                    let g = p.choose_subgoal(&obs[i], &kinds, &q[i], rng);
                    scheds[i].assign(g);
                    reasons[i] = pending[i].take().or(Some(SwitchReason::Initial));
                }
            }
            let goals: Vec<usize> = scheds
                .iter()
                .map(|s| s.goal.expect("assigned above"))
                .collect();
            for i in 0..n {
                actions[i] = if self.mode.low_sampled {
                    p.low.sample(i, &obs[i], &kinds, goals[i], &mut rngs[i].1)?
                } else {
                    p.low.act(i, &obs[i], &kinds, goals[i])?
                };
            }
            let q_tot = match trace.is_some() {
                true => {
                    let qs: Vec<f32> = (0..n).map(|i| q[i][goals[i]]).collect();
                    p.q_tot(&env.state(), &qs).transpose()?
                }
                false => None,
            };
            let st = env.step_in_place(&actions, &mut rewards, &mut infos)?;
            ep.length += 1;
            ep.team_return += rewards.iter().sum::<f32>() as f64;
            for inf in &infos[..n] {
                let inf: &gmah_env::trash_grid::TrashInfo = inf;
                ep.delivered += u32::from(inf.delivered);
                ep.collisions += u32::from(inf.collided);
            }
            ep.cleared = st.terminated;
            if let Some(tr) = trace.as_deref_mut() {
                tr.push(StepTrace {
                    t: env.step_count(),
                    goals: goals.clone(),
                    reasons,
                    actions: actions.clone(),
                    q_tot,
                    rewards: rewards.clone(),
                });
            }
            if st.done() {
                break;
            }
            let next_obs = observe(env);
            let next_q: Vec<[f32; N_SUBGOALS]> = (0..n)
                .map(|i| p.high.goal_values(i, &next_obs[i], &kinds))
                .collect::<Result<_>>()?;
            let next_phi: Vec<Vec<f32>> = match (&p.trigger, p.sched.adaptive) {
                (Some(_), true) => (0..n)
                    .map(|i| p.phi(&next_obs[i], &kinds))
                    .collect::<Result<_>>()?,
                _ => Vec::new(),
            };
            for i in 0..n {
                let fired = match (&p.trigger, p.sched.adaptive) {
                    (Some(tr), true) => tr.fires(&phi[i], &next_phi[i], &q[i], &next_q[i]),
                    _ => false,
                };
                if let Some(r) = scheds[i].after_step(&p.sched, infos[i].achieved(), fired) {
                    scheds[i].reset();
                    pending[i] = Some(r);
                }
            }
            obs = next_obs;
            q = next_q;
            phi = next_phi;
        }
        Ok(ep)
    }

    /// Evaluates `episodes` episodes; episode k is seeded `derive(seed, [k])`.
    pub fn evaluate(&self, episodes: usize, seed: u64) -> Result<Vec<TeamEpisode>> {
        self.evaluate_on(&self.pipeline.env, None, episodes, seed)
    }

    /// [`TeamEvaluator::evaluate`] on another environment configuration (e.g. other trash
    /// counts, at most the pipeline's slots) and, with `layout`, every episode starting from
    /// that explicit layout (episode k then differs only by its sampling streams).
    pub fn evaluate_on(
        &self,
        env_cfg: &TrashGridConfig,
        layout: Option<&gmah_env::trash_grid::TrashLayout>,
        episodes: usize,
        seed: u64,
    ) -> Result<Vec<TeamEpisode>> {
        let mut env = TrashGrid::new(env_cfg.clone())?;
        (0..episodes)
            .map(|k| {
                reset_episode(&mut env, layout, seed, k)?;
                self.run_episode(&mut env, k as u64, None)
            })
            .collect()
    }
}

/// Starts evaluation episode `k`: from `layout` when one is given, else the seeded layout
/// `derive(seed, [k])` (what [`TeamEvaluator::evaluate_on`] and `eval --trace` play).
pub fn reset_episode(
    env: &mut TrashGrid,
    layout: Option<&gmah_env::trash_grid::TrashLayout>,
    seed: u64,
    k: usize,
) -> Result<()> {
    match layout {
        Some(l) => env.reset_with_layout(l)?,
        None => env.reset_in_place(derive(seed, &[k as u64])),
    }
    Ok(())
}
