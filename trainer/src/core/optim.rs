//! Adam with global grad-norm clipping and a linear learning-rate schedule, on the host.
//!
//! candle-nn's AdamW keeps its moments private, so it cannot be checkpointed, and candle has no
//! grad-norm clipping (SPEC §4.5). This Adam is PyTorch's `torch.optim.Adam` (no weight decay):
//! `m = b1 m + (1-b1) g`, `v = b2 v + (1-b2) g^2`,
//! `p -= lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)`.
//! The update runs in one fused host loop per parameter (the nets here are tens of thousands of
//! weights, so this costs less than the ten small candle ops per tensor it replaces).

use std::collections::HashMap;

use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};
use candle_nn::VarMap;

use crate::error::{expect_tensor, Result, TrainerError};

/// Adam hyper-parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AdamParams {
    pub beta1: f64,
    pub beta2: f64,
    /// CleanRL's PPO uses 1e-5 (PyTorch's default is 1e-8).
    pub eps: f64,
    /// Clip the global L2 norm of all gradients to this (`None`: no clipping).
    pub max_grad_norm: Option<f64>,
}

impl Default for AdamParams {
    fn default() -> Self {
        AdamParams {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-5,
            max_grad_norm: Some(0.5),
        }
    }
}

struct Slot {
    name: String,
    var: Var,
    m: Vec<f32>,
    v: Vec<f32>,
}

/// Adam over every variable of a [`VarMap`] (in name order, so runs are reproducible).
pub struct Adam {
    slots: Vec<Slot>,
    pub params: AdamParams,
    /// Number of steps taken (PyTorch's `state['step']`).
    pub step_t: u64,
}

/// Sorted `(name, var)` pairs of a var map.
pub fn named_vars(varmap: &VarMap) -> Vec<(String, Var)> {
    let data = varmap.data().lock().expect("var map lock poisoned");
    let mut v: Vec<(String, Var)> = data.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

/// Global L2 norm of a set of gradient vectors (`torch.nn.utils.clip_grad_norm_`'s total norm).
pub fn global_norm(grads: &[Vec<f32>]) -> f64 {
    grads
        .iter()
        .flat_map(|g| g.iter())
        .map(|&x| (x as f64) * (x as f64))
        .sum::<f64>()
        .sqrt()
}

/// The factor `clip_grad_norm_` multiplies every gradient by: `min(1, max / (norm + 1e-6))`.
pub fn clip_coef(norm: f64, max_norm: f64) -> f64 {
    (max_norm / (norm + 1e-6)).min(1.0)
}

impl Adam {
    /// Adam at the default settings with the gradient norm clipped to `max_grad_norm` (what
    /// every PPO-family trainer here uses).
    pub fn clipped(varmap: &VarMap, max_grad_norm: f64) -> Result<Self> {
        let params = AdamParams {
            max_grad_norm: Some(max_grad_norm),
            ..AdamParams::default()
        };
        Adam::new(varmap, params)
    }

    pub fn new(varmap: &VarMap, params: AdamParams) -> Result<Self> {
        let mut slots = Vec::new();
        for (name, var) in named_vars(varmap) {
            let n = var.elem_count();
            slots.push(Slot {
                name,
                var,
                m: vec![0.0; n],
                v: vec![0.0; n],
            });
        }
        Ok(Adam {
            slots,
            params,
            step_t: 0,
        })
    }

    /// One step at learning rate `lr`. Variables without a gradient (not in the loss) keep their
    /// value and moments. Returns the global gradient norm before clipping.
    pub fn step(&mut self, grads: &GradStore, lr: f64) -> Result<f64> {
        let mut gs: Vec<Vec<f32>> = Vec::with_capacity(self.slots.len());
        for s in &self.slots {
            gs.push(match grads.get(s.var.as_tensor()) {
                Some(g) => g.flatten_all()?.to_vec1::<f32>()?,
                None => Vec::new(),
            });
        }
        let mut params = self.read_params()?;
        let norm = self.step_host(&mut params, &gs, lr);
        for (s, (p, g)) in self.slots.iter().zip(params.into_iter().zip(&gs)) {
            if !g.is_empty() {
                let shape = s.var.shape().clone();
                s.var.set(&Tensor::from_vec(p, shape, s.var.device())?)?;
            }
        }
        Ok(norm)
    }

    /// The parameter names, in the order of [`Adam::read_params`] and [`Adam::step_host`].
    pub fn param_names(&self) -> Vec<String> {
        self.slots.iter().map(|s| s.name.clone()).collect()
    }

    /// Copies of the parameters' values, one flat buffer per parameter in name order.
    pub fn read_params(&self) -> Result<Vec<Vec<f32>>> {
        self.slots
            .iter()
            .map(|s| Ok(s.var.as_tensor().flatten_all()?.to_vec1::<f32>()?))
            .collect()
    }

    /// Sets the parameters to `params` ([`Adam::read_params`]' layout).
    pub fn write_params(&self, params: &[Vec<f32>]) -> Result<()> {
        for (s, p) in self.slots.iter().zip(params) {
            let shape = s.var.shape().clone();
            s.var.set(&Tensor::from_slice(p, shape, s.var.device())?)?;
        }
        Ok(())
    }

    /// [`Adam::step`] on host buffers: `params` and `grads` in [`Adam::read_params`]' layout,
    /// an empty gradient meaning "not in the loss" (value and moments kept). The variables
    /// themselves are not touched (see [`Adam::write_params`]), so a whole PPO update can run on
    /// the buffers. Returns the global gradient norm before clipping. `inline(always)` so a
    /// caller's AVX2 function (see [`crate::core::dense::avx2_fma`]) gets it vectorised.
    #[inline(always)]
    pub fn step_host(&mut self, params: &mut [Vec<f32>], grads: &[Vec<f32>], lr: f64) -> f64 {
        let norm = global_norm(grads);
        let scale = match self.params.max_grad_norm {
            Some(max) => clip_coef(norm, max) as f32,
            None => 1.0,
        };
        self.step_t += 1;
        let t = self.step_t as i32;
        let (b1, b2) = (self.params.beta1 as f32, self.params.beta2 as f32);
        let bc1 = 1.0 - self.params.beta1.powi(t);
        let bc2_sqrt = (1.0 - self.params.beta2.powi(t)).sqrt() as f32;
        let step_size = (lr / bc1) as f32;
        let eps = self.params.eps as f32;
        for ((s, p), g) in self.slots.iter_mut().zip(params.iter_mut()).zip(grads) {
            if g.is_empty() {
                continue;
            }
            // Zipped, so no bounds checks and the loop vectorises.
            for (((p, m), v), &g) in p.iter_mut().zip(&mut s.m).zip(&mut s.v).zip(g) {
                let gi = g * scale;
                *m = b1 * *m + (1.0 - b1) * gi;
                *v = b2 * *v + (1.0 - b2) * gi * gi;
                let denom = v.sqrt() / bc2_sqrt + eps;
                *p -= step_size * *m / denom;
            }
        }
        norm
    }

    /// The moments as named tensors (`<param>.m`, `<param>.v`) for a checkpoint.
    pub fn state_tensors(&self) -> Result<HashMap<String, Tensor>> {
        let mut out = HashMap::new();
        for s in &self.slots {
            let shape = s.var.shape().clone();
            let dev = s.var.device();
            out.insert(
                format!("{}.m", s.name),
                Tensor::from_slice(&s.m, shape.clone(), dev)?,
            );
            out.insert(
                format!("{}.v", s.name),
                Tensor::from_slice(&s.v, shape, dev)?,
            );
        }
        Ok(out)
    }

    /// Restores the moments from [`Adam::state_tensors`]' layout; `path` names the file in errors.
    pub fn load_state(
        &mut self,
        tensors: &HashMap<String, Tensor>,
        path: &std::path::Path,
    ) -> Result<()> {
        for s in &mut self.slots {
            for (suffix, buf) in [("m", &mut s.m), ("v", &mut s.v)] {
                let key = format!("{}.{suffix}", s.name);
                let t = expect_tensor(tensors, &key, s.var.dims(), path)?;
                *buf = t.flatten_all()?.to_vec1::<f32>()?;
            }
        }
        Ok(())
    }
}

/// Linear decay from `lr0` to 0 over `n_updates` (CleanRL `anneal_lr`: the rate used in update
/// `k` (0-based) is `lr0 * (1 - k / n_updates)`).
pub fn linear_lr(lr0: f64, update: u64, n_updates: u64, anneal: bool) -> f64 {
    if !anneal || n_updates == 0 {
        return lr0;
    }
    lr0 * (1.0 - (update as f64 / n_updates as f64)).max(0.0)
}

/// Target-network hard copy: `dst <- src` (`Var::set` needs a fresh copy, SPEC §4.5).
pub fn hard_update(dst: &[(String, Var)], src: &[(String, Var)]) -> Result<()> {
    soft_update(dst, src, 1.0)
}

/// Polyak averaging `dst <- tau * src + (1 - tau) * dst`, matched by name.
pub fn soft_update(dst: &[(String, Var)], src: &[(String, Var)], tau: f64) -> Result<()> {
    if dst.len() != src.len() {
        return Err(TrainerError::Config(format!(
            "target update: {} target parameters vs {} source parameters",
            dst.len(),
            src.len()
        )));
    }
    for ((dn, d), (sn, s)) in dst.iter().zip(src) {
        if dn != sn {
            return Err(TrainerError::Config(format!(
                "target update: parameter `{dn}` paired with `{sn}`"
            )));
        }
        let new = if tau >= 1.0 {
            s.as_tensor().copy()?
        } else {
            ((s.as_tensor() * tau)? + (d.as_tensor() * (1.0 - tau))?)?
        };
        d.set(&new)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};
    use candle_nn::VarBuilder;

    #[test]
    fn clipping_scales_to_the_max_norm() {
        // Gradients (3, 4) and (12): global norm sqrt(9 + 16 + 144) = 13.
        let g = vec![vec![3.0, 4.0], vec![12.0]];
        let n = global_norm(&g);
        assert!((n - 13.0).abs() < 1e-9);
        let c = clip_coef(n, 0.5);
        assert!((c - 0.5 / (13.0 + 1e-6)).abs() < 1e-12);
        let clipped: Vec<f64> = g.iter().flatten().map(|&x| x as f64 * c).collect();
        let cn = clipped.iter().map(|x| x * x).sum::<f64>().sqrt();
        assert!((cn - 0.5).abs() < 1e-6);
        assert_eq!(clip_coef(0.1, 0.5), 1.0);
    }

    #[test]
    fn adam_first_steps_match_pytorch() {
        // torch: p = 1.0, loss = 3p (grad 3), Adam(lr=0.1, eps=1e-8): after step 1 p = 0.9
        // (m_hat/sqrt(v_hat) = 1), after step 2 again 1 -> 0.8. With clipping to 0.5 the
        // gradient scale does not matter for Adam's first steps either: still 0.9, 0.8.
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let p = vb
            .get_with_hints(1, "p", candle_nn::Init::Const(1.0))
            .unwrap();
        let mut opt = Adam::new(
            &varmap,
            AdamParams {
                eps: 1e-8,
                max_grad_norm: Some(0.5),
                ..Default::default()
            },
        )
        .unwrap();
        for want in [0.9f32, 0.8] {
            let loss = (&p * 3.0).unwrap().sum_all().unwrap();
            let norm = opt.step(&loss.backward().unwrap(), 0.1).unwrap();
            assert!((norm - 3.0).abs() < 1e-6);
            let got = p.to_vec1::<f32>().unwrap()[0];
            assert!((got - want).abs() < 1e-5, "{got} vs {want}");
        }
    }

    #[test]
    fn linear_schedule() {
        assert_eq!(linear_lr(1.0, 0, 4, true), 1.0);
        assert_eq!(linear_lr(1.0, 3, 4, true), 0.25);
        assert_eq!(linear_lr(1.0, 3, 4, false), 1.0);
    }

    #[test]
    fn hard_and_soft_target_updates() {
        let mk = |v: f32| {
            let vm = VarMap::new();
            let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
            vb.get_with_hints(2, "w", candle_nn::Init::Const(v as f64))
                .unwrap();
            vm
        };
        let (src, dst) = (mk(2.0), mk(0.0));
        let (s, d) = (named_vars(&src), named_vars(&dst));
        soft_update(&d, &s, 0.25).unwrap();
        assert_eq!(d[0].1.to_vec1::<f32>().unwrap(), vec![0.5, 0.5]);
        hard_update(&d, &s).unwrap();
        assert_eq!(d[0].1.to_vec1::<f32>().unwrap(), vec![2.0, 2.0]);
        // A copy, not an alias: changing the source later leaves the target alone.
        s[0].1
            .set(&Tensor::new(&[7.0f32, 7.0], &Device::Cpu).unwrap())
            .unwrap();
        assert_eq!(d[0].1.to_vec1::<f32>().unwrap(), vec![2.0, 2.0]);
    }
}
