//! [`TeamEnvs`]: the Trash-Grid batch the MARL baselines step (raw observations, global state,
//! action masks, per-episode team statistics, and an exact replayable position).

use gmah_env::trash_grid::{TrashGrid, TrashGridConfig, TrashInfo};
use gmah_env::{Action, ParallelEnv, Status};
use serde::{Deserialize, Serialize};

use crate::core::rng::derive;
use crate::envs::trash::eval::TeamEpisode;
use crate::error::{Result, TrainerError};
use crate::harness::Pool;
use crate::pool::PoolState;

/// Sizes every network here is built from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Dims {
    pub n_agents: usize,
    pub obs_dim: usize,
    pub state_dim: usize,
    pub n_actions: usize,
}

impl Dims {
    pub fn of(env: &TrashGrid) -> Self {
        let s = env.spec();
        Dims {
            n_agents: s.n_agents,
            obs_dim: s.observation_dim,
            state_dim: s.state_dim,
            n_actions: s.n_actions,
        }
    }
}

/// Many Trash-Grid copies stepped together, keeping raw observations, the global state and the
/// action masks, and each episode's team statistics.
///
/// With `auto_reset` a finished env starts its next episode at once (PPO rollouts); without it a
/// finished env waits (its actions are ignored) until [`TeamEnvs::reset_all`] (whole-episode
/// batches for COMA and QMIX). Env `i`'s k-th episode is seeded `derive(seed, [i, k])`.
pub struct TeamEnvs {
    envs: Vec<TrashGrid>,
    seed: u64,
    episode: Vec<u64>,
    auto_reset: bool,
    pub dims: Dims,
    /// Raw observations `[env][agent][obs_dim]` (after an auto-reset: the new episode's first).
    pub obs: Vec<f32>,
    /// Raw global states `[env][state_dim]`.
    pub state: Vec<f32>,
    /// Available actions `[env][agent][n_actions]`.
    pub avail: Vec<bool>,
    /// Rewards of the last step `[env][agent]`.
    pub rewards: Vec<f32>,
    /// Status of the last step per env (a waiting env keeps its final status).
    pub status: Vec<Status>,
    /// Whether env `i` took part in the last step (false while it waits for `reset_all`).
    pub stepped: Vec<bool>,
    /// State reached by the last step, before any auto-reset `[env][state_dim]`.
    pub final_state: Vec<f32>,
    /// Observations reached by the last step, before any auto-reset.
    pub final_obs: Vec<f32>,
    /// Available actions reached by the last step, before any auto-reset.
    pub final_avail: Vec<bool>,
    tracks: Vec<TeamEpisode>,
    infos: Vec<TrashInfo>,
    /// Joint actions of each env's current episode (`[step][agent]`), replayed by
    /// [`TeamEnvs::restore`] to put a resumed run's envs back mid-episode.
    record: Vec<Vec<Action>>,
    /// Episodes finished by the last step.
    pub finished: Vec<TeamEpisode>,
}

impl TeamEnvs {
    pub fn new(cfg: &TrashGridConfig, n_envs: usize, seed: u64, auto_reset: bool) -> Result<Self> {
        if n_envs == 0 {
            return Err(TrainerError::Config("n_envs must be at least 1".into()));
        }
        let envs: Vec<TrashGrid> = (0..n_envs)
            .map(|_| crate::envs::trash::make_env(cfg))
            .collect::<Result<_>>()?;
        let dims = Dims::of(&envs[0]);
        let (n, a) = (n_envs, dims.n_agents);
        let mut t = TeamEnvs {
            envs,
            seed,
            episode: vec![0; n],
            auto_reset,
            dims,
            obs: vec![0.0; n * a * dims.obs_dim],
            state: vec![0.0; n * dims.state_dim],
            avail: vec![false; n * a * dims.n_actions],
            rewards: vec![0.0; n * a],
            status: vec![Status::default(); n],
            stepped: vec![true; n],
            final_state: vec![0.0; n * dims.state_dim],
            final_obs: vec![0.0; n * a * dims.obs_dim],
            final_avail: vec![false; n * a * dims.n_actions],
            tracks: vec![TeamEpisode::default(); n],
            infos: vec![TrashInfo::default(); a],
            record: vec![Vec::new(); n],
            finished: Vec::new(),
        };
        for i in 0..n {
            t.envs[i].reset_in_place(derive(seed, &[i as u64, 0]));
            t.write_views(i);
        }
        Ok(t)
    }

    pub fn len(&self) -> usize {
        self.envs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// Whether env `i`'s current episode is still running.
    pub fn running(&self, i: usize) -> bool {
        self.envs[i].is_running()
    }

    fn write_views(&mut self, i: usize) {
        let d = self.dims;
        let env = &self.envs[i];
        for a in 0..d.n_agents {
            let o = (i * d.n_agents + a) * d.obs_dim;
            env.write_observation(a, &mut self.obs[o..o + d.obs_dim]);
            let m = (i * d.n_agents + a) * d.n_actions;
            env.write_action_mask(a, &mut self.avail[m..m + d.n_actions]);
        }
        env.write_state(&mut self.state[i * d.state_dim..(i + 1) * d.state_dim]);
    }

    /// Starts the next episode in every env (for whole-episode batches).
    pub fn reset_all(&mut self) {
        for i in 0..self.envs.len() {
            self.episode[i] += 1;
            self.envs[i].reset_in_place(derive(self.seed, &[i as u64, self.episode[i]]));
            self.tracks[i] = TeamEpisode::default();
            self.status[i] = Status::default();
            self.record[i].clear();
            self.write_views(i);
        }
    }

    /// Where every env is: its episode index and the joint actions taken in it so far.
    pub fn state(&self) -> PoolState {
        PoolState {
            envs: self
                .episode
                .iter()
                .copied()
                .zip(self.record.clone())
                .collect(),
        }
    }

    /// Puts every env back where [`TeamEnvs::state`] found it: resets it to the saved episode's
    /// seed and replays the saved actions (the env is deterministic given its seed), which also
    /// rebuilds the episode's running team statistics.
    pub fn restore(&mut self, saved: &PoolState) -> Result<()> {
        if saved.envs.len() != self.envs.len() {
            return Err(TrainerError::Config(format!(
                "saved env batch has {} envs, this run has {}",
                saved.envs.len(),
                self.envs.len()
            )));
        }
        let a = self.dims.n_agents;
        for (i, (episode, actions)) in saved.envs.iter().enumerate() {
            self.episode[i] = *episode;
            self.envs[i].reset_in_place(derive(self.seed, &[i as u64, *episode]));
            self.tracks[i] = TeamEpisode::default();
            self.status[i] = Status::default();
            self.record[i].clear();
            self.write_views(i);
            let steps = actions.len() / a;
            for (k, joint) in actions.chunks(a).enumerate() {
                // A waiting env (no auto-reset) may have ended on its last recorded step.
                if !self.envs[i].is_running()
                    || (self.step_env(i, joint)?.done() && (self.auto_reset || k + 1 < steps))
                {
                    return Err(TrainerError::Config(format!(
                        "saved env batch: env {i}'s replay ends its episode early"
                    )));
                }
            }
        }
        Ok(())
    }

    /// Steps env `i` with its joint action: rewards, status, running statistics, action record
    /// and the views of the reached state.
    fn step_env(&mut self, i: usize, joint: &[Action]) -> Result<Status> {
        let a = self.dims.n_agents;
        let st = self.envs[i].step_in_place(
            joint,
            &mut self.rewards[i * a..(i + 1) * a],
            &mut self.infos,
        )?;
        self.status[i] = st;
        self.record[i].extend_from_slice(joint);
        let tr = &mut self.tracks[i];
        tr.length += 1;
        tr.team_return += self.rewards[i * a..(i + 1) * a].iter().sum::<f32>() as f64;
        for inf in &self.infos {
            tr.delivered += u32::from(inf.delivered);
            tr.collisions += u32::from(inf.collided);
        }
        tr.cleared = st.terminated;
        self.write_views(i);
        Ok(st)
    }

    /// Whether every env's episode has ended.
    pub fn all_done(&self) -> bool {
        self.envs.iter().all(|e| !e.is_running())
    }

    /// Steps every running env with `actions` (`[env][agent]`).
    pub fn step(&mut self, actions: &[Action]) -> Result<()> {
        let d = self.dims;
        let a = d.n_agents;
        if actions.len() != self.envs.len() * a {
            return Err(TrainerError::Config(format!(
                "team step: {} actions for {} envs x {a} agents",
                actions.len(),
                self.envs.len()
            )));
        }
        self.finished.clear();
        for i in 0..self.envs.len() {
            if !self.envs[i].is_running() {
                self.stepped[i] = false;
                self.rewards[i * a..(i + 1) * a]
                    .iter_mut()
                    .for_each(|r| *r = 0.0);
                continue;
            }
            self.stepped[i] = true;
            let st = self.step_env(i, &actions[i * a..(i + 1) * a])?;
            let (s, o, m) = (
                i * d.state_dim..(i + 1) * d.state_dim,
                i * a * d.obs_dim..(i + 1) * a * d.obs_dim,
                i * a * d.n_actions..(i + 1) * a * d.n_actions,
            );
            self.final_state[s.clone()].copy_from_slice(&self.state[s]);
            self.final_obs[o.clone()].copy_from_slice(&self.obs[o]);
            self.final_avail[m.clone()].copy_from_slice(&self.avail[m]);
            if st.done() {
                self.finished.push(self.tracks[i]);
                if self.auto_reset {
                    self.episode[i] += 1;
                    self.envs[i].reset_in_place(derive(self.seed, &[i as u64, self.episode[i]]));
                    self.tracks[i] = TeamEpisode::default();
                    self.record[i].clear();
                    self.write_views(i);
                }
            }
        }
        Ok(())
    }
}

impl Pool for TeamEnvs {
    fn state(&self) -> PoolState {
        TeamEnvs::state(self)
    }
    fn restore(&mut self, saved: &PoolState) -> Result<()> {
        TeamEnvs::restore(self, saved)
    }
}
