//! The flat policy PPO and A2C train and evaluate: one actor-critic over the observation with
//! its normaliser ([`FlatPolicy`]; the DoorKey GMAH levels' policies are ones too, the low
//! level's input carrying the subgoal one-hot), how a run folder's is rebuilt
//! ([`load_flat_policy`]), the training state PPO and A2C checkpoint and the DoorKey levels
//! hold beside their own ([`FlatState`]), and the policy as an evaluation controller
//! ([`FlatController`]).

use crate::core::dist::{argmax_row, sample_row};
use crate::core::nn::{write_input_row, ActorCritic, PolicySpec};
use crate::core::normalize::RunningMeanStd;
use crate::core::optim::Adam;
use crate::core::rng::{derive, rng_for};
use crate::envs::doorkey::eval::Controller;
use crate::error::{Result, TrainerError};
use crate::harness::checkpoint::{load_into_varmap, Meta, RunDir, META_FILE, MODEL_FILE};
use crate::harness::logger::EpisodeWindow;
use crate::harness::{Parts, TrainState};
use crate::pool::EnvPool;
use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use gmah_env::Action;
use gmah_env::ParallelEnv;
use rand_chacha::ChaCha8Rng;

/// A trained (or loaded) actor-critic and its observation normaliser: PPO's and A2C's policy,
/// and both DoorKey GMAH levels (the low level's input also carries the subgoal one-hot).
pub struct FlatPolicy {
    pub varmap: VarMap,
    pub net: ActorCritic,
    pub norm: Option<RunningMeanStd>,
}

impl FlatPolicy {
    /// The network of `spec`, initialised from `seed`, without a normaliser.
    pub fn new(spec: PolicySpec, seed: u64) -> Result<Self> {
        let varmap = VarMap::new();
        let net = ActorCritic::new(&spec, &varmap, &mut rng_for(seed, 0))?;
        Ok(FlatPolicy {
            varmap,
            net,
            norm: None,
        })
    }

    /// Writes `obs` normalised (as it is, without a normaliser) into `out`.
    pub fn normalize_into(&self, obs: &[f32], out: &mut [f32]) {
        crate::core::normalize::normalize_or_copy(self.norm.as_ref(), obs, out)
    }

    /// Writes `[normalised obs | one_hot(goal)]` into `row` (no normaliser update; no one-hot
    /// without a goal).
    pub fn write_row(
        &self,
        obs: &[f32],
        goal: Option<usize>,
        row: &mut [f32],
        scratch: &mut [f32],
    ) {
        let src: &[f32] = match &self.norm {
            Some(n) => {
                n.normalize(obs, scratch);
                &scratch[..obs.len()]
            }
            None => obs,
        };
        write_input_row(row, src, goal, self.net.spec.n_goals, None, 0);
    }

    /// Loads the network of `spec` from a run folder's last checkpoint (`meta` its meta).
    pub fn load(run: &RunDir, meta: &Meta, spec: PolicySpec) -> Result<Self> {
        let obs_dim = spec.obs_dim;
        let mut policy = FlatPolicy::new(spec, 0)?;
        let model = run.load_checked(MODEL_FILE, meta)?;
        load_into_varmap(&policy.varmap, &model, &run.file(MODEL_FILE), false)?;
        policy.norm = meta.obs_norm_for(obs_dim, run)?;
        Ok(policy)
    }
}

/// The spec of a flat policy over `obs_dim` observations (no goal, no agent id).
pub fn flat_spec(obs_dim: usize, n_actions: usize, hidden: &[usize]) -> PolicySpec {
    PolicySpec {
        obs_dim,
        n_goals: 0,
        n_agent_ids: 0,
        n_actions,
        hidden: hidden.to_vec(),
    }
}

/// Loads the flat policy (PPO, A2C or the DoorKey high level) of a run folder's last
/// checkpoint.
pub fn load_flat_policy(run: &RunDir) -> Result<(FlatPolicy, Meta)> {
    let meta = run.meta()?;
    let bad = |msg: &str| TrainerError::BadRun {
        path: run.file(META_FILE),
        msg: msg.to_string(),
    };
    let obs_dim = meta.extra["obs_dim"]
        .as_u64()
        .ok_or_else(|| bad("extra.obs_dim missing"))?;
    let n_actions = meta.extra["n_actions"]
        .as_u64()
        .ok_or_else(|| bad("extra.n_actions missing"))?;
    let hidden: Vec<usize> = serde_json::from_value(meta.extra["hidden"].clone())
        .map_err(|_| bad("extra.hidden missing"))?;
    let spec = flat_spec(obs_dim as usize, n_actions as usize, &hidden);
    let policy = FlatPolicy::load(run, &meta, spec)?;
    Ok((policy, meta))
}

/// The training state of one PPO- or A2C-trained policy: network, optimiser, normaliser, RNG,
/// env pool and episode window (the harness's [`Parts::single`]). PPO and A2C checkpoint it
/// as it is; the DoorKey GMAH levels hold it beside their own state.
pub struct FlatState<E: ParallelEnv> {
    pub policy: FlatPolicy,
    pub opt: Adam,
    pub rng: ChaCha8Rng,
    pub pool: EnvPool<E>,
    pub window: EpisodeWindow,
}

impl<E: ParallelEnv> FlatState<E> {
    /// A fresh policy of `spec` seeded from `seed` over `pool`, with a normaliser if
    /// `norm_obs` and an episode window of `window` episodes.
    pub fn new(
        pool: EnvPool<E>,
        spec: PolicySpec,
        norm_obs: bool,
        max_grad_norm: f64,
        window: usize,
        seed: u64,
    ) -> Result<Self> {
        let obs_dim = spec.obs_dim;
        let mut policy = FlatPolicy::new(spec, seed)?;
        policy.norm = norm_obs.then(|| RunningMeanStd::new(obs_dim));
        let opt = Adam::clipped(&policy.varmap, max_grad_norm)?;
        Ok(FlatState {
            policy,
            opt,
            rng: rng_for(seed, 2),
            pool,
            window: EpisodeWindow::new(window),
        })
    }

    /// `n_envs` single-agent envs from `make_env` (pool seed `derive(seed, [1])`) and a flat
    /// policy over their observations; `algorithm` names the trainer in the error.
    #[allow(clippy::too_many_arguments)]
    pub fn single_agent(
        make_env: &dyn Fn() -> Result<E>,
        n_envs: usize,
        hidden: &[usize],
        norm_obs: bool,
        max_grad_norm: f64,
        window: usize,
        seed: u64,
        algorithm: &str,
    ) -> Result<Self> {
        let pool = EnvPool::from_factory(make_env, n_envs, derive(seed, &[1]))?;
        let spec = pool.spec();
        if spec.n_agents != 1 {
            return Err(TrainerError::Config(format!(
                "{algorithm} here is single-agent; the env has {} agents",
                spec.n_agents
            )));
        }
        let policy = flat_spec(spec.observation_dim, spec.n_actions, hidden);
        FlatState::new(pool, policy, norm_obs, max_grad_norm, window, seed)
    }

    /// The checkpoint's parts: one network, its optimiser, no target.
    pub fn single_parts(&mut self) -> Parts<'_> {
        Parts::single(
            &self.policy.varmap,
            &mut self.opt,
            &mut self.rng,
            &mut self.policy.norm,
            &mut self.pool,
            &mut self.window,
        )
    }

    /// What [`load_flat_policy`] rebuilds the network from.
    pub fn flat_extra(&self) -> serde_json::Value {
        let spec = &self.policy.net.spec;
        serde_json::json!({
            "obs_dim": spec.obs_dim,
            "n_actions": spec.n_actions,
            "hidden": spec.hidden,
        })
    }
}

impl<E: ParallelEnv> TrainState for FlatState<E> {
    fn parts(&mut self) -> Parts<'_> {
        self.single_parts()
    }

    fn extra(&self) -> serde_json::Value {
        self.flat_extra()
    }
}

/// A flat policy as a controller (sampling, or argmax when `greedy`).
pub struct FlatController<'a> {
    pub policy: &'a FlatPolicy,
    pub rng: ChaCha8Rng,
    pub greedy: bool,
    row: Vec<f32>,
    norm_buf: Vec<f32>,
}

impl<'a> FlatController<'a> {
    pub fn new(policy: &'a FlatPolicy, rng: ChaCha8Rng, greedy: bool) -> Self {
        FlatController {
            row: vec![0.0; policy.net.input_dim()],
            norm_buf: vec![0.0; policy.net.spec.obs_dim],
            policy,
            rng,
            greedy,
        }
    }
}

impl<E: ParallelEnv> Controller<E> for FlatController<'_> {
    fn reset(&mut self, _env: &E) -> Result<()> {
        Ok(())
    }

    fn act(&mut self, _env: &E, obs: &[f32]) -> Result<Action> {
        self.policy
            .write_row(obs, None, &mut self.row, &mut self.norm_buf);
        let x = Tensor::from_slice(&self.row, (1, self.row.len()), &Device::Cpu)?;
        let logits = self
            .policy
            .net
            .logits(&x)?
            .flatten_all()?
            .to_vec1::<f32>()?;
        let a = if self.greedy {
            argmax_row(&logits)
        } else {
            let mut s = vec![0.0; logits.len()];
            sample_row(&logits, &mut s, &mut self.rng).0
        };
        Ok(a as Action)
    }
}
