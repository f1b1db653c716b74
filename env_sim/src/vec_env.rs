//! [`VecEnv`]: steps many environments of one kind with flat, preallocated buffers and automatic
//! resets, allocating nothing per step (training's rollout loop; SPEC §2 "vectorised stepping").
//!
//! Buffers (all flat, env-major):
//! - `obs` `[env][agent][obs_dim]`: the observation to act on next. After a step that ended an
//!   episode, this is already the first observation of the next episode.
//! - `final_obs` `[env][agent][obs_dim]`: for envs whose episode ended at the last step, the
//!   last observation of that episode (for bootstrapping truncated episodes); stale elsewhere.
//! - `rewards` `[env][agent]`, `infos` `[env][agent]`, `status` `[env]` of the last step.
//! - optional `state` / `final_state` `[env][state_dim]` and `masks` `[env][agent][n_actions]`
//!   ([`VecEnv::with_state`], [`VecEnv::with_action_masks`]); masks are those of `obs`.
//! - episode bookkeeping: running per-agent return and length of each env's current episode,
//!   and, for envs that just finished, the finished episode's return, length and seed.
//!
//! Seeds: env `e`'s `k`-th episode (k = 0, 1, ...) uses [`episode_seed`]`(base_seed, e, k)`, a
//! SplitMix64 hash chain, so runs are reproducible and different base seeds share no episodes.
//!
//! Usage:
//! ```
//! use gmah_env::trash_grid::{TrashGrid, TrashGridConfig};
//! use gmah_env::vec_env::VecEnv;
//! let envs = (0..4).map(|_| TrashGrid::new(TrashGridConfig::default())).collect::<Result<Vec<_>, _>>()?;
//! let mut venv = VecEnv::new(envs, 7)?.with_state();
//! let actions = vec![0u8; venv.n_envs() * venv.spec().n_agents];
//! let finished = venv.step(&actions)?;
//! assert_eq!(finished, 0);
//! assert_eq!(venv.obs().len(), 4 * 3 * 58);
//! # Ok::<(), gmah_env::EnvError>(())
//! ```

use crate::api::{Action, EnvError, EnvSpec, ParallelEnv, Status};

/// SplitMix64's output function: a good 64-bit mixer.
pub fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed of env `env`'s `episode`-th episode (0-based) in a [`VecEnv`] built with `base_seed`:
/// `splitmix64(splitmix64(splitmix64(base_seed) ^ env) ^ episode)`.
pub fn episode_seed(base_seed: u64, env: usize, episode: u64) -> u64 {
    splitmix64(splitmix64(splitmix64(base_seed) ^ env as u64) ^ episode)
}

/// Many environments stepped together. See the module docs for the buffers and seeds.
pub struct VecEnv<E: ParallelEnv> {
    envs: Vec<E>,
    spec: EnvSpec,
    base_seed: u64,
    obs: Vec<f32>,
    final_obs: Vec<f32>,
    rewards: Vec<f32>,
    infos: Vec<E::Info>,
    status: Vec<Status>,
    state: Vec<f32>,
    final_state: Vec<f32>,
    masks: Vec<bool>,
    write_state: bool,
    write_masks: bool,
    episode: Vec<u64>,
    seed: Vec<u64>,
    running_return: Vec<f32>,
    running_length: Vec<u32>,
    final_return: Vec<f32>,
    final_length: Vec<u32>,
    final_seed: Vec<u64>,
    episodes_finished: u64,
}

impl<E: ParallelEnv> VecEnv<E> {
    /// Takes the environments (all with the same spec, at least one), resets env `e` with
    /// `episode_seed(base_seed, e, 0)` and writes the first observations.
    pub fn new(envs: Vec<E>, base_seed: u64) -> Result<Self, EnvError> {
        let first = envs.first().ok_or_else(|| {
            EnvError::InvalidConfig("a VecEnv needs at least one environment".into())
        })?;
        let spec = first.spec();
        if let Some(i) = envs.iter().position(|e| e.spec() != spec) {
            return Err(EnvError::InvalidConfig(format!(
                "environment {i} has spec {:?}, environment 0 has {spec:?}",
                envs[i].spec()
            )));
        }
        let n = envs.len();
        let na = spec.n_agents;
        let mut venv = Self {
            spec,
            base_seed,
            obs: vec![0.0; n * na * spec.observation_dim],
            final_obs: vec![0.0; n * na * spec.observation_dim],
            rewards: vec![0.0; n * na],
            infos: vec![E::Info::default(); n * na],
            status: vec![Status::default(); n],
            state: Vec::new(),
            final_state: Vec::new(),
            masks: Vec::new(),
            write_state: false,
            write_masks: false,
            episode: vec![0; n],
            seed: vec![0; n],
            running_return: vec![0.0; n * na],
            running_length: vec![0; n],
            final_return: vec![0.0; n * na],
            final_length: vec![0; n],
            final_seed: vec![0; n],
            episodes_finished: 0,
            envs,
        };
        venv.reset_all();
        Ok(venv)
    }

    /// Also keeps the global state of every env (and of finished episodes) in buffers.
    pub fn with_state(mut self) -> Self {
        let len = self.envs.len() * self.spec.state_dim;
        self.state = vec![0.0; len];
        self.final_state = vec![0.0; len];
        self.write_state = true;
        self.write_views();
        self
    }

    /// Also keeps every agent's action mask (for `obs`) in a buffer.
    pub fn with_action_masks(mut self) -> Self {
        self.masks = vec![false; self.envs.len() * self.spec.n_agents * self.spec.n_actions];
        self.write_masks = true;
        self.write_views();
        self
    }

    /// Restarts every env at episode 0 of its seed sequence and clears the bookkeeping.
    pub fn reset_all(&mut self) {
        for e in 0..self.envs.len() {
            self.episode[e] = 0;
            self.seed[e] = episode_seed(self.base_seed, e, 0);
            self.envs[e].reset_in_place(self.seed[e]);
        }
        self.status.fill(Status::default());
        self.rewards.fill(0.0);
        self.infos.fill(E::Info::default());
        self.running_return.fill(0.0);
        self.running_length.fill(0);
        self.episodes_finished = 0;
        self.write_views();
    }

    fn write_views(&mut self) {
        for e in 0..self.envs.len() {
            self.write_env_views(e);
        }
    }

    /// Writes env `e`'s observations (and state and masks if kept) into the live buffers.
    #[inline]
    fn write_env_views(&mut self, e: usize) {
        let (na, od) = (self.spec.n_agents, self.spec.observation_dim);
        let env = &self.envs[e];
        env.write_observations(&mut self.obs[e * na * od..(e + 1) * na * od]);
        if self.write_state {
            let sd = self.spec.state_dim;
            env.write_state(&mut self.state[e * sd..(e + 1) * sd]);
        }
        if self.write_masks {
            let nact = self.spec.n_actions;
            let masks = &mut self.masks[e * na * nact..(e + 1) * na * nact];
            for (agent, out) in masks.chunks_exact_mut(nact).enumerate() {
                env.write_action_mask(agent, out);
            }
        }
    }

    /// Steps every env with its slice of `actions` (`[env][agent]`, `n_envs * n_agents` long),
    /// resets those whose episode ended, and returns how many ended. All actions are checked
    /// before any env moves, so an error leaves every env as it was.
    pub fn step(&mut self, actions: &[Action]) -> Result<usize, EnvError> {
        let na = self.spec.n_agents;
        let n = self.envs.len();
        if actions.len() != n * na {
            return Err(EnvError::WrongActionCount {
                expected: n * na,
                got: actions.len(),
            });
        }
        // The largest action first (a vectorised reduction), the position only when it is bad.
        let largest = actions.iter().fold(0, |m: Action, &a| m.max(a));
        if usize::from(largest) >= self.spec.n_actions {
            let i = actions
                .iter()
                .position(|&a| usize::from(a) >= self.spec.n_actions)
                .expect("some action is out of range");
            return Err(EnvError::InvalidAction {
                agent: i % na,
                action: actions[i],
                n_actions: self.spec.n_actions,
            });
        }
        let od = self.spec.observation_dim;
        let mut finished = 0;
        for e in 0..n {
            let agents = e * na..(e + 1) * na;
            let status = self.envs[e].step_in_place(
                &actions[agents.clone()],
                &mut self.rewards[agents.clone()],
                &mut self.infos[agents.clone()],
            )?;
            self.status[e] = status;
            for (ret, r) in self.running_return[agents.clone()]
                .iter_mut()
                .zip(&self.rewards[agents.clone()])
            {
                *ret += r;
            }
            self.running_length[e] += 1;
            if status.done() {
                finished += 1;
                let env = &self.envs[e];
                env.write_observations(&mut self.final_obs[e * na * od..(e + 1) * na * od]);
                if self.write_state {
                    let sd = self.spec.state_dim;
                    env.write_state(&mut self.final_state[e * sd..(e + 1) * sd]);
                }
                self.final_return[agents.clone()]
                    .copy_from_slice(&self.running_return[agents.clone()]);
                self.running_return[agents].fill(0.0);
                self.final_length[e] = self.running_length[e];
                self.running_length[e] = 0;
                self.final_seed[e] = self.seed[e];
                self.episode[e] += 1;
                self.seed[e] = episode_seed(self.base_seed, e, self.episode[e]);
                self.envs[e].reset_in_place(self.seed[e]);
            }
            self.write_env_views(e);
        }
        self.episodes_finished += finished as u64;
        Ok(finished)
    }

    pub fn spec(&self) -> EnvSpec {
        self.spec
    }
    pub fn n_envs(&self) -> usize {
        self.envs.len()
    }
    /// The environments (read-only; stepping goes through [`VecEnv::step`]).
    pub fn envs(&self) -> &[E] {
        &self.envs
    }
    /// `[env][agent][obs_dim]`: the observations to act on next.
    pub fn obs(&self) -> &[f32] {
        &self.obs
    }
    /// `[env][agent][obs_dim]`: last observations of the episodes that ended at the last step
    /// (valid where `status()[env].done()`).
    pub fn final_obs(&self) -> &[f32] {
        &self.final_obs
    }
    /// `[env][agent]`: rewards of the last step.
    pub fn rewards(&self) -> &[f32] {
        &self.rewards
    }
    /// `[env][agent]`: infos of the last step.
    pub fn infos(&self) -> &[E::Info] {
        &self.infos
    }
    /// `[env]`: whether the last step ended each env's episode.
    pub fn status(&self) -> &[Status] {
        &self.status
    }
    /// `[env][state_dim]` (empty unless [`VecEnv::with_state`]).
    pub fn state(&self) -> &[f32] {
        &self.state
    }
    /// `[env][state_dim]`: final states of the episodes that just ended (with `with_state`).
    pub fn final_state(&self) -> &[f32] {
        &self.final_state
    }
    /// `[env][agent][n_actions]` (empty unless [`VecEnv::with_action_masks`]).
    pub fn action_masks(&self) -> &[bool] {
        &self.masks
    }
    /// `[env][agent]`: returns of the running episodes so far.
    pub fn running_returns(&self) -> &[f32] {
        &self.running_return
    }
    /// `[env]`: steps of the running episodes so far.
    pub fn running_lengths(&self) -> &[u32] {
        &self.running_length
    }
    /// `[env][agent]`: returns of the episodes that ended at the last step (valid where done).
    pub fn final_returns(&self) -> &[f32] {
        &self.final_return
    }
    /// `[env]`: lengths of the episodes that ended at the last step (valid where done).
    pub fn final_lengths(&self) -> &[u32] {
        &self.final_length
    }
    /// `[env]`: seeds of the episodes that ended at the last step (valid where done).
    pub fn final_seeds(&self) -> &[u64] {
        &self.final_seed
    }
    /// `[env]`: seeds of the running episodes.
    pub fn seeds(&self) -> &[u64] {
        &self.seed
    }
    /// Episodes finished since construction or the last [`VecEnv::reset_all`].
    pub fn episodes_finished(&self) -> u64 {
        self.episodes_finished
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trash_grid::{TrashGrid, TrashGridConfig};

    fn envs(n: usize, max_steps: u32) -> Vec<TrashGrid> {
        (0..n)
            .map(|_| {
                TrashGrid::new(TrashGridConfig {
                    max_steps,
                    ..Default::default()
                })
                .unwrap()
            })
            .collect()
    }

    #[test]
    fn matches_single_envs_and_auto_resets_with_the_seed_sequence() {
        let mut venv = VecEnv::new(envs(3, 5), 11)
            .unwrap()
            .with_state()
            .with_action_masks();
        let mut singles = envs(3, 5);
        for (e, env) in singles.iter_mut().enumerate() {
            env.reset_in_place(episode_seed(11, e, 0));
        }
        let mut rng = 12345u64;
        for step in 0..23 {
            let actions: Vec<u8> = (0..9)
                .map(|_| {
                    rng = splitmix64(rng);
                    (rng % 6) as u8
                })
                .collect();
            let finished = venv.step(&actions).unwrap();
            assert_eq!(finished, if step % 5 == 4 { 3 } else { 0 });
            for (e, env) in singles.iter_mut().enumerate() {
                let r = env.step(&actions[e * 3..e * 3 + 3]).unwrap();
                assert_eq!(&venv.rewards()[e * 3..e * 3 + 3], r.rewards.as_slice());
                assert_eq!(&venv.infos()[e * 3..e * 3 + 3], r.infos.as_slice());
                assert_eq!(venv.status()[e].truncated, r.truncated[0]);
                let flat: Vec<f32> = r.obs.concat();
                if r.truncated[0] {
                    assert_eq!(&venv.final_obs()[e * 174..(e + 1) * 174], flat.as_slice());
                    assert_eq!(
                        &venv.final_state()[e * 106..(e + 1) * 106],
                        env.state().as_slice()
                    );
                    assert_eq!(venv.final_lengths()[e], 5);
                    let expected_seed = episode_seed(11, e, (step / 5) as u64);
                    assert_eq!(venv.final_seeds()[e], expected_seed);
                    env.reset_in_place(episode_seed(11, e, (step / 5 + 1) as u64));
                }
                let flat: Vec<f32> = env.observations().concat();
                assert_eq!(&venv.obs()[e * 174..(e + 1) * 174], flat.as_slice());
                assert_eq!(
                    &venv.state()[e * 106..(e + 1) * 106],
                    env.state().as_slice()
                );
                let masks: Vec<bool> = (0..3).flat_map(|a| env.action_mask(a)).collect();
                assert_eq!(&venv.action_masks()[e * 18..(e + 1) * 18], masks.as_slice());
            }
        }
        assert_eq!(venv.episodes_finished(), 12);
    }

    #[test]
    fn returns_and_lengths_are_kept_per_episode() {
        let mut venv = VecEnv::new(envs(2, 4), 0).unwrap();
        // Turning in place: every step costs exactly the step penalty.
        let turn = [1u8; 6];
        for _ in 0..3 {
            venv.step(&turn).unwrap();
        }
        assert_eq!(venv.running_lengths(), &[3, 3]);
        let sum = |k: usize| (0..k).fold(0.0f32, |acc, _| acc + -0.01);
        assert!(venv.running_returns().iter().all(|&r| r == sum(3)));
        assert_eq!(venv.step(&turn).unwrap(), 2);
        assert_eq!(venv.final_lengths(), &[4, 4]);
        let expected = sum(4);
        assert!(venv.final_returns().iter().all(|&r| r == expected));
        assert!(venv.running_returns().iter().all(|&r| r == 0.0));
        assert_eq!(venv.running_lengths(), &[0, 0]);
    }

    #[test]
    fn bad_actions_leave_every_env_unchanged() {
        let mut venv = VecEnv::new(envs(2, 128), 3).unwrap();
        let before = venv.obs().to_vec();
        assert_eq!(
            venv.step(&[0; 5]),
            Err(EnvError::WrongActionCount {
                expected: 6,
                got: 5
            })
        );
        assert_eq!(
            venv.step(&[0, 0, 0, 0, 6, 0]),
            Err(EnvError::InvalidAction {
                agent: 1,
                action: 6,
                n_actions: 6
            })
        );
        assert_eq!(venv.obs(), before.as_slice());
        assert!(venv.envs().iter().all(|e| e.step_count() == 0));
    }

    #[test]
    fn construction_checks_the_envs() {
        assert!(matches!(
            VecEnv::<TrashGrid>::new(vec![], 0),
            Err(EnvError::InvalidConfig(_))
        ));
        let mut mixed = envs(1, 128);
        mixed.push(
            TrashGrid::new(TrashGridConfig {
                n_small: 4,
                ..Default::default()
            })
            .unwrap(),
        );
        assert!(matches!(
            VecEnv::new(mixed, 0),
            Err(EnvError::InvalidConfig(_))
        ));
    }

    #[test]
    fn episode_seeds_differ_across_envs_episodes_and_bases() {
        let mut seen = std::collections::BTreeSet::new();
        for base in 0..4 {
            for env in 0..8 {
                for ep in 0..8 {
                    assert!(seen.insert(episode_seed(base, env, ep)));
                }
            }
        }
    }
}
