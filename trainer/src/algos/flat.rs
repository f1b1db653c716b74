//! The flat policy PPO and A2C train and evaluate: one actor-critic over the observation with
//! its normaliser ([`FlatPolicy`]), how a run folder's is rebuilt ([`load_flat_policy`]), the
//! training state both trainers checkpoint ([`FlatState`]), and the policy as an evaluation
//! controller ([`FlatController`]).

use crate::core::dist::{argmax_row, sample_row};
use crate::core::nn::write_input_row;
use crate::core::nn::{ActorCritic, PolicySpec};
use crate::core::normalize::RunningMeanStd;
use crate::core::optim::Adam;
use crate::core::rng::{derive, rng_for};
use crate::envs::doorkey::eval::Controller;
use crate::error::{Result, TrainerError};
use crate::harness::checkpoint::{load_into_varmap, Meta, MODEL_FILE};
use crate::harness::logger::EpisodeWindow;
use crate::harness::{Parts, TrainState};
use crate::pool::EnvPool;
use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use gmah_env::Action;
use gmah_env::ParallelEnv;
use rand_chacha::ChaCha8Rng;

/// A trained (or loaded) flat policy: the network and the observation normaliser.
pub struct FlatPolicy {
    pub varmap: VarMap,
    pub net: ActorCritic,
    pub norm: Option<RunningMeanStd>,
}

/// Builds the network for `obs_dim`/`n_actions` and `hidden`, initialised from `seed`.
pub fn build_policy(
    obs_dim: usize,
    n_actions: usize,
    hidden: &[usize],
    seed: u64,
) -> Result<FlatPolicy> {
    let varmap = VarMap::new();
    let spec = PolicySpec {
        obs_dim,
        n_goals: 0,
        n_agent_ids: 0,
        n_actions,
        hidden: hidden.to_vec(),
    };
    let net = ActorCritic::new(&spec, &varmap, &mut rng_for(seed, 0))?;
    Ok(FlatPolicy {
        varmap,
        net,
        norm: None,
    })
}

/// Loads the flat policy (PPO or A2C) of a run folder's last checkpoint.
pub fn load_flat_policy(run: &crate::harness::checkpoint::RunDir) -> Result<(FlatPolicy, Meta)> {
    let meta = run.meta()?;
    let bad = |msg: &str| TrainerError::BadRun {
        path: run.file(crate::harness::checkpoint::META_FILE),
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
    let mut policy = build_policy(obs_dim as usize, n_actions as usize, &hidden, 0)?;
    let model = run.load_checked(MODEL_FILE, &meta)?;
    load_into_varmap(&policy.varmap, &model, &run.file(MODEL_FILE), false)?;
    policy.norm = meta.obs_norm_for(obs_dim as usize, run)?;
    Ok((policy, meta))
}

/// The training state of a flat policy (PPO and A2C): network, optimiser, normaliser, RNG,
/// env pool and episode window.
pub struct FlatState<E: ParallelEnv> {
    pub policy: FlatPolicy,
    pub opt: Adam,
    pub rng: ChaCha8Rng,
    pub pool: EnvPool<E>,
    pub window: EpisodeWindow,
    hidden: Vec<usize>,
}

impl<E: ParallelEnv> FlatState<E> {
    /// `n_envs` single-agent envs from `make_env` and a fresh policy seeded from `seed`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        make_env: &dyn Fn() -> Result<E>,
        n_envs: usize,
        hidden: &[usize],
        norm_obs: bool,
        max_grad_norm: f64,
        log_window: usize,
        seed: u64,
        algorithm: &str,
    ) -> Result<Self> {
        let envs = (0..n_envs)
            .map(|_| make_env())
            .collect::<Result<Vec<E>>>()?;
        let spec = envs[0].spec();
        if spec.n_agents != 1 {
            return Err(TrainerError::Config(format!(
                "{algorithm} here is single-agent; the env has {} agents",
                spec.n_agents
            )));
        }
        let pool = EnvPool::new(envs, derive(seed, &[1]))?;
        let mut policy = build_policy(spec.observation_dim, spec.n_actions, hidden, seed)?;
        policy.norm = norm_obs.then(|| RunningMeanStd::new(spec.observation_dim));
        let opt = Adam::clipped(&policy.varmap, max_grad_norm)?;
        Ok(FlatState {
            policy,
            opt,
            rng: rng_for(seed, 2),
            pool,
            window: EpisodeWindow::new(log_window),
            hidden: hidden.to_vec(),
        })
    }
}

impl<E: ParallelEnv> TrainState for FlatState<E> {
    fn parts(&mut self) -> Parts<'_> {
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
    fn extra(&self) -> serde_json::Value {
        serde_json::json!({
            "obs_dim": self.policy.net.spec.obs_dim,
            "n_actions": self.policy.net.spec.n_actions,
            "hidden": self.hidden,
        })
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
        let src: &[f32] = match &self.policy.norm {
            Some(n) => {
                n.normalize(obs, &mut self.norm_buf);
                &self.norm_buf
            }
            None => obs,
        };
        write_input_row(&mut self.row, src, None, 0, None, 0);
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
