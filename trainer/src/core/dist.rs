//! Categorical distributions from logits: seeded sampling on the host (candle's CPU RNG cannot be
//! seeded), and differentiable log-prob / entropy on tensors for the losses.

use candle_core::{DType, Tensor, D};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::error::Result;

/// Numerically stable log-softmax of one row of logits, written into `out`.
pub fn log_softmax_row(logits: &[f32], out: &mut [f32]) {
    let max = logits.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
    let lse = logits.iter().map(|&l| (l - max).exp()).sum::<f32>().ln() + max;
    for (o, &l) in out.iter_mut().zip(logits) {
        *o = l - lse;
    }
}

/// Samples an index from the row's distribution by inversion of one uniform draw, and returns
/// `(index, log_prob)`. `scratch` must be as long as `logits`.
pub fn sample_row(logits: &[f32], scratch: &mut [f32], rng: &mut ChaCha8Rng) -> (usize, f32) {
    log_softmax_row(logits, scratch);
    let u: f32 = rng.gen();
    let mut acc = 0.0;
    for (i, &lp) in scratch.iter().enumerate() {
        acc += lp.exp();
        if u < acc {
            return (i, lp);
        }
    }
    // Rounding left `u` above the total mass: take the last action with non-zero mass.
    let last = scratch
        .iter()
        .rposition(|lp| lp.is_finite())
        .unwrap_or(scratch.len() - 1);
    (last, scratch[last])
}

/// The most probable index of the row (greedy evaluation).
pub fn argmax_row(logits: &[f32]) -> usize {
    let mut best = 0;
    for (i, &l) in logits.iter().enumerate() {
        if l > logits[best] {
            best = i;
        }
    }
    best
}

/// [`sample_row`] from `softmax(logits / temperature)`; a temperature of exactly 1 is
/// [`sample_row`] itself (bit for bit), and one at or below 0 is rejected by the configs that
/// set it, so it is treated as 1 here.
pub fn sample_tempered(
    logits: &[f32],
    temperature: f32,
    scratch: &mut [f32],
    rng: &mut ChaCha8Rng,
) -> (usize, f32) {
    if temperature == 1.0 || temperature <= 0.0 || !temperature.is_finite() {
        return sample_row(logits, scratch, rng);
    }
    let mut t = [0.0f32; 64];
    let n = logits.len().min(t.len());
    for (o, &l) in t[..n].iter_mut().zip(logits) {
        *o = l / temperature;
    }
    sample_row(&t[..n], scratch, rng)
}

/// `KL(p || q)` for two rows of logits.
pub fn kl_rows(p_logits: &[f32], q_logits: &[f32]) -> f32 {
    let n = p_logits.len();
    let mut lp = vec![0.0; n];
    let mut lq = vec![0.0; n];
    log_softmax_row(p_logits, &mut lp);
    log_softmax_row(q_logits, &mut lq);
    lp.iter().zip(&lq).map(|(&a, &b)| a.exp() * (a - b)).sum()
}

/// Log-probabilities of `actions` (`[batch]` u32) and the entropy of each row, from
/// `[batch, n]` logits; both `[batch]` and differentiable.
pub fn log_prob_and_entropy(logits: &Tensor, actions: &Tensor) -> Result<(Tensor, Tensor)> {
    let log_p = candle_nn::ops::log_softmax(logits, D::Minus1)?; // [batch, n]
    let idx = actions.to_dtype(DType::U32)?.unsqueeze(1)?; // [batch, 1]
    let chosen = log_p.gather(&idx, 1)?.squeeze(1)?; // [batch]
    let entropy = (log_p.exp()? * &log_p)?.sum(1)?.neg()?; // [batch]
    Ok((chosen, entropy))
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use rand::SeedableRng;

    #[test]
    fn sampling_matches_the_probabilities() {
        let logits = [0.0f32, (2.0f32).ln(), f32::NEG_INFINITY]; // p = 1/3, 2/3, 0
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut s = [0.0; 3];
        let mut counts = [0usize; 3];
        for _ in 0..30_000 {
            let (i, lp) = sample_row(&logits, &mut s, &mut rng);
            counts[i] += 1;
            assert!((lp.exp() - [1.0 / 3.0, 2.0 / 3.0, 0.0][i]).abs() < 1e-6);
        }
        assert_eq!(counts[2], 0);
        let f = counts[1] as f64 / 30_000.0;
        assert!((f - 2.0 / 3.0).abs() < 0.01, "{f}");
    }

    #[test]
    fn tensor_log_prob_entropy_match_host() {
        // Row [0, ln 2, ln 3]: p = (1, 2, 3) / 6; H = -sum p ln p = 1.0114042647.
        let l = Tensor::new(&[[0.0f32, 2f32.ln(), 3f32.ln()]], &Device::Cpu).unwrap();
        let a = Tensor::new(&[2u32], &Device::Cpu).unwrap();
        let (lp, h) = log_prob_and_entropy(&l, &a).unwrap();
        let lp = lp.to_vec1::<f32>().unwrap()[0];
        let h = h.to_vec1::<f32>().unwrap()[0];
        assert!((lp - (0.5f32).ln()).abs() < 1e-6);
        assert!((h - 1.011_404_3).abs() < 1e-5, "{h}");
    }

    #[test]
    fn kl_is_zero_for_equal_and_positive_otherwise() {
        assert!(kl_rows(&[1.0, 2.0], &[1.0, 2.0]).abs() < 1e-7);
        // KL((0.5,0.5) || (0.25,0.75)) = 0.5 ln 2 + 0.5 ln(2/3) = 0.1438410362.
        let k = kl_rows(&[0.0, 0.0], &[0.0, 3f32.ln()]);
        assert!((k - 0.143_841_04).abs() < 1e-6, "{k}");
    }
}
