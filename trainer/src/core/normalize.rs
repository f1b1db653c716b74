//! Running observation normalisation (gym's `RunningMeanStd` / `NormalizeObservation`): parallel
//! Welford updates of mean and variance in f64, `(x - mean) / sqrt(var + eps)` clipped to
//! `[-clip, clip]`. Serialisable so that a checkpoint restores it exactly.

use serde::{Deserialize, Serialize};

/// Per-dimension running mean and variance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunningMeanStd {
    pub mean: Vec<f64>,
    pub var: Vec<f64>,
    /// Number of samples seen (starts at gym's 1e-4 so the first update dominates).
    pub count: f64,
    /// Outputs are clipped to `[-clip, clip]` (gym: 10).
    pub clip: f32,
    /// Added to the variance before the square root (gym: 1e-8).
    pub eps: f64,
}

impl RunningMeanStd {
    pub fn new(dim: usize) -> Self {
        RunningMeanStd {
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
            count: 1e-4,
            clip: 10.0,
            eps: 1e-8,
        }
    }

    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Folds a batch of rows (`rows.len()` a multiple of `dim`) into the statistics.
    pub fn update(&mut self, rows: &[f32]) {
        let d = self.dim();
        if d == 0 || rows.is_empty() {
            return;
        }
        let n = (rows.len() / d) as f64;
        for j in 0..d {
            let mut sum = 0.0;
            for r in rows.chunks_exact(d) {
                sum += r[j] as f64;
            }
            let bmean = sum / n;
            let mut sq = 0.0;
            for r in rows.chunks_exact(d) {
                let x = r[j] as f64 - bmean;
                sq += x * x;
            }
            let bvar = sq / n;
            let delta = bmean - self.mean[j];
            let tot = self.count + n;
            let m_a = self.var[j] * self.count;
            let m_b = bvar * n;
            self.mean[j] += delta * n / tot;
            self.var[j] = (m_a + m_b + delta * delta * self.count * n / tot) / tot;
        }
        self.count += n;
    }

    /// Writes the normalised `x` into `out`.
    pub fn normalize(&self, x: &[f32], out: &mut [f32]) {
        for j in 0..self.dim() {
            let z = (x[j] as f64 - self.mean[j]) / (self.var[j] + self.eps).sqrt();
            out[j] = (z as f32).clamp(-self.clip, self.clip);
        }
    }
}

/// `x` through `norm` into `out`, or copied as is when a run has no normaliser.
pub fn normalize_or_copy(norm: Option<&RunningMeanStd>, x: &[f32], out: &mut [f32]) {
    match norm {
        Some(n) => n.normalize(x, out),
        None => out.copy_from_slice(x),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_batch_statistics() {
        let mut r = RunningMeanStd::new(2);
        r.update(&[1.0, 10.0, 3.0, 10.0]);
        r.update(&[5.0, 10.0]);
        // Column 0 = {1, 3, 5}: mean 3, population variance 8/3 (the 1e-4 prior is negligible).
        assert!((r.mean[0] - 3.0).abs() < 1e-3);
        assert!((r.var[0] - 8.0 / 3.0).abs() < 1e-3);
        // Column 1 is constant; only the 1e-4-weight prior (mean 0, var 1) leaves ~5e-3.
        assert!(r.var[1] < 1e-2);
        let mut out = [0.0; 2];
        r.normalize(&[3.0 + (8.0f32 / 3.0).sqrt(), 10.0], &mut out);
        assert!((out[0] - 1.0).abs() < 1e-3, "{out:?}");
        assert!(out[1].abs() < 10.0 + 1e-6);
    }

    #[test]
    fn json_round_trip_is_exact() {
        let mut r = RunningMeanStd::new(3);
        r.update(&[0.1, 0.2, 0.3, 1.0 / 3.0, 7.0, -2.5]);
        let s = serde_json::to_string(&r).unwrap();
        let back: RunningMeanStd = serde_json::from_str(&s).unwrap();
        assert_eq!(r, back);
    }
}
