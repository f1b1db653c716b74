//! `EnvPool`: steps many copies of one environment for training, with flat buffers, automatic
//! reset, episode statistics, and an exact, serialisable position.
//!
//! Every env's k-th episode is seeded `derive(run seed, [env, k])`. The pool records the joint
//! actions taken since each env's last reset, so a checkpoint can store where every env is
//! mid-episode and a resumed run replays them (environments are deterministic: same seed and
//! same actions give the same trajectory, SPEC §2) and continues exactly.
//!
//! Buffer layouts: observations `[env][agent][obs_dim]`, rewards and infos `[env][agent]`,
//! statuses `[env]`.

use gmah_env::{Action, ParallelEnv, Status};
use serde::{Deserialize, Serialize};

use crate::core::rng::derive;
use crate::error::{Result, TrainerError};

/// A finished episode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    pub env: usize,
    /// Sum over steps and agents of the rewards.
    pub ret: f32,
    pub len: u32,
    /// Ended by termination (for DoorKey: the box was toggled).
    pub success: bool,
}

/// Where every env of a pool is: enough to rebuild it exactly.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PoolState {
    /// Per env: (episode index, joint actions taken in it so far, flattened `[step][agent]`).
    pub envs: Vec<(u64, Vec<Action>)>,
}

/// One env's current episode: its index, the joint actions taken in it and its running return.
struct Track {
    episode: u64,
    actions: Vec<Action>,
    ret: f32,
    len: u32,
}

impl Track {
    /// Starts episode `episode` (nothing taken yet).
    fn start(&mut self, episode: u64) {
        self.episode = episode;
        self.actions.clear();
        self.ret = 0.0;
        self.len = 0;
    }

    /// Records one step: the joint action and the agents' rewards.
    fn record(&mut self, act: &[Action], rewards: &[f32]) {
        self.actions.extend_from_slice(act);
        self.ret += rewards.iter().sum::<f32>();
        self.len += 1;
    }
}

/// Many environments stepped together.
pub struct EnvPool<E: ParallelEnv> {
    envs: Vec<E>,
    tracks: Vec<Track>,
    seed: u64,
    pub n_agents: usize,
    pub obs_dim: usize,
    /// Current observations `[env][agent][obs_dim]` (after auto-reset: the new episode's first).
    pub obs: Vec<f32>,
    /// Rewards of the last step `[env][agent]`.
    pub rewards: Vec<f32>,
    /// Infos of the last step `[env][agent]`.
    pub infos: Vec<E::Info>,
    /// Status of the last step per env.
    pub status: Vec<Status>,
    /// Observation reached by the last step `[env][agent][obs_dim]`, before any auto-reset
    /// (differs from `obs` only where the episode ended: then it is the final observation).
    pub next_obs: Vec<f32>,
    /// Episodes finished by the last step.
    pub finished: Vec<Episode>,
}

impl<E: ParallelEnv> EnvPool<E> {
    /// Wraps `envs` (all with the same spec) and resets each into its first episode.
    pub fn new(mut envs: Vec<E>, seed: u64) -> Result<Self> {
        let Some(first) = envs.first() else {
            return Err(TrainerError::Config(
                "an env pool needs at least one env".into(),
            ));
        };
        let spec = first.spec();
        if envs.iter().any(|e| e.spec() != spec) {
            return Err(TrainerError::Config(
                "all envs of a pool must have one spec".into(),
            ));
        }
        let (n, a, d) = (envs.len(), spec.n_agents, spec.observation_dim);
        for (i, env) in envs.iter_mut().enumerate() {
            env.reset_in_place(derive(seed, &[i as u64, 0]));
        }
        let mut pool = EnvPool {
            envs,
            tracks: (0..n)
                .map(|_| Track {
                    episode: 0,
                    actions: Vec::with_capacity(spec.max_steps as usize * a),
                    ret: 0.0,
                    len: 0,
                })
                .collect(),
            seed,
            n_agents: a,
            obs_dim: d,
            obs: vec![0.0; n * a * d],
            rewards: vec![0.0; n * a],
            infos: vec![E::Info::default(); n * a],
            status: vec![Status::default(); n],
            next_obs: vec![0.0; n * a * d],
            finished: Vec::new(),
        };
        for i in 0..n {
            pool.write_obs(i);
        }
        Ok(pool)
    }

    /// `n` envs from `make_env`, as [`EnvPool::new`].
    pub fn from_factory(make_env: &dyn Fn() -> Result<E>, n: usize, seed: u64) -> Result<Self> {
        let envs = (0..n).map(|_| make_env()).collect::<Result<Vec<E>>>()?;
        EnvPool::new(envs, seed)
    }

    /// The spec all the pool's envs share.
    pub fn spec(&self) -> gmah_env::EnvSpec {
        self.envs[0].spec()
    }

    pub fn len(&self) -> usize {
        self.envs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// Steps taken so far in env `i`'s current episode.
    pub fn episode_len(&self, i: usize) -> u32 {
        self.tracks[i].len
    }

    pub fn env(&self, i: usize) -> &E {
        &self.envs[i]
    }

    fn write_obs(&mut self, i: usize) {
        let (a, d) = (self.n_agents, self.obs_dim);
        for agent in 0..a {
            let o = (i * a + agent) * d;
            self.envs[i].write_observation(agent, &mut self.obs[o..o + d]);
        }
    }

    /// Steps every env with `actions` (`[env][agent]`), auto-resetting finished ones.
    pub fn step(&mut self, actions: &[Action]) -> Result<()> {
        let (a, d) = (self.n_agents, self.obs_dim);
        if actions.len() != self.envs.len() * a {
            return Err(TrainerError::Config(format!(
                "pool step: {} actions for {} envs x {a} agents",
                actions.len(),
                self.envs.len()
            )));
        }
        self.finished.clear();
        for i in 0..self.envs.len() {
            let act = &actions[i * a..(i + 1) * a];
            let st = self.envs[i].step_in_place(
                act,
                &mut self.rewards[i * a..(i + 1) * a],
                &mut self.infos[i * a..(i + 1) * a],
            )?;
            self.status[i] = st;
            self.tracks[i].record(act, &self.rewards[i * a..(i + 1) * a]);
            self.write_obs(i);
            let o = i * a * d..(i + 1) * a * d;
            self.next_obs[o.clone()].copy_from_slice(&self.obs[o]);
            if st.done() {
                let tr = &mut self.tracks[i];
                self.finished.push(Episode {
                    env: i,
                    ret: tr.ret,
                    len: tr.len,
                    success: st.terminated,
                });
                let next = tr.episode + 1;
                tr.start(next);
                self.envs[i].reset_in_place(derive(self.seed, &[i as u64, next]));
                self.write_obs(i);
            }
        }
        Ok(())
    }

    /// Observation of `(env, agent)` in `obs`.
    pub fn obs_of(&self, env: usize, agent: usize) -> &[f32] {
        let o = (env * self.n_agents + agent) * self.obs_dim;
        &self.obs[o..o + self.obs_dim]
    }

    /// Where every env is, for a checkpoint.
    pub fn state(&self) -> PoolState {
        PoolState {
            envs: self
                .tracks
                .iter()
                .map(|t| (t.episode, t.actions.clone()))
                .collect(),
        }
    }

    /// Rebuilds the position saved by [`EnvPool::state`] by replaying each env's actions.
    pub fn restore(&mut self, state: &PoolState) -> Result<()> {
        if state.envs.len() != self.envs.len() {
            return Err(TrainerError::Config(format!(
                "saved pool has {} envs, this run has {}",
                state.envs.len(),
                self.envs.len()
            )));
        }
        let a = self.n_agents;
        let mut r = vec![0.0; a];
        let mut inf = vec![E::Info::default(); a];
        for (i, (episode, actions)) in state.envs.iter().enumerate() {
            self.envs[i].reset_in_place(derive(self.seed, &[i as u64, *episode]));
            let tr = &mut self.tracks[i];
            tr.start(*episode);
            for act in actions.chunks(a) {
                let st = self.envs[i].step_in_place(act, &mut r, &mut inf)?;
                tr.record(act, &r);
                if st.done() {
                    return Err(TrainerError::Config(format!(
                        "saved pool: env {i}'s replay ends its episode early"
                    )));
                }
            }
            self.write_obs(i);
        }
        Ok(())
    }
}
