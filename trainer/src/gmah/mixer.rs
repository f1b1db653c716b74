//! GMAH's goal mixing network (SPEC §3.4; QMIX's monotonic mixer with the high-level
//! policies' goal values as its agent utilities). The Trash-Grid stage that fine-tunes it is
//! [`crate::gmah::trash::mix`].
//!
//! ONE hypernetwork trunk on the global state, `h = relu(W_t s' + b_t)` with
//! `s' = state * STATE_SCALE`, and separate linear heads on `h`: `|W1|` (`[N, E]`), `b1`
//! (`[E]`), `|W2|` (`[E]`), and the final bias `b2 = V(h)`, a ReLU head
//! (`Linear -> ReLU -> Linear`, QMIX's `V(s)`). Then `Q_tot = elu(q . |W1| + b1) . |W2| + b2`
//! for the agents' goal values `q = (Q_1, .., Q_N)`. Every path from `q` to `Q_tot` multiplies
//! non-negative weights and the increasing ELU, so `dQ_tot / dQ_i >= 0` (tested in
//! `tests/trash_mixer.rs`).

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{VarBuilder, VarMap};
use serde::{Deserialize, Serialize};

use crate::core::nn::Mlp;
use crate::core::optim::{hard_update, named_vars};
use crate::core::rng::rng_for;
use crate::error::Result;
use crate::harness::checkpoint::load_into_varmap;

/// Scale applied to the global state before the trunk: Trash-Grid's state holds cell codes
/// 0..=4 and loads/directions 0..=3, so `/ 4` keeps every input in [0, 1].
pub const STATE_SCALE: f64 = 0.25;

/// Shapes of the mixer (in `meta.json` as `extra.mixer`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct MixerSpec {
    pub state_dim: usize,
    pub n_agents: usize,
    /// Trunk width (QMIX `hypernet_embed`: 64).
    pub hyper_hidden: usize,
    /// Mixing width E (QMIX `mixing_embed_dim`: 32).
    pub embed: usize,
}

/// The monotonic goal mixing network (see the module docs).
pub struct GoalMixer {
    pub spec: MixerSpec,
    pub varmap: VarMap,
    trunk: Mlp,
    w1: Mlp,
    b1: Mlp,
    w2: Mlp,
    v: Mlp,
}

impl GoalMixer {
    /// Declares the mixer under `mixer.*` and initialises it from `seed` (orthogonal, ReLU
    /// gains; heads gain 1).
    pub fn new(spec: &MixerSpec, seed: u64) -> Result<Self> {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu).pp("mixer");
        let (h, e, n) = (spec.hyper_hidden, spec.embed, spec.n_agents);
        let trunk = Mlp::new(vb.pp("trunk"), &[spec.state_dim, h])?;
        let w1 = Mlp::new(vb.pp("w1"), &[h, n * e])?;
        let b1 = Mlp::new(vb.pp("b1"), &[h, e])?;
        let w2 = Mlp::new(vb.pp("w2"), &[h, e])?;
        let v = Mlp::new(vb.pp("v"), &[h, e, 1])?;
        let mut rng = rng_for(seed, 40);
        let g = 2f64.sqrt();
        trunk.init_orthogonal(&varmap, g, g, &mut rng)?;
        for m in [&w1, &b1, &w2] {
            m.init_orthogonal(&varmap, 1.0, 1.0, &mut rng)?;
        }
        v.init_orthogonal(&varmap, g, 1.0, &mut rng)?;
        Ok(GoalMixer {
            spec: spec.clone(),
            varmap,
            trunk,
            w1,
            b1,
            w2,
            v,
        })
    }

    /// `Q_tot` for `qs [batch, N]` and `states [batch, state_dim]` -> `[batch]`.
    pub fn forward(&self, qs: &Tensor, states: &Tensor) -> Result<Tensor> {
        let (b, n) = qs.dims2()?;
        let e = self.spec.embed;
        let h = self.trunk.forward(&(states * STATE_SCALE)?)?.relu()?; // [b, H]
        let w1 = self.w1.forward(&h)?.abs()?.reshape((b, n, e))?; // [b, N, E]
        let b1 = self.b1.forward(&h)?.reshape((b, 1, e))?; // [b, 1, E]
        let w2 = self.w2.forward(&h)?.abs()?.reshape((b, e, 1))?; // [b, E, 1]
        let b2 = self.v.forward(&h)?.reshape((b, 1, 1))?; // [b, 1, 1]
        let hidden = (qs.reshape((b, 1, n))?.matmul(&w1)? + b1)?.elu(1.0)?; // [b, 1, E]
        Ok((hidden.matmul(&w2)? + b2)?.reshape(b)?)
    }

    /// `Q_tot` of one joint step (host values).
    pub fn q_tot(&self, state: &[f32], qs: &[f32]) -> Result<f32> {
        let s = Tensor::from_slice(state, (1, state.len()), &Device::Cpu)?;
        let q = Tensor::from_slice(qs, (1, qs.len()), &Device::Cpu)?;
        Ok(self.forward(&q, &s)?.to_vec1::<f32>()?[0])
    }

    /// A copy with the same weights (separate variables).
    pub fn deep_clone(&self) -> Result<Self> {
        let c = GoalMixer::new(&self.spec, 0)?;
        hard_update(&named_vars(&c.varmap), &named_vars(&self.varmap))?;
        Ok(c)
    }

    /// Loads `mixer.*` tensors (others are ignored).
    pub fn load(&self, tensors: &HashMap<String, Tensor>, path: &Path) -> Result<()> {
        load_into_varmap(&self.varmap, tensors, path, true)
    }
}
