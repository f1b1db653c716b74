//! One PPO minibatch step on the host: the actor and critic forwards and backwards of
//! [`crate::core::dense`], the gradient of CleanRL's loss ([`super::ppo_loss`]) with respect to
//! the logits and values in closed form, and [`Adam::step_host`] on the parameter buffers.
//!
//! The loss gradient, per row of `m` (each term is a mean over the rows):
//! - policy: `d pg / d logp = -A r` where the unclipped term is the larger or `r` is inside
//!   `[1 - c, 1 + c]` (there both terms are equal and both pass the gradient, which candle's
//!   `maximum` splits in halves that add back up), else 0 (the clipped term is constant in `r`);
//!   and `d logp_a / d z_j = 1[j = a] - p_j`;
//! - entropy: `d H / d z_j = -p_j (log p_j + H)` (masked actions have `p_j = 0` exactly, so they
//!   get no gradient, as in the autograd path);
//! - value: `d (0.5 max(u^2, c^2)) / d v` is `v - R` through the unclipped square, `vc - R`
//!   through the clipped one while `v - old_v` is inside `(-c, c)`, 0 outside it.
//!
//! Where candle's autograd splits a gradient at an exact tie between the two branches, this
//! does the same; at the clip boundaries themselves (a measure-zero set) either side is taken.

use crate::algos::ppo::{LossStats, PpoConfig, Rows};
use crate::core::dense::{avx2_fma, DenseMlp, Tape};
use crate::core::nn::ActorCritic;
use crate::core::optim::Adam;
use crate::error::Result;

/// The parameters of one actor-critic as host buffers for the length of one update.
pub struct HostLearner {
    params: Vec<Vec<f32>>,
    grads: Vec<Vec<f32>>,
    actor: DenseMlp,
    critic: DenseMlp,
    actor_tape: Tape,
    critic_tape: Tape,
    d_logits: Vec<f32>,
    d_values: Vec<f32>,
}

impl HostLearner {
    /// Reads `net`'s parameters from `opt` (which must hold them, named as `net` names them).
    pub fn new(net: &ActorCritic, opt: &Adam) -> Result<Self> {
        let names = opt.param_names();
        let params = opt.read_params()?;
        let actor = DenseMlp::bind(net.actor.dims(), net.actor.param_names(), &names, &params)?;
        let critic = DenseMlp::bind(net.critic.dims(), net.critic.param_names(), &names, &params)?;
        // Parameters of the optimiser that are not the net's get an empty gradient ("not in
        // the loss"), as in the autograd path.
        let ours: Vec<&String> = net
            .actor
            .param_names()
            .iter()
            .chain(net.critic.param_names())
            .flat_map(|(w, b)| [w, b])
            .collect();
        let grads = names
            .iter()
            .zip(&params)
            .map(|(n, p)| {
                if ours.contains(&n) {
                    vec![0.0; p.len()]
                } else {
                    Vec::new()
                }
            })
            .collect();
        Ok(HostLearner {
            params,
            grads,
            actor,
            critic,
            actor_tape: Tape::default(),
            critic_tape: Tape::default(),
            d_logits: Vec::new(),
            d_values: Vec::new(),
        })
    }

    /// One gradient step on the minibatch `rows` at learning rate `lr`: compiled for AVX2 and
    /// FMA where the CPU has them (the elementwise loops, ReLU masks and Adam's square roots and
    /// divisions, vectorise 8 wide; the same operations in the same order, so the same bits),
    /// else for the baseline.
    pub fn step(&mut self, opt: &mut Adam, rows: &Rows, cfg: &PpoConfig, lr: f64) -> LossStats {
        #[cfg(target_arch = "x86_64")]
        {
            if avx2_fma() {
                // SAFETY: the CPU has both features (checked just above).
                return unsafe { self.step_avx2(opt, rows, cfg, lr) };
            }
        }
        self.step_inlined(opt, rows, cfg, lr)
    }

    /// [`HostLearner::step`]'s body with AVX2 and FMA enabled. A target-feature function, not a
    /// closure passed to one: a closure's body is compiled on its own, without the features.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn step_avx2(
        &mut self,
        opt: &mut Adam,
        rows: &Rows,
        cfg: &PpoConfig,
        lr: f64,
    ) -> LossStats {
        self.step_inlined(opt, rows, cfg, lr)
    }

    #[inline(always)]
    fn step_inlined(&mut self, opt: &mut Adam, rows: &Rows, cfg: &PpoConfig, lr: f64) -> LossStats {
        let m = rows.m;
        self.actor
            .forward(&self.params, &rows.inputs, m, &mut self.actor_tape);
        self.critic
            .forward(&self.params, &rows.inputs, m, &mut self.critic_tape);
        let logits = &mut self.actor_tape.out;
        if !rows.logit_bias.is_empty() {
            // The action mask the rollout was sampled under, so ratios compare like with like.
            logits
                .iter_mut()
                .zip(&rows.logit_bias)
                .for_each(|(l, b)| *l += b);
        }
        let stats = loss_gradient(
            logits,
            &self.critic_tape.out,
            rows,
            cfg,
            &mut self.d_logits,
            &mut self.d_values,
        );
        for g in &mut self.grads {
            g.iter_mut().for_each(|x| *x = 0.0);
        }
        self.actor.backward(
            &self.params,
            &rows.inputs,
            &mut self.actor_tape,
            &self.d_logits,
            &mut self.grads,
        );
        self.critic.backward(
            &self.params,
            &rows.inputs,
            &mut self.critic_tape,
            &self.d_values,
            &mut self.grads,
        );
        opt.step_host(&mut self.params, &self.grads, lr);
        stats
    }

    /// Writes the trained parameters back to the variables.
    pub fn finish(self, opt: &Adam) -> Result<()> {
        opt.write_params(&self.params)
    }
}

/// The loss statistics of CleanRL's PPO loss on `logits [m, k]` (mask already added) and
/// `values [m]`, and its gradients with respect to both (module docs).
#[inline(always)]
pub fn loss_gradient(
    logits: &[f32],
    values: &[f32],
    rows: &Rows,
    cfg: &PpoConfig,
    d_logits: &mut Vec<f32>,
    d_values: &mut Vec<f32>,
) -> LossStats {
    let m = rows.m;
    let k = logits.len() / m.max(1);
    let c = cfg.clip_coef;
    let inv_m = 1.0 / m as f32;
    d_logits.resize(m * k, 0.0);
    d_values.resize(m, 0.0);
    let (mut pg, mut vl, mut ent, mut kl, mut clipped) = (0f64, 0f64, 0f64, 0f64, 0usize);
    let mut lp = vec![0f32; k];
    for i in 0..m {
        let z = &logits[i * k..(i + 1) * k];
        let max = z.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let lse = max + z.iter().map(|&v| (v - max).exp()).sum::<f32>().ln();
        let mut h = 0f32;
        for (l, &v) in lp.iter_mut().zip(z) {
            *l = v - lse;
            h -= l.exp() * *l;
        }
        let a = rows.actions[i] as usize;
        let log_ratio = lp[a] - rows.old_log_probs[i];
        let r = log_ratio.exp();
        let adv = rows.advantages[i];
        let pg1 = -adv * r;
        let pg2 = -adv * r.clamp(1.0 - c, 1.0 + c);
        pg += pg1.max(pg2) as f64;
        let inside = r > 1.0 - c && r < 1.0 + c;
        let g_logp = if inside || pg1 > pg2 { -adv * r } else { 0.0 };
        let d = &mut d_logits[i * k..(i + 1) * k];
        for (j, (dj, &l)) in d.iter_mut().zip(&lp).enumerate() {
            let p = l.exp();
            let onehot = if j == a { 1.0 } else { 0.0 };
            *dj = (g_logp * (onehot - p) + cfg.ent_coef * p * (l + h)) * inv_m;
        }
        ent += h as f64;
        kl += ((r - 1.0) - log_ratio) as f64;
        if (r - 1.0).abs() > c {
            clipped += 1;
        }
        let (v, ret, old) = (values[i], rows.returns[i], rows.old_values[i]);
        let du = v - ret;
        let g_v = if cfg.clip_vloss {
            let dv = v - old;
            let dc = old + dv.clamp(-c, c) - ret;
            let (u2, c2) = (du * du, dc * dc);
            vl += u2.max(c2) as f64;
            if u2 > c2 {
                du
            } else if dv > -c && dv < c {
                // Inside the clip both squares are the same function of v.
                if u2 == c2 {
                    0.5 * (du + dc)
                } else {
                    dc
                }
            } else if u2 == c2 {
                0.5 * du
            } else {
                0.0
            }
        } else {
            vl += (du * du) as f64;
            du
        };
        d_values[i] = cfg.vf_coef * g_v * inv_m;
    }
    let n = m.max(1) as f64;
    LossStats {
        policy_loss: pg / n,
        value_loss: 0.5 * vl / n,
        entropy: ent / n,
        approx_kl: kl / n,
        clip_frac: clipped as f64 / n,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algos::ppo::{ppo_loss, MiniBatch};
    use candle_core::{Device, Tensor, Var};

    /// The closed-form gradient against candle's autograd of [`ppo_loss`], row by row: ratios
    /// inside and outside the clip on both sides, both advantage signs, a masked action, value
    /// clipping on both sides.
    #[test]
    fn loss_gradient_matches_autograd() {
        let (m, k) = (8, 4);
        let logits: Vec<f32> = (0..m * k)
            .map(|i| ((i * 37 % 11) as f32 - 5.0) * 0.3)
            .collect();
        let mut biased = logits.clone();
        biased[3] += crate::envs::trash::MASKED_LOGIT; // row 0, action 3 masked
        let actions: Vec<u32> = (0..m as u32).map(|i| i % 3).collect();
        // log-prob offsets: ratios e^{-0.5} .. e^{0.5}, some inside [0.8, 1.2], some outside.
        let offsets = [-0.5f32, -0.1, 0.0, 0.05, 0.1, 0.3, -0.3, 0.5];
        let mut old_lp = Vec::new();
        for i in 0..m {
            let z = &biased[i * k..(i + 1) * k];
            let max = z.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let lse = max + z.iter().map(|v| (v - max).exp()).sum::<f32>().ln();
            old_lp.push(z[actions[i] as usize] - lse + offsets[i]);
        }
        let adv = vec![1.0f32, -1.0, 0.5, -0.7, 2.0, -2.0, 1.5, -0.2];
        let values = vec![0.5f32, -0.3, 1.0, 0.0, 0.2, -1.0, 0.9, 0.1];
        let old_v = vec![0.0f32, 0.0, 0.9, 0.5, 0.25, -0.5, 0.0, 0.4];
        let ret = vec![1.0f32, 1.0, 0.0, 0.3, -0.5, 0.0, 2.0, 0.1];
        for clip_vloss in [true, false] {
            let cfg = PpoConfig {
                clip_vloss,
                ..PpoConfig::default()
            };
            let dev = Device::Cpu;
            let lv = Var::from_slice(&logits, (m, k), &dev).unwrap();
            let vv = Var::from_slice(&values, m, &dev).unwrap();
            let bias: Vec<f32> = biased.iter().zip(&logits).map(|(b, l)| b - l).collect();
            let z = (lv.as_tensor() + Tensor::from_slice(&bias, (m, k), &dev).unwrap()).unwrap();
            let mb = MiniBatch {
                actions: Tensor::from_slice(&actions, m, &dev).unwrap(),
                old_log_probs: Tensor::from_slice(&old_lp, m, &dev).unwrap(),
                advantages: Tensor::from_slice(&adv, m, &dev).unwrap(),
                returns: Tensor::from_slice(&ret, m, &dev).unwrap(),
                old_values: Tensor::from_slice(&old_v, m, &dev).unwrap(),
            };
            let (loss, want) = ppo_loss(&z, vv.as_tensor(), &mb, &cfg).unwrap();
            let g = loss.backward().unwrap();
            let gl = g.get(lv.as_tensor()).unwrap().flatten_all().unwrap();
            let gl = gl.to_vec1::<f32>().unwrap();
            let gv = g.get(vv.as_tensor()).unwrap().to_vec1::<f32>().unwrap();
            let rows = Rows {
                m,
                actions: actions.clone(),
                old_log_probs: old_lp.clone(),
                advantages: adv.clone(),
                returns: ret.clone(),
                old_values: old_v.clone(),
                ..Rows::default()
            };
            let (mut dl, mut dv) = (Vec::new(), Vec::new());
            let got = loss_gradient(&biased, &values, &rows, &cfg, &mut dl, &mut dv);
            for (i, (a, b)) in dl.iter().zip(&gl).enumerate() {
                assert!(
                    (a - b).abs() < 1e-6,
                    "d logit {i} ({clip_vloss}): {a} vs {b}"
                );
            }
            for (i, (a, b)) in dv.iter().zip(&gv).enumerate() {
                assert!(
                    (a - b).abs() < 1e-6,
                    "d value {i} ({clip_vloss}): {a} vs {b}"
                );
            }
            assert!((got.policy_loss - want.policy_loss).abs() < 1e-6);
            assert!((got.value_loss - want.value_loss).abs() < 1e-6);
            assert!((got.entropy - want.entropy).abs() < 1e-6);
        }
    }
}
