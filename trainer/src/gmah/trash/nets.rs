//! The per-agent network bundle both Trash-Grid levels use: one actor-critic shared by all
//! agents with an agent-id one-hot in its input (SPEC §3.1's default), or one actor-critic per
//! agent (the option), each with its own optimiser.
//!
//! Input row: `[normalised features | one_hot(goal) (low level only) | one_hot(agent) (shared
//! only)]`, where the features are the raw observation or its egocentric transform
//! ([`egocentric`], the default; a documented deviation: the paper feeds the normalised
//! observation). Checkpoint names: shared `actor.*` / `critic.*`; per agent `agent<i>/actor.*`.
//!
//! The features ([`egocentric`], [`SlotKinds`]) are Trash-Grid's adapter,
//! [`crate::envs::trash::features`]; they are re-exported here.

use std::collections::HashMap;
use std::path::Path;

use candle_core::Tensor;
use candle_nn::VarMap;

use crate::core::dense::HostActorCritic;
use crate::core::nn::{write_input_row, ActorCritic, PolicySpec};
use crate::core::normalize::RunningMeanStd;
use crate::core::optim::Adam;
use crate::core::rng::rng_for;
pub use crate::envs::trash::features::{
    egocentric, egocentric_dim, egocentric_dim_with, egocentric_with, rotate, Contest, SlotKinds,
    MAX_SLOTS,
};
use crate::error::{Result, TrainerError};
use crate::harness::checkpoint::load_into_varmap;
use crate::harness::{Net, Optim};

/// Shapes of a bundle (stored in `meta.json` as `extra.nets`).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct NetsSpec {
    /// Width of the features the network sees (after the transform).
    pub obs_dim: usize,
    /// Width of the environment's raw observation.
    pub raw_obs_dim: usize,
    /// Number of agents and trash slots of the environment (its observation layout).
    pub env_agents: usize,
    pub env_trash: usize,
    /// K1, the number of small trash. Only used for [`SlotKinds::seeded`], the fallback when a
    /// caller cannot know an episode's first observation (seeded layouts put the K1 small
    /// trash first; explicit layouts may not).
    pub env_small: usize,
    /// Apply [`egocentric`] to the raw observation.
    pub egocentric: bool,

    /// 4 for the low level (goal one-hot), 0 for the high level.
    pub n_goals: usize,
    pub n_actions: usize,
    pub n_agents: usize,
    pub hidden: Vec<usize>,
    /// One network for all agents (with agent id) or one per agent.
    pub shared: bool,
    /// The low level's actions are masked by the env's action mask read from the observation
    /// (`LowConfig::action_mask`); bundles written before it existed read `false`.
    #[serde(default)]
    pub action_mask: bool,
    /// The "who is nearer" trash features of [`Contest`] (issue 13's allocation variant);
    /// bundles written before it existed, and runs without it, have none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub contest: Option<Contest>,
}

/// Largest feature width [`AgentNets`] handles.
pub const MAX_FEATURES: usize = 512;

/// The checkpoint prefix of network `i`: none for a shared network, `agent<i>/` otherwise.
fn agent_prefix(shared: bool, i: usize) -> String {
    if shared {
        String::new()
    } else {
        format!("agent{i}/")
    }
}

/// The networks and the (frozen at use) observation normaliser.
pub struct AgentNets {
    pub spec: NetsSpec,
    pub varmaps: Vec<VarMap>,
    pub nets: Vec<ActorCritic>,
    pub norm: Option<RunningMeanStd>,
}

impl AgentNets {
    /// Declares and orthogonally initialises the networks from `seed`.
    pub fn new(spec: &NetsSpec, seed: u64) -> Result<Self> {
        if spec.n_agents == 0 {
            return Err(TrainerError::Config(
                "a bundle needs at least one agent".into(),
            ));
        }
        let count = if spec.shared { 1 } else { spec.n_agents };
        let mut varmaps = Vec::new();
        let mut nets = Vec::new();
        for i in 0..count {
            let vm = VarMap::new();
            if spec.obs_dim > MAX_FEATURES {
                return Err(TrainerError::Config(format!(
                    "observation features {} exceed {MAX_FEATURES}",
                    spec.obs_dim
                )));
            }
            let ps = PolicySpec {
                obs_dim: spec.obs_dim,
                n_goals: spec.n_goals,
                n_agent_ids: if spec.shared { spec.n_agents } else { 0 },
                n_actions: spec.n_actions,
                hidden: spec.hidden.clone(),
            };
            nets.push(ActorCritic::new(
                &ps,
                &vm,
                &mut rng_for(seed, 100 + i as u64),
            )?);
            varmaps.push(vm);
        }
        Ok(AgentNets {
            spec: spec.clone(),
            varmaps,
            nets,
            norm: None,
        })
    }

    /// Index of the network agent `agent` uses.
    pub fn net_of(&self, agent: usize) -> usize {
        if self.spec.shared {
            0
        } else {
            agent
        }
    }

    pub fn input_dim(&self) -> usize {
        self.nets[0].input_dim()
    }

    /// The slot kinds of a seeded layout of the bundle's environment: the fallback for a
    /// caller that cannot see an episode's first observation (see [`SlotKinds`]).
    pub fn seeded_kinds(&self) -> SlotKinds {
        SlotKinds::seeded(self.spec.env_trash, self.spec.env_small)
    }

    /// The slot kinds of the episode whose first (reset) observation is `first_obs`.
    pub fn kinds_from_first_observation(&self, first_obs: &[f32]) -> Result<SlotKinds> {
        SlotKinds::from_reset_observation(first_obs, self.spec.env_agents, self.spec.env_trash)
    }

    /// The features of a raw observation of an episode with slot kinds `kinds` (`obs_dim`
    /// values into `out`; `kinds` is unused without the egocentric transform).
    pub fn features(&self, raw: &[f32], kinds: &SlotKinds, out: &mut [f32]) {
        if self.spec.egocentric {
            egocentric_with(
                raw,
                self.spec.env_agents,
                self.spec.env_trash,
                kinds,
                self.spec.contest.as_ref(),
                out,
            );
        } else {
            out[..raw.len()].copy_from_slice(raw);
        }
    }

    /// The normalised features of a raw observation (what the network and the trigger see).
    pub fn normalized_features(&self, raw: &[f32], kinds: &SlotKinds, out: &mut [f32]) {
        let mut f = [0.0f32; MAX_FEATURES];
        let d = self.spec.obs_dim;
        self.features(raw, kinds, &mut f[..d]);
        crate::core::normalize::normalize_or_copy(self.norm.as_ref(), &f[..d], &mut out[..d]);
    }

    /// Writes agent `agent`'s input row for the raw observation `obs` of an episode with slot
    /// kinds `kinds` (transformed, then normalised with the frozen normaliser) into `row`.
    /// `_scratch` is unused (kept for call sites that pass a buffer).
    pub fn write_row(
        &self,
        obs: &[f32],
        kinds: &SlotKinds,
        goal: Option<usize>,
        agent: usize,
        row: &mut [f32],
        _scratch: &mut [f32],
    ) {
        let mut f = [0.0f32; MAX_FEATURES];
        let d = self.spec.obs_dim;
        self.normalized_features(obs, kinds, &mut f[..d]);
        let src = &f[..d];
        let (ids, id) = if self.spec.shared {
            (self.spec.n_agents, Some(agent))
        } else {
            (0, None)
        };
        write_input_row(row, src, goal, self.spec.n_goals, id, ids);
    }

    /// Host snapshots of the networks for the forwards of one rollout or team episode batch
    /// ([`HostNets::forward`]: candle's outputs to float rounding, without a tensor per call).
    pub fn host(&self) -> Result<HostNets> {
        Ok(HostNets {
            nets: self
                .nets
                .iter()
                .map(HostActorCritic::of)
                .collect::<Result<_>>()?,
            shared: self.spec.shared,
            input_dim: self.input_dim(),
            n_actions: self.spec.n_actions,
        })
    }

    /// One Adam per network.
    pub fn optimizers(&self, max_grad_norm: f64) -> Result<Vec<Adam>> {
        self.varmaps
            .iter()
            .map(|vm| Adam::clipped(vm, max_grad_norm))
            .collect()
    }

    fn prefix(&self, i: usize) -> String {
        agent_prefix(self.spec.shared, i)
    }

    /// Every parameter store under its checkpoint prefix: `outer` (e.g. `high/` in the mixer's
    /// folder) + `agent<i>/` for one network per agent, nothing for a shared one.
    pub fn named(&self, outer: &str) -> Vec<Net<'_>> {
        self.varmaps
            .iter()
            .enumerate()
            .map(|(i, vm)| Net {
                prefix: format!("{outer}{}", self.prefix(i)),
                varmap: vm,
            })
            .collect()
    }

    /// [`AgentNets::named`], [`AgentNets::named_optims`] and the normaliser at once, for a
    /// [`crate::harness::Parts`] (which borrows them together).
    pub fn parts<'a>(
        &'a mut self,
        outer: &str,
        opts: &'a mut [Adam],
    ) -> (Vec<Net<'a>>, Vec<Optim<'a>>, &'a mut Option<RunningMeanStd>) {
        let prefix = |i: usize| format!("{outer}{}", agent_prefix(self.spec.shared, i));
        let optims = opts
            .iter_mut()
            .enumerate()
            .map(|(i, adam)| Optim {
                prefix: prefix(i),
                adam,
            })
            .collect();
        let nets = self
            .varmaps
            .iter()
            .enumerate()
            .map(|(i, vm)| Net {
                prefix: prefix(i),
                varmap: vm,
            })
            .collect();
        (nets, optims, &mut self.norm)
    }

    /// The optimisers of [`AgentNets::named`]'s stores, under the same prefixes.
    pub fn named_optims<'a>(&self, outer: &str, opts: &'a mut [Adam]) -> Vec<Optim<'a>> {
        opts.iter_mut()
            .enumerate()
            .map(|(i, adam)| Optim {
                prefix: format!("{outer}{}", self.prefix(i)),
                adam,
            })
            .collect()
    }

    /// Loads parameters saved under [`AgentNets::named`]'s prefixes (under `outer` + the usual names), e.g.
    /// `outer = "high/"` for the fine-tuned copy in the mixer's folder. Tensors not starting with
    /// `outer` are ignored; among those that do, every one must belong to the bundle.
    pub fn load(&self, tensors: &HashMap<String, Tensor>, outer: &str, path: &Path) -> Result<()> {
        for (i, vm) in self.varmaps.iter().enumerate() {
            let p = format!("{outer}{}", self.prefix(i));
            let sub: HashMap<String, Tensor> = tensors
                .iter()
                .filter_map(|(k, v)| k.strip_prefix(&p).map(|s| (s.to_string(), v.clone())))
                .filter(|(k, _)| self.spec.shared || !k.starts_with("agent"))
                .collect();
            load_into_varmap(vm, &sub, path, true)?;
        }
        let mine: std::collections::HashSet<String> = self
            .named("")
            .iter()
            .flat_map(|n| {
                let data = n.varmap.data().lock().expect("var map lock poisoned");
                data.keys()
                    .map(|k| format!("{}{k}", n.prefix))
                    .collect::<Vec<_>>()
            })
            .collect();
        if let Some(extra) = tensors
            .keys()
            .filter_map(|k| k.strip_prefix(outer))
            .filter(|k| !k.starts_with("trigger.") && !k.starts_with("mixer."))
            .find(|k| !mine.contains(*k))
        {
            return Err(TrainerError::UnexpectedTensor {
                path: path.to_path_buf(),
                tensor: format!("{outer}{extra}"),
            });
        }
        Ok(())
    }

    /// A deep copy (same weights, separate variables), e.g. a target network.
    pub fn deep_clone(&self) -> Result<Self> {
        let c = AgentNets::new(&self.spec, 0)?;
        for (dst, src) in c.varmaps.iter().zip(&self.varmaps) {
            crate::core::optim::hard_update(
                &crate::core::optim::named_vars(dst),
                &crate::core::optim::named_vars(src),
            )?;
        }
        Ok(AgentNets {
            norm: self.norm.clone(),
            ..c
        })
    }
}

/// Host copies of an [`AgentNets`]' networks, valid while their parameters do not change (one
/// rollout); see [`AgentNets::host`].
pub struct HostNets {
    nets: Vec<HostActorCritic>,
    shared: bool,
    input_dim: usize,
    n_actions: usize,
}

impl HostNets {
    /// Forward of rows whose agents are `agents` (one per row): `(logits, values)` in row order.
    pub fn forward(&mut self, rows: &[f32], agents: &[usize]) -> (Vec<f32>, Vec<f32>) {
        let (w, na) = (self.input_dim, self.n_actions);
        if self.shared {
            let (l, v) = self.nets[0].forward(rows, agents.len());
            return (l.to_vec(), v.to_vec());
        }
        let mut logits = vec![0.0; agents.len() * na];
        let mut values = vec![0.0; agents.len()];
        for (k, net) in self.nets.iter_mut().enumerate() {
            let idx: Vec<usize> = (0..agents.len()).filter(|&i| agents[i] == k).collect();
            if idx.is_empty() {
                continue;
            }
            let mut sub = Vec::with_capacity(idx.len() * w);
            for &i in &idx {
                sub.extend_from_slice(&rows[i * w..(i + 1) * w]);
            }
            let (l, v) = net.forward(&sub, idx.len());
            for (j, &i) in idx.iter().enumerate() {
                logits[i * na..(i + 1) * na].copy_from_slice(&l[j * na..(j + 1) * na]);
                values[i] = v[j];
            }
        }
        (logits, values)
    }
}
