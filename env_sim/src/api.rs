//! The environment API every GMAH-ROS environment implements (SPEC §2), shaped like PettingZoo's
//! `ParallelEnv`: all agents act at once, every per-agent value is in agent-id order, and
//! `terminated` / `truncated` are kept apart.
//!
//! The trait has two layers. The *in-place* methods (`reset_in_place`, `step_in_place`,
//! `write_*`) never allocate and are what the vectorised stepper and the trainer use. The
//! *convenience* methods (`reset`, `step`, `state`, `action_mask`, `observations`) return owned
//! values for tests, tools and the ROS nodes, and are provided on top of the in-place ones.

use std::fmt::Debug;

/// An action index (Trash-Grid: 0..6, DoorKey: 0..7).
pub type Action = u8;

/// Errors an environment reports instead of panicking.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EnvError {
    #[error("expected {expected} actions (one per agent), got {got}")]
    WrongActionCount { expected: usize, got: usize },
    #[error("agent {agent}: action {action} is outside 0..{n_actions}")]
    InvalidAction {
        agent: usize,
        action: Action,
        n_actions: usize,
    },
    #[error("the episode is over (terminated or truncated): call reset first")]
    EpisodeOver,
    #[error("invalid layout: {0}")]
    InvalidLayout(String),
    #[error("invalid configuration: {0}")]
    InvalidConfig(String),
}

/// Sizes of an environment's spaces; constant for the life of an environment value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct EnvSpec {
    pub n_agents: usize,
    /// Length of one agent's observation vector.
    pub observation_dim: usize,
    pub n_actions: usize,
    /// Length of the global state vector (centralised critics and mixers).
    pub state_dim: usize,
    /// Size of the subgoal set of the task tree (bits of [`StepInfo::achieved`]).
    pub n_subgoals: usize,
    /// Truncation horizon T.
    pub max_steps: u32,
}

/// Whether the episode ended at this step. Shared by all agents: both environments end for
/// everybody at once.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Status {
    pub terminated: bool,
    pub truncated: bool,
}

impl Status {
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// Per-agent information of one step: environment-specific events plus the subgoals achieved.
pub trait StepInfo: Copy + Default + Debug + PartialEq + serde::Serialize {
    /// Bit `g` is set when subgoal `g` of the task tree was achieved by this agent this step.
    fn achieved(&self) -> u8;
}

/// Owned result of one [`ParallelEnv::step`], everything per agent in agent-id order.
#[derive(Debug, Clone, PartialEq)]
pub struct StepResult<I> {
    pub obs: Vec<Vec<f32>>,
    pub rewards: Vec<f32>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    pub infos: Vec<I>,
}

/// A multi-agent environment with simultaneous actions (single-agent ones have `n_agents == 1`).
pub trait ParallelEnv {
    type Info: StepInfo;

    fn spec(&self) -> EnvSpec;

    /// Starts a new episode whose layout is generated from `seed` (same seed, same layout).
    fn reset_in_place(&mut self, seed: u64);

    /// Applies one joint action. Writes one reward and one info per agent into the slices
    /// (each `n_agents` long) and returns whether the episode ended. Never allocates.
    fn step_in_place(
        &mut self,
        actions: &[Action],
        rewards: &mut [f32],
        infos: &mut [Self::Info],
    ) -> Result<Status, EnvError>;

    /// Writes agent `agent`'s observation into `out` (`observation_dim` long).
    fn write_observation(&self, agent: usize, out: &mut [f32]);

    /// Writes every agent's observation into `out` (`[agent][observation_dim]`,
    /// `n_agents * observation_dim` long): exactly what `write_observation` writes for each
    /// agent. An environment overrides it when writing all agents at once is cheaper (shared
    /// work); [`crate::vec_env::VecEnv`] uses it.
    fn write_observations(&self, out: &mut [f32]) {
        let od = self.spec().observation_dim;
        for (agent, o) in out
            .chunks_exact_mut(od)
            .take(self.spec().n_agents)
            .enumerate()
        {
            self.write_observation(agent, o);
        }
    }

    /// Writes the global state into `out` (`state_dim` long).
    fn write_state(&self, out: &mut [f32]);

    /// Writes which actions do something for `agent` into `out` (`n_actions` long).
    fn write_action_mask(&self, agent: usize, out: &mut [bool]);

    /// Steps taken in the current episode (0 right after reset).
    fn step_count(&self) -> u32;

    // ---- convenience layer (allocates) ----

    fn n_agents(&self) -> usize {
        self.spec().n_agents
    }
    fn observation_dim(&self) -> usize {
        self.spec().observation_dim
    }
    fn n_actions(&self) -> usize {
        self.spec().n_actions
    }

    /// PettingZoo's `reset(seed)`: a new episode and every agent's first observation.
    fn reset(&mut self, seed: u64) -> Vec<Vec<f32>> {
        self.reset_in_place(seed);
        self.observations()
    }

    /// PettingZoo's `step(actions)`.
    fn step(&mut self, actions: &[Action]) -> Result<StepResult<Self::Info>, EnvError> {
        let n = self.n_agents();
        let mut rewards = vec![0.0; n];
        let mut infos = vec![Self::Info::default(); n];
        let status = self.step_in_place(actions, &mut rewards, &mut infos)?;
        Ok(StepResult {
            obs: self.observations(),
            rewards,
            terminated: vec![status.terminated; n],
            truncated: vec![status.truncated; n],
            infos,
        })
    }

    fn observations(&self) -> Vec<Vec<f32>> {
        let spec = self.spec();
        (0..spec.n_agents)
            .map(|agent| {
                let mut obs = vec![0.0; spec.observation_dim];
                self.write_observation(agent, &mut obs);
                obs
            })
            .collect()
    }

    fn state(&self) -> Vec<f32> {
        let mut state = vec![0.0; self.spec().state_dim];
        self.write_state(&mut state);
        state
    }

    fn action_mask(&self, agent: usize) -> Vec<bool> {
        let mut mask = vec![false; self.spec().n_actions];
        self.write_action_mask(agent, &mut mask);
        mask
    }
}
