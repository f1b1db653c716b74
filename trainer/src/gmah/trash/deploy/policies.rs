//! The deployed levels of a pipeline, each deciding from one robot's observation as a robot
//! or coordinator node does: [`LowLevelPolicy`] (actions, action mask, temperature),
//! [`HighLevelPolicy`] (goal values and feasible subgoals) and the adaptive [`Trigger`]. Each runs
//! on host copies of the weights ([`crate::gmah::trash::fast_mlp`]); the candle path stays as the
//! reference the tests compare against.

use super::*;
use crate::core::dist::{argmax_row, kl_rows, sample_tempered};
use crate::error::{Result, TrainerError};
use crate::gmah::scheduler::{adaptive_fires, AdaptiveThresholds};
use crate::gmah::trash::fast_mlp::{HostMlp, MAX_WIDTH};
use crate::gmah::trash::nets::AgentNets;
use crate::gmah::trigger::Autoencoder;
use candle_core::{Device, Tensor};
use gmah_env::trash_grid::N_SUBGOALS;
use gmah_env::Action;
use rand_chacha::ChaCha8Rng;

pub(super) fn check_agent(agent: usize, n: usize) -> Result<()> {
    if agent >= n {
        return Err(TrainerError::Config(format!(
            "agent id {agent} out of range (the policy has {n} agents)"
        )));
    }
    Ok(())
}

pub(super) fn check_obs(obs: &[f32], n: usize) -> Result<()> {
    if obs.len() != n {
        return Err(TrainerError::Config(format!(
            "observation has {} values, the policy expects {n}",
            obs.len()
        )));
    }
    Ok(())
}

pub(super) fn logits_of(
    nets: &AgentNets,
    agent: usize,
    obs: &[f32],
    kinds: &SlotKinds,
    goal: Option<usize>,
) -> Result<Vec<f32>> {
    check_agent(agent, nets.spec.n_agents)?;
    check_obs(obs, nets.spec.raw_obs_dim)?;
    let mut row = vec![0.0; nets.input_dim()];
    nets.write_row(obs, kinds, goal, agent, &mut row, &mut []);
    let x = Tensor::from_slice(&row, (1, row.len()), &Device::Cpu)?;
    Ok(nets.nets[nets.net_of(agent)]
        .logits(&x)?
        .flatten_all()?
        .to_vec1::<f32>()?)
}

/// Host copies of a bundle's actors, one per network (index [`AgentNets::net_of`]).
pub(super) fn host_actors(nets: &AgentNets) -> Result<Vec<HostMlp>> {
    let host = nets
        .varmaps
        .iter()
        .map(|vm| HostMlp::from_varmap(vm, "actor"))
        .collect::<Result<Vec<_>>>()?;
    let w = nets.input_dim();
    if host.iter().any(|h| h.in_dim() != w) || w > MAX_WIDTH {
        return Err(TrainerError::Config(format!(
            "the actor's weights do not read the bundle's {w}-value input rows"
        )));
    }
    Ok(host)
}

/// [`logits_of`] on the host copies `host` of `nets`' actors, into `out` (`n_actions` long).
pub(super) fn host_logits_into(
    nets: &AgentNets,
    host: &[HostMlp],
    agent: usize,
    obs: &[f32],
    kinds: &SlotKinds,
    goal: Option<usize>,
    out: &mut [f32],
) -> Result<()> {
    check_agent(agent, nets.spec.n_agents)?;
    check_obs(obs, nets.spec.raw_obs_dim)?;
    let w = nets.input_dim();
    let mut row = [0.0f32; MAX_WIDTH];
    nets.write_row(obs, kinds, goal, agent, &mut row[..w], &mut []);
    host[nets.net_of(agent)].forward(&row[..w], out);
    Ok(())
}

/// Most actions (or subgoals) a deployed policy may have: scratch rows live on the stack, and
/// [`sample_tempered`] reads at most 64 logits.
pub(super) const MAX_ACTIONS: usize = 64;

/// The frozen low level `pi_l(a | o, g, agent)`.
pub struct LowLevelPolicy {
    pub nets: AgentNets,
    /// Host copies of `nets`' actors (made at load; see [`fast_mlp`]).
    pub(super) host: Vec<HostMlp>,
    /// Temperature of [`LowLevelPolicy::sample`] (the high level's training config's
    /// `low_temperature`; 1 = as trained).
    pub temperature: f32,
    /// Carrying capacity of the environment (for the action mask, when the low level was
    /// trained with one: `nets.spec.action_mask`).
    pub capacity: u8,
}

impl LowLevelPolicy {
    /// Action logits for agent `agent`'s raw observation (of an episode with slot kinds
    /// `kinds`) and subgoal, with the action mask applied when the low level was trained with
    /// one (masked actions get [`crate::envs::trash::MASKED_LOGIT`] added).
    pub fn logits(
        &self,
        agent: usize,
        obs: &[f32],
        kinds: &SlotKinds,
        subgoal: usize,
    ) -> Result<Vec<f32>> {
        let mut l = [0.0f32; MAX_ACTIONS];
        let n = self.logits_into(agent, obs, kinds, subgoal, &mut l)?;
        Ok(l[..n].to_vec())
    }

    /// [`LowLevelPolicy::logits`] into `out` (at least `n_actions` long) on the host copies of
    /// the weights; returns `n_actions`.
    pub(super) fn logits_into(
        &self,
        agent: usize,
        obs: &[f32],
        kinds: &SlotKinds,
        subgoal: usize,
        out: &mut [f32],
    ) -> Result<usize> {
        check_subgoal(subgoal)?;
        let n = self.nets.spec.n_actions;
        let l = &mut out[..n];
        host_logits_into(&self.nets, &self.host, agent, obs, kinds, Some(subgoal), l)?;
        self.apply_mask(obs, l);
        Ok(n)
    }

    /// [`LowLevelPolicy::logits`] through candle (the reference the host path is tested
    /// against; slower per call).
    pub fn logits_candle(
        &self,
        agent: usize,
        obs: &[f32],
        kinds: &SlotKinds,
        subgoal: usize,
    ) -> Result<Vec<f32>> {
        check_subgoal(subgoal)?;
        let mut l = logits_of(&self.nets, agent, obs, kinds, Some(subgoal))?;
        self.apply_mask(obs, &mut l);
        Ok(l)
    }

    /// [`LowLevelPolicy::act`] through candle (the reference; the deployment path before the
    /// host copies, kept for the benches and the equality tests).
    pub fn act_candle(
        &self,
        agent: usize,
        obs: &[f32],
        kinds: &SlotKinds,
        subgoal: usize,
    ) -> Result<Action> {
        Ok(argmax_row(&self.logits_candle(agent, obs, kinds, subgoal)?) as Action)
    }

    /// [`LowLevelPolicy::sample`] through candle (the reference).
    pub fn sample_candle(
        &self,
        agent: usize,
        obs: &[f32],
        kinds: &SlotKinds,
        subgoal: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Action> {
        let l = self.logits_candle(agent, obs, kinds, subgoal)?;
        let mut s = vec![0.0; l.len()];
        Ok(sample_tempered(&l, self.temperature, &mut s, rng).0 as Action)
    }

    pub(super) fn apply_mask(&self, obs: &[f32], l: &mut [f32]) {
        if self.nets.spec.action_mask {
            let s = &self.nets.spec;
            let allowed = crate::envs::trash::action_mask_from_observation(
                obs,
                s.env_agents,
                s.env_trash,
                self.capacity,
            );
            crate::envs::trash::mask_in_place(l, allowed);
        }
    }

    /// The greedy (deterministic) action.
    pub fn act(
        &self,
        agent: usize,
        obs: &[f32],
        kinds: &SlotKinds,
        subgoal: usize,
    ) -> Result<Action> {
        let mut l = [0.0f32; MAX_ACTIONS];
        let n = self.logits_into(agent, obs, kinds, subgoal, &mut l)?;
        Ok(argmax_row(&l[..n]) as Action)
    }

    /// A sampled action from the agent's low stream.
    pub fn sample(
        &self,
        agent: usize,
        obs: &[f32],
        kinds: &SlotKinds,
        subgoal: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Action> {
        let mut l = [0.0f32; MAX_ACTIONS];
        let n = self.logits_into(agent, obs, kinds, subgoal, &mut l)?;
        let mut s = [0.0f32; MAX_ACTIONS];
        Ok(sample_tempered(&l[..n], self.temperature, &mut s[..n], rng).0 as Action)
    }
}

/// Refuses a subgoal outside the task tree's `0..N_SUBGOALS`.
fn check_subgoal(subgoal: usize) -> Result<()> {
    if subgoal >= N_SUBGOALS {
        return Err(TrainerError::Config(format!(
            "subgoal {subgoal} out of range 0..{N_SUBGOALS}"
        )));
    }
    Ok(())
}

/// The high level, whose outputs are the per-agent goal values `Q_i(o_i, g)`.
pub struct HighLevelPolicy {
    pub nets: AgentNets,
    /// Host copies of `nets`' actors (made at load; see [`fast_mlp`]).
    pub(super) host: Vec<HostMlp>,
}

impl HighLevelPolicy {
    /// `Q_i(o_i, g) = log pi_h(g | o_i)` for the 4 subgoals: the log-softmax of the actor's
    /// outputs, the values the goal mixer mixes (see [`crate::gmah::trash::mix`]).
    pub fn goal_values(
        &self,
        agent: usize,
        obs: &[f32],
        kinds: &SlotKinds,
    ) -> Result<[f32; N_SUBGOALS]> {
        let mut l = [0.0f32; MAX_ACTIONS];
        let n = self.nets.spec.n_actions;
        host_logits_into(&self.nets, &self.host, agent, obs, kinds, None, &mut l[..n])?;
        let mut out = [0.0; N_SUBGOALS];
        crate::core::dist::log_softmax_row(&l[..N_SUBGOALS], &mut out);
        Ok(out)
    }

    /// [`HighLevelPolicy::goal_values`] through candle (the reference).
    pub fn goal_values_candle(
        &self,
        agent: usize,
        obs: &[f32],
        kinds: &SlotKinds,
    ) -> Result<[f32; N_SUBGOALS]> {
        let l = logits_of(&self.nets, agent, obs, kinds, None)?;
        let mut out = [0.0; N_SUBGOALS];
        crate::core::dist::log_softmax_row(&l[..N_SUBGOALS], &mut out);
        Ok(out)
    }
}

/// The adaptive trigger: the autoencoder on the low level's normalised features and the two
/// thresholds of Algorithm 1.
pub struct Trigger {
    pub ae: Autoencoder,
    pub thresholds: AdaptiveThresholds,
}

impl Trigger {
    /// `phi(o)` for a raw observation of an episode with slot kinds `kinds` (normalised by the
    /// low level's frozen normaliser), through candle; the team and the nodes use the host copy,
    /// [`Pipeline::trigger_features`].
    pub fn features(
        &self,
        low: &LowLevelPolicy,
        obs: &[f32],
        kinds: &SlotKinds,
    ) -> Result<Vec<f32>> {
        check_obs(obs, low.nets.spec.raw_obs_dim)?;
        let mut f = vec![0.0; low.nets.spec.obs_dim];
        low.nets.normalized_features(obs, kinds, &mut f);
        self.ae.encode_host(&f, 1)
    }

    /// Algorithm 1's verdict from the features and goal values of `o_t` and `o_{t+1}`.
    pub fn fires(&self, phi_t: &[f32], phi_next: &[f32], q_t: &[f32], q_next: &[f32]) -> bool {
        adaptive_fires(&self.thresholds, phi_t, phi_next, || kl_rows(q_t, q_next))
    }
}
