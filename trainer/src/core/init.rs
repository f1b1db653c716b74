//! Host-seeded initialisation. candle's CPU RNG cannot be seeded (SPEC §4.5), so every initial
//! weight is drawn on the host from a ChaCha stream and copied into the network.
//!
//! [`orthogonal`] follows `torch.nn.init.orthogonal_` (the init CleanRL uses): draw a Gaussian
//! matrix, orthonormalise it (Gram-Schmidt = the Q of a QR decomposition, with the sign fix
//! `Q * sign(diag R)`), and scale by `gain`.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// A standard normal sample (Box-Muller; two uniforms per draw keeps the stream simple).
pub fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.gen::<f64>().max(f64::MIN_POSITIVE);
    let u2: f64 = rng.gen();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// A `rows x cols` row-major matrix with orthonormal rows (if `rows <= cols`) or orthonormal
/// columns (if `rows > cols`), times `gain`.
pub fn orthogonal(rows: usize, cols: usize, gain: f64, rng: &mut ChaCha8Rng) -> Vec<f32> {
    if rows == 0 || cols == 0 {
        return Vec::new();
    }
    // Orthonormalise the `k` vectors of length `n`, where k <= n (the smaller dimension).
    let (k, n) = if rows <= cols {
        (rows, cols)
    } else {
        (cols, rows)
    };
    let mut vecs: Vec<Vec<f64>> = (0..k)
        .map(|_| (0..n).map(|_| standard_normal(rng)).collect())
        .collect();
    for i in 0..k {
        // Modified Gram-Schmidt, twice for numerical safety ("twice is enough").
        for _ in 0..2 {
            for j in 0..i {
                let (head, tail) = vecs.split_at_mut(i);
                let (vi, vj) = (&mut tail[0], &head[j]);
                let dot: f64 = vi.iter().zip(vj).map(|(a, b)| a * b).sum();
                vi.iter_mut().zip(vj).for_each(|(a, b)| *a -= dot * b);
            }
        }
        let norm: f64 = vecs[i].iter().map(|x| x * x).sum::<f64>().sqrt();
        // A zero-norm vector has probability zero with Gaussian draws; fall back to a unit vector.
        if norm > 1e-12 {
            vecs[i].iter_mut().for_each(|x| *x /= norm);
        } else {
            vecs[i].iter_mut().for_each(|x| *x = 0.0);
            vecs[i][i] = 1.0;
        }
    }
    let mut out = vec![0f32; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            let v = if rows <= cols { vecs[r][c] } else { vecs[c][r] };
            out[r * cols + c] = (v * gain) as f32;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn gram(m: &[f32], rows: usize, cols: usize, by_rows: bool) -> Vec<Vec<f64>> {
        let k = if by_rows { rows } else { cols };
        let get = |i: usize, d: usize| -> f64 {
            if by_rows {
                m[i * cols + d] as f64
            } else {
                m[d * cols + i] as f64
            }
        };
        let n = if by_rows { cols } else { rows };
        (0..k)
            .map(|i| {
                (0..k)
                    .map(|j| (0..n).map(|d| get(i, d) * get(j, d)).sum())
                    .collect()
            })
            .collect()
    }

    #[test]
    fn wide_and_tall_matrices_are_orthogonal_times_gain() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for &(rows, cols, by_rows) in &[(64, 148, true), (148, 64, false), (7, 64, true)] {
            let gain = 2f64.sqrt();
            let m = orthogonal(rows, cols, gain, &mut rng);
            let g = gram(&m, rows, cols, by_rows);
            for (i, row) in g.iter().enumerate() {
                for (j, &v) in row.iter().enumerate() {
                    let want = if i == j { gain * gain } else { 0.0 };
                    assert!((v - want).abs() < 1e-4, "{rows}x{cols} G[{i}][{j}] = {v}");
                }
            }
        }
    }

    #[test]
    fn same_seed_same_weights() {
        let a = orthogonal(8, 5, 1.0, &mut ChaCha8Rng::seed_from_u64(9));
        let b = orthogonal(8, 5, 1.0, &mut ChaCha8Rng::seed_from_u64(9));
        let c = orthogonal(8, 5, 1.0, &mut ChaCha8Rng::seed_from_u64(10));
        assert_eq!(a, b);
        assert_ne!(a, c);
    }
}
