//! Networks on candle: a ReLU [`Mlp`] and the goal-conditioned [`ActorCritic`] every policy
//! gradient algorithm here uses.
//!
//! Parameter names are stable (`<prefix>.<layer>.weight` / `.bias`, e.g. `actor.0.weight`) so that
//! checkpoints stay loadable. Weights are `[out, in]` like `candle_nn::Linear` and PyTorch.
//! ReLU, not tanh: candle's CPU tanh is scalar libm and dominates small updates (SPEC §4.5).

use candle_core::{Module, Tensor, Var};
use candle_nn::{Init, Linear, VarBuilder, VarMap};
use rand_chacha::ChaCha8Rng;

use crate::core::init::orthogonal;
use crate::error::{Result, TrainerError};

/// The largest MLP this crate builds (64M parameters, 256 MB of f32).
pub const MAX_PARAMS: u64 = 1 << 26;

/// A multi-layer perceptron: Linear, ReLU, ..., Linear (no activation on the output).
#[derive(Debug, Clone)]
pub struct Mlp {
    layers: Vec<Linear>,
    /// Full parameter names, (weight, bias) per layer.
    names: Vec<(String, String)>,
    dims: Vec<usize>,
}

impl Mlp {
    /// Declares the layers `dims[0] -> dims[1] -> ... -> dims[last]` under `vb`'s prefix. The
    /// values are zeros until [`Mlp::init_orthogonal`] (or a checkpoint load) fills them.
    pub fn new(vb: VarBuilder, dims: &[usize]) -> Result<Self> {
        if dims.len() < 2 || dims.contains(&0) {
            return Err(TrainerError::Config(format!(
                "an MLP needs at least two non-zero layer sizes, got {dims:?}"
            )));
        }
        // Refuse sizes that cannot be allocated (a corrupt or absurd config or meta.json)
        // before asking for the memory: an allocation failure aborts the process.
        let params = dims.windows(2).try_fold(0u64, |acc, w| {
            (w[0] as u64)
                .checked_mul(w[1] as u64)
                .and_then(|p| p.checked_add(w[1] as u64))
                .and_then(|p| p.checked_add(acc))
        });
        if params.is_none_or(|p| p > MAX_PARAMS) {
            return Err(TrainerError::Config(format!(
                "an MLP of layer sizes {dims:?} has more than {MAX_PARAMS} parameters"
            )));
        }
        let mut layers = Vec::new();
        let mut names = Vec::new();
        for (i, w) in dims.windows(2).enumerate() {
            let lvb = vb.pp(i.to_string());
            let weight = lvb.get_with_hints((w[1], w[0]), "weight", Init::Const(0.0))?;
            let bias = lvb.get_with_hints(w[1], "bias", Init::Const(0.0))?;
            layers.push(Linear::new(weight, Some(bias)));
            let p = lvb.prefix();
            names.push((format!("{p}.weight"), format!("{p}.bias")));
        }
        Ok(Mlp {
            layers,
            names,
            dims: dims.to_vec(),
        })
    }

    /// Orthogonal weights (gain `hidden_gain` on hidden layers, `out_gain` on the last), zero
    /// biases: CleanRL's `layer_init`. `varmap` must be the one `vb` was built from.
    pub fn init_orthogonal(
        &self,
        varmap: &VarMap,
        hidden_gain: f64,
        out_gain: f64,
        rng: &mut ChaCha8Rng,
    ) -> Result<()> {
        let data = varmap.data().lock().expect("var map lock poisoned");
        let n = self.layers.len();
        for (i, (wname, bname)) in self.names.iter().enumerate() {
            let (din, dout) = (self.dims[i], self.dims[i + 1]);
            let gain = if i + 1 == n { out_gain } else { hidden_gain };
            let w = orthogonal(dout, din, gain, rng);
            let var = lookup(&data, wname)?;
            var.set(&Tensor::from_vec(w, (dout, din), var.device())?)?;
            let var = lookup(&data, bname)?;
            var.set(&Tensor::zeros(dout, var.dtype(), var.device())?)?;
        }
        Ok(())
    }

    /// Input width.
    pub fn in_dim(&self) -> usize {
        self.dims[0]
    }

    /// Output width.
    pub fn out_dim(&self) -> usize {
        self.dims[self.dims.len() - 1]
    }

    /// Layer widths, input first.
    pub fn dims(&self) -> &[usize] {
        &self.dims
    }

    /// Full parameter names, (weight, bias) per layer.
    pub fn param_names(&self) -> &[(String, String)] {
        &self.names
    }

    /// Host copies of the parameters, `[weight 0, bias 0, weight 1, ...]` (weights `[out, in]`
    /// row-major), named as [`Mlp::param_names`] in that order.
    pub fn host_params(&self) -> Result<(Vec<String>, Vec<Vec<f32>>)> {
        let mut names = Vec::new();
        let mut values = Vec::new();
        for (layer, (w, b)) in self.layers.iter().zip(&self.names) {
            names.push(w.clone());
            values.push(layer.weight().flatten_all()?.to_vec1::<f32>()?);
            names.push(b.clone());
            let bias = layer
                .bias()
                .ok_or_else(|| TrainerError::Config(format!("layer `{b}` has no bias")))?;
            values.push(bias.to_vec1::<f32>()?);
        }
        Ok((names, values))
    }
}

fn lookup<'a>(data: &'a std::collections::HashMap<String, Var>, name: &str) -> Result<&'a Var> {
    data.get(name)
        .ok_or_else(|| TrainerError::Config(format!("parameter `{name}` is not in the var map")))
}

impl Module for Mlp {
    /// `[batch, in] -> [batch, out]`.
    fn forward(&self, xs: &Tensor) -> candle_core::Result<Tensor> {
        let mut x = xs.clone();
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(&x)?;
            if i != last {
                x = x.relu()?;
            }
        }
        Ok(x)
    }
}

/// Sizes of a (possibly goal-conditioned, possibly multi-agent) actor-critic.
///
/// The network input is `[obs (normalised) | goal one-hot | agent-id one-hot]`, i.e.
/// `obs_dim + n_goals + n_agent_ids` wide; `n_goals = 0` and `n_agent_ids = 0` give a plain
/// policy. The caller assembles input rows (see [`ActorCritic::input_dim`]).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct PolicySpec {
    pub obs_dim: usize,
    pub n_goals: usize,
    pub n_agent_ids: usize,
    pub n_actions: usize,
    pub hidden: Vec<usize>,
}

/// Separate actor and critic MLPs (CleanRL `ppo.py`'s `Agent`), under `actor.*` and `critic.*`.
#[derive(Debug, Clone)]
pub struct ActorCritic {
    pub actor: Mlp,
    pub critic: Mlp,
    pub spec: PolicySpec,
}

impl ActorCritic {
    /// Declares the networks in `varmap` and initialises them orthogonally from `rng`
    /// (gains: sqrt 2 hidden, 0.01 actor output, 1 critic output, as CleanRL).
    pub fn new(spec: &PolicySpec, varmap: &VarMap, rng: &mut ChaCha8Rng) -> Result<Self> {
        let vb =
            VarBuilder::from_varmap(varmap, candle_core::DType::F32, &candle_core::Device::Cpu);
        let input = spec.obs_dim + spec.n_goals + spec.n_agent_ids;
        let mut adims = vec![input];
        adims.extend(&spec.hidden);
        let mut cdims = adims.clone();
        adims.push(spec.n_actions);
        cdims.push(1);
        let actor = Mlp::new(vb.pp("actor"), &adims)?;
        let critic = Mlp::new(vb.pp("critic"), &cdims)?;
        let sqrt2 = 2f64.sqrt();
        actor.init_orthogonal(varmap, sqrt2, 0.01, rng)?;
        critic.init_orthogonal(varmap, sqrt2, 1.0, rng)?;
        Ok(ActorCritic {
            actor,
            critic,
            spec: spec.clone(),
        })
    }

    /// Width of one input row.
    pub fn input_dim(&self) -> usize {
        self.actor.in_dim()
    }

    /// `[batch, input] -> [batch, n_actions]` logits.
    pub fn logits(&self, x: &Tensor) -> Result<Tensor> {
        Ok(self.actor.forward(x)?)
    }

    /// `[batch, input] -> [batch]` state values.
    pub fn value(&self, x: &Tensor) -> Result<Tensor> {
        Ok(self.critic.forward(x)?.squeeze(1)?)
    }
}

/// Writes `[obs | one_hot(goal) | one_hot(agent)]` into `row` (`obs.len() + n_goals + n_agents`).
pub fn write_input_row(
    row: &mut [f32],
    obs: &[f32],
    goal: Option<usize>,
    n_goals: usize,
    agent: Option<usize>,
    n_agents: usize,
) {
    let d = obs.len();
    row[..d].copy_from_slice(obs);
    row[d..].iter_mut().for_each(|x| *x = 0.0);
    if let Some(g) = goal {
        if g < n_goals {
            row[d + g] = 1.0;
        }
    }
    if let Some(a) = agent {
        if a < n_agents {
            row[d + n_goals + a] = 1.0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn names_shapes_and_forward() {
        let varmap = VarMap::new();
        let spec = PolicySpec {
            obs_dim: 5,
            n_goals: 3,
            n_agent_ids: 2,
            n_actions: 4,
            hidden: vec![16, 16],
        };
        let net = ActorCritic::new(&spec, &varmap, &mut ChaCha8Rng::seed_from_u64(0)).unwrap();
        let data = varmap.data().lock().unwrap();
        let mut names: Vec<_> = data.keys().cloned().collect();
        names.sort();
        assert_eq!(names.len(), 12);
        assert!(names.contains(&"actor.0.weight".to_string()));
        assert_eq!(data["actor.0.weight"].dims(), &[16, 10]);
        assert_eq!(data["critic.2.weight"].dims(), &[1, 16]);
        drop(data);
        let x = Tensor::ones((3, 10), candle_core::DType::F32, &candle_core::Device::Cpu).unwrap();
        assert_eq!(net.logits(&x).unwrap().dims(), &[3, 4]);
        assert_eq!(net.value(&x).unwrap().dims(), &[3]);
    }

    #[test]
    fn input_row_layout() {
        let mut row = vec![9.0; 7];
        write_input_row(&mut row, &[1.0, 2.0], Some(1), 3, Some(0), 2);
        assert_eq!(row, vec![1.0, 2.0, 0.0, 1.0, 0.0, 1.0, 0.0]);
    }
}
