//! The adaptive trigger's autoencoder (paper "Proactive Goal Updating", SPEC §3.3): an encoder
//! `obs -> 32 -> f` (f = 8), a decoder `f -> 32 -> obs`, and a successor-feature reward head
//! `phi(s) . w` trained towards the high-level reward `R_h`. Loss per sample:
//! `mean_j (dec(phi(s))_j - s_j)^2 + reward_weight * (phi(s) . w - R_h)^2`.
//! It is pre-trained on data collected by the frozen low level under uniformly random subgoals
//! (those frames are reported, not hidden), then frozen; each step the high level compares
//! `phi(s_t)` and `phi(s_{t+1})` with [`crate::gmah::scheduler::adaptive_fires`].
//!
//! Parameter names: `trigger.encoder.*`, `trigger.decoder.*`, `trigger.reward.*`.
//!
//! Threshold sweep (DoorKey T = 256, one low level trained 1M frames with seed 1, 100k high-level
//! frames each, eval 1000 episodes; `runs/sweep/sweep.sh`): mean return / min return / mean length
//! / adaptive switches during training.
//!
//! | eps1 \ eps2 | 0.02 | 0.1 | 0.3 |
//! |---|---|---|---|
//! | 0.5 | 0.9697 / 0.00 / 15.0 / 15881 | 0.9700 / 0.00 / 14.8 / 2337 | **0.9718 / 0.69 / 14.5 / 188** |
//! | 0.7 | 0.9700 / 0.00 / 15.1 / 18972 | 0.9708 / 0.00 / 14.7 / 5854 | 0.9689 / 0.00 / 15.2 / 626 |
//! | 0.9 | 0.9692 / 0.00 / 15.0 / 27935 | 0.9710 / 0.52 / 14.9 / 5027 | 0.9689 / 0.00 / 15.2 / 626 |
//! | 0.97 | 0.9684 / 0.00 / 15.2 / 22210 | 0.9710 / 0.52 / 14.9 / 5027 | 0.9689 / 0.00 / 15.2 / 626 |
//!
//! GMAH-no on the same low level: 0.9676 / 0.00 / 15.6. Every setting is within ~0.003 of the
//! others (one seed); the adaptive trigger mostly shortens episodes slightly. The default is the
//! best cell, (0.5, 0.3).
//! Inputs are observations normalised by the low level's (frozen) normaliser.

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{VarBuilder, VarMap};
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::core::nn::Mlp;
use crate::core::optim::{Adam, AdamParams};
use crate::error::Result;
use crate::gmah::scheduler::AdaptiveThresholds;

/// Trigger hyper-parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TriggerConfig {
    /// Encoder hidden width (SPEC: 32).
    pub hidden: usize,
    /// Feature size f (SPEC: 8).
    pub features: usize,
    /// Frames collected for pre-training (ours).
    pub pretrain_frames: u64,
    /// Passes over the collected data (ours).
    pub epochs: usize,
    pub batch_size: usize,
    pub lr: f64,
    /// Weight of the successor-feature reward term (ours: 1).
    pub reward_weight: f32,
    pub thresholds: AdaptiveThresholds,
}

impl Default for TriggerConfig {
    fn default() -> Self {
        TriggerConfig {
            hidden: 32,
            features: 8,
            pretrain_frames: 32_768,
            epochs: 10,
            batch_size: 256,
            lr: 1e-3,
            reward_weight: 1.0,
            thresholds: AdaptiveThresholds::default(),
        }
    }
}

/// Encoder, decoder and reward head.
pub struct Autoencoder {
    pub varmap: VarMap,
    pub encoder: Mlp,
    pub decoder: Mlp,
    pub reward: Mlp,
    pub obs_dim: usize,
    pub features: usize,
}

impl Autoencoder {
    pub fn new(obs_dim: usize, cfg: &TriggerConfig, rng: &mut ChaCha8Rng) -> Result<Self> {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu).pp("trigger");
        let encoder = Mlp::new(vb.pp("encoder"), &[obs_dim, cfg.hidden, cfg.features])?;
        let decoder = Mlp::new(vb.pp("decoder"), &[cfg.features, cfg.hidden, obs_dim])?;
        let reward = Mlp::new(vb.pp("reward"), &[cfg.features, 1])?;
        let g = 2f64.sqrt();
        encoder.init_orthogonal(&varmap, g, 1.0, rng)?;
        decoder.init_orthogonal(&varmap, g, 1.0, rng)?;
        reward.init_orthogonal(&varmap, 1.0, 1.0, rng)?;
        Ok(Autoencoder {
            varmap,
            encoder,
            decoder,
            reward,
            obs_dim,
            features: cfg.features,
        })
    }

    /// `[batch, obs_dim]` normalised observations -> `[batch * features]` feature rows.
    pub fn encode_host(&self, rows: &[f32], batch: usize) -> Result<Vec<f32>> {
        let x = Tensor::from_slice(rows, (batch, self.obs_dim), &Device::Cpu)?;
        Ok(self.encoder.forward(&x)?.flatten_all()?.to_vec1::<f32>()?)
    }

    /// Pre-trains on `obs` (`[n, obs_dim]`, normalised) with per-sample rewards `r_h`. Returns
    /// the last epoch's mean (reconstruction, reward) losses.
    pub fn train(
        &self,
        obs: &[f32],
        r_h: &[f32],
        cfg: &TriggerConfig,
        rng: &mut ChaCha8Rng,
    ) -> Result<(f64, f64)> {
        let n = r_h.len();
        let d = self.obs_dim;
        let mut opt = Adam::new(
            &self.varmap,
            AdamParams {
                max_grad_norm: Some(1.0),
                eps: 1e-8,
                ..Default::default()
            },
        )?;
        let mut idx: Vec<usize> = (0..n).collect();
        let mut last = (f64::NAN, f64::NAN);
        let dev = Device::Cpu;
        for _ in 0..cfg.epochs {
            idx.shuffle(rng);
            let (mut rec_sum, mut rew_sum, mut k) = (0.0, 0.0, 0.0);
            for chunk in idx.chunks(cfg.batch_size.max(1)) {
                let m = chunk.len();
                let mut rows = Vec::with_capacity(m * d);
                for &i in chunk {
                    rows.extend_from_slice(&obs[i * d..(i + 1) * d]);
                }
                let x = Tensor::from_vec(rows, (m, d), &dev)?; // [m, obs_dim]
                let r =
                    Tensor::from_vec(chunk.iter().map(|&i| r_h[i]).collect::<Vec<_>>(), m, &dev)?;
                let phi = self.encoder.forward(&x)?; // [m, f]
                let rec = (self.decoder.forward(&phi)? - &x)?.sqr()?.mean_all()?;
                let pred = self.reward.forward(&phi)?.squeeze(1)?; // [m]
                let rew = (pred - r)?.sqr()?.mean_all()?;
                let loss = (&rec + (&rew * cfg.reward_weight as f64)?)?;
                opt.step(&loss.backward()?, cfg.lr)?;
                rec_sum += rec.to_scalar::<f32>()? as f64;
                rew_sum += rew.to_scalar::<f32>()? as f64;
                k += 1.0;
            }
            last = (rec_sum / k, rew_sum / k);
        }
        Ok(last)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::rng::rng_for;

    #[test]
    fn learns_to_reconstruct_and_predict_reward() {
        // Two clusters of 6-d points; reward 1 on the second. Loss must fall well below the
        // untrained level.
        let mut rng = rng_for(0, 0);
        let cfg = TriggerConfig {
            hidden: 16,
            features: 4,
            epochs: 60,
            batch_size: 32,
            ..Default::default()
        };
        let ae = Autoencoder::new(6, &cfg, &mut rng).unwrap();
        let mut obs = Vec::new();
        let mut r = Vec::new();
        for i in 0..128 {
            let c = (i % 2) as f32;
            obs.extend([c, 1.0 - c, c, 0.5, -c, 1.0]);
            r.push(c);
        }
        let one = TriggerConfig {
            epochs: 1,
            ..cfg.clone()
        };
        let before = ae.train(&obs, &r, &one, &mut rng).unwrap();
        let after = ae.train(&obs, &r, &cfg, &mut rng).unwrap();
        assert!(after.0 < before.0 * 0.2, "{before:?} -> {after:?}");
        assert!(after.1 < 0.05, "{before:?} -> {after:?}");
        let phi = ae.encode_host(&obs[..12], 2).unwrap();
        assert_eq!(phi.len(), 8);
    }
}
