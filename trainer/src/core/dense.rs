//! Minibatch forward and backward of a ReLU [`Mlp`](crate::core::nn::Mlp) on the host, over
//! plain `f32` buffers and the `gemm` crate (the matrix kernels candle itself calls), for the
//! fused PPO update ([`crate::algos::ppo`]).
//!
//! Why: a PPO minibatch of the nets here is a few tens of millions of multiply-adds, and
//! candle's autograd spends as long again around them: a tensor allocated per op, elementwise
//! maps, the backward graph walk, the copies in and out of `Var`s. Here one minibatch step
//! allocates nothing (the [`Tape`] keeps its buffers) and the only loops besides the gemms are
//! the bias adds, ReLU masks and bias gradients. The arithmetic is the same as candle's
//! (`y = x W^T + b`, ReLU, and their exact gradients); only the order of some sums differs, so
//! results agree with the autograd path to float rounding (tested against it in `ppo`).
//!
//! Parameters live in the optimiser's buffers (one `Vec<f32>` per named parameter, as
//! [`crate::core::optim::Adam`] orders them); a [`DenseMlp`] holds the indices of its layers'
//! weights (`[out, in]` row-major, like candle and PyTorch) and biases there.

use gemm::Parallelism;

use crate::core::nn::{ActorCritic, Mlp};
use crate::error::{Result, TrainerError};

/// `dst[m, n] (+)= a · b`, all row-major with the given row strides, where `a` is `[m, k]` or,
/// with `a_t`, stored as `[k, m]` (so `a` is read transposed), and likewise `b` (`[k, n]`, or
/// `[n, k]` with `b_t`). `accumulate` adds to `dst` instead of overwriting it.
#[allow(clippy::too_many_arguments)]
pub fn matmul(
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [f32],
    accumulate: bool,
    a: &[f32],
    a_t: bool,
    b: &[f32],
    b_t: bool,
) {
    assert!(dst.len() >= m * n && a.len() >= m * k && b.len() >= k * n);
    // (column stride, row stride) of each operand as the logical matrix.
    let (a_cs, a_rs) = if a_t {
        (m as isize, 1)
    } else {
        (1, k as isize)
    };
    let (b_cs, b_rs) = if b_t {
        (k as isize, 1)
    } else {
        (1, n as isize)
    };
    if k == 0 {
        if !accumulate {
            dst[..m * n].iter_mut().for_each(|x| *x = 0.0);
        }
        return;
    }
    // SAFETY: the asserts above bound every index the strides reach: `dst` is m x n with row
    // stride n, `a` covers m * k elements in either layout, `b` covers k * n; nothing aliases
    // (`dst` is borrowed mutably, `a` and `b` shared).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.as_ptr(),
            a_cs,
            a_rs,
            b.as_ptr(),
            b_cs,
            b_rs,
            1.0,
            1.0,
            false,
            false,
            false,
            Parallelism::None,
        );
    }
}

/// Whether the CPU has AVX2 and FMA. A training step is compiled for them through a
/// `#[target_feature(enable = "avx2,fma")]` function that calls the step's `#[inline(always)]`
/// body (see `HostActorCritic::run`): the elementwise loops (ReLU, masks, Adam's square roots and
/// divisions, the GRU gates) then vectorise 8 wide. It must be a function: a closure handed to
/// one is compiled on its own, without the features (measured: no ymm register in it). The same
/// operations in the same order either way (Rust never fuses a multiply and an add by itself),
/// so the same bits.
#[inline]
pub fn avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `exp(x)` for `f32` without a libm call, so that loops of it vectorise (8 wide in an AVX2
/// function, see [`avx2_fma`]): Cephes' `expf` (range reduction by `ln 2` in two parts, a degree-5
/// polynomial, the exponent set by bits). Within 2 ulp of libm's `expf` on `[-87, 88]` (tested);
/// the input is clamped to that range, where `expf` neither overflows nor goes subnormal.
#[inline(always)]
pub fn exp_f32(x: f32) -> f32 {
    let x = x.clamp(-87.0, 88.0);
    let k = (x * std::f32::consts::LOG2_E + 0.5).floor();
    let r = x - k * 0.693_359_4 - k * -2.121_944_4e-4;
    let p = ((((1.987_569_1e-4 * r + 1.398_199_9e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r
        + 1.666_666_5e-1)
        * r
        + 5e-1;
    let y = p * r * r + r + 1.0;
    // 2^k by the exponent bits; k is an integer in [-126, 127] on the clamped range. Its i32
    // is read from the bits of k + 1.5 * 2^23 (exact there) rather than by `as i32`, whose
    // saturating conversion costs a compare-and-blend sequence per vector.
    let ki = (k + 12_582_912.0).to_bits() as i32 - 0x4B40_0000;
    y * f32::from_bits(((ki + 127) as u32) << 23)
}

/// The logistic sigmoid as candle_nn computes it, `1 / (exp(-x) + 1)`, with [`exp_f32`].
#[inline(always)]
pub fn sigmoid_f32(x: f32) -> f32 {
    1.0 / (exp_f32(-x) + 1.0)
}

/// `tanh(x)` without a libm call (see [`exp_f32`]): Cephes' `tanhf`, an odd polynomial for
/// `|x| < 0.625` and `1 - 2 / (exp(2|x|) + 1)` with the sign of `x` above, both computed and
/// one selected so the loop vectorises. Within 2e-7 of libm's `tanhf` absolutely and 4 ulp
/// relatively (tested).
#[inline(always)]
pub fn tanh_f32(x: f32) -> f32 {
    let a = x.abs();
    let z = x * x;
    let small =
        ((((-5.704_988_7e-3 * z + 2.063_909e-2) * z - 5.373_971_6e-2) * z + 1.333_144_2e-1) * z
            - 3.333_328e-1)
            * z
            * x
            + x;
    let big = (1.0 - 2.0 / (exp_f32(2.0 * a) + 1.0)).copysign(x);
    if a < 0.625 {
        small
    } else {
        big
    }
}

/// Adds a linear layer's parameter gradients over `m` rows (`dims = (m, dout, din)`) to a
/// parameter list: `grads[w] += delta^T input` (`[dout, din]`) and `grads[b] +=` the column
/// sums of `delta`, for `delta [m, dout]` (the gradient at the layer's output) and
/// `input [m, din]`.
#[inline(always)]
pub fn linear_param_grads(
    grads: &mut [Vec<f32>],
    w: usize,
    b: usize,
    (m, dout, din): (usize, usize, usize),
    delta: &[f32],
    input: &[f32],
) {
    matmul(dout, din, m, &mut grads[w], true, delta, true, input, false);
    for row in delta[..m * dout].chunks_exact(dout) {
        for (g, d) in grads[b].iter_mut().zip(row) {
            *g += d;
        }
    }
}

/// A ReLU MLP (Linear, ReLU, ..., Linear) whose parameters are buffers `weight[l]` and
/// `bias[l]` of a parameter list.
#[derive(Debug, Clone)]
pub struct DenseMlp {
    /// Layer widths, input first.
    dims: Vec<usize>,
    weight: Vec<usize>,
    bias: Vec<usize>,
}

/// What a forward keeps for its backward, and the backward's scratch: reused across
/// minibatches, so a step allocates only when the minibatch grows.
#[derive(Debug, Default)]
pub struct Tape {
    /// Post-ReLU activations of the hidden layers, `[m, dims[l + 1]]` each.
    hidden: Vec<Vec<f32>>,
    /// The output, `[m, dims[last]]`.
    pub out: Vec<f32>,
    /// Backward scratch: the gradient flowing into a layer's output and into its input.
    delta: Vec<f32>,
    delta_in: Vec<f32>,
    rows: usize,
}

impl DenseMlp {
    /// The MLP of layer widths `dims` whose layer `l` has its weight at
    /// `index(names[l].0)` and its bias at `index(names[l].1)` of the parameter list
    /// `params` (checked for size).
    pub fn bind(
        dims: &[usize],
        names: &[(String, String)],
        param_names: &[String],
        params: &[Vec<f32>],
    ) -> Result<Self> {
        let find = |name: &str, len: usize| -> Result<usize> {
            let i = param_names.iter().position(|n| n == name).ok_or_else(|| {
                TrainerError::Config(format!("parameter `{name}` is not in the optimiser"))
            })?;
            if params[i].len() != len {
                return Err(TrainerError::Config(format!(
                    "parameter `{name}` has {} values, its layer needs {len}",
                    params[i].len()
                )));
            }
            Ok(i)
        };
        let mut weight = Vec::new();
        let mut bias = Vec::new();
        for (l, (w, b)) in names.iter().enumerate() {
            weight.push(find(w, dims[l] * dims[l + 1])?);
            bias.push(find(b, dims[l + 1])?);
        }
        Ok(DenseMlp {
            dims: dims.to_vec(),
            weight,
            bias,
        })
    }

    pub fn out_dim(&self) -> usize {
        self.dims[self.dims.len() - 1]
    }

    /// The outputs of `m` input rows `x` (`[m, dims[0]]`) into `tape.out`, keeping what the
    /// backward needs. `inline(always)`, like [`DenseMlp::backward`], so that the caller's
    /// target features (see [`avx2_fma`]) reach the elementwise loops.
    #[inline(always)]
    pub fn forward(&self, params: &[Vec<f32>], x: &[f32], m: usize, tape: &mut Tape) {
        let n_layers = self.dims.len() - 1;
        tape.hidden.resize_with(n_layers - 1, Vec::new);
        tape.rows = m;
        for l in 0..n_layers {
            let (din, dout) = (self.dims[l], self.dims[l + 1]);
            let mut y = if l + 1 == n_layers {
                std::mem::take(&mut tape.out)
            } else {
                std::mem::take(&mut tape.hidden[l])
            };
            y.resize(m * dout, 0.0);
            let b = &params[self.bias[l]];
            for row in y.chunks_exact_mut(dout) {
                row.copy_from_slice(b);
            }
            let input: &[f32] = if l == 0 { x } else { &tape.hidden[l - 1] };
            matmul(
                m,
                dout,
                din,
                &mut y,
                true,
                input,
                false,
                &params[self.weight[l]],
                true,
            );
            if l + 1 == n_layers {
                tape.out = y;
            } else {
                y.iter_mut().for_each(|v| *v = v.max(0.0));
                tape.hidden[l] = y;
            }
        }
    }

    /// Adds to `grads` (the parameter list's layout; this MLP's entries must be sized like its
    /// parameters) the gradients of a loss whose gradient with respect to the last
    /// [`DenseMlp::forward`]'s output is `d_out` (`[m, out]`), for the same input `x`.
    #[inline(always)]
    pub fn backward(
        &self,
        params: &[Vec<f32>],
        x: &[f32],
        tape: &mut Tape,
        d_out: &[f32],
        grads: &mut [Vec<f32>],
    ) {
        let m = tape.rows;
        let n_layers = self.dims.len() - 1;
        let mut delta = std::mem::take(&mut tape.delta);
        let mut delta_in = std::mem::take(&mut tape.delta_in);
        delta.clear();
        delta.extend_from_slice(&d_out[..m * self.out_dim()]);
        for l in (0..n_layers).rev() {
            let (din, dout) = (self.dims[l], self.dims[l + 1]);
            let input: &[f32] = if l == 0 { x } else { &tape.hidden[l - 1] };
            linear_param_grads(
                grads,
                self.weight[l],
                self.bias[l],
                (m, dout, din),
                &delta,
                input,
            );
            if l == 0 {
                break;
            }
            // d input = delta W: [m, din], then through the ReLU of layer l - 1.
            delta_in.resize(m * din, 0.0);
            matmul(
                m,
                din,
                dout,
                &mut delta_in,
                false,
                &delta,
                false,
                &params[self.weight[l]],
                false,
            );
            for (d, h) in delta_in.iter_mut().zip(&tape.hidden[l - 1]) {
                // A select, not a branch, so it vectorises.
                *d = if *h > 0.0 { *d } else { 0.0 };
            }
            std::mem::swap(&mut delta, &mut delta_in);
        }
        tape.delta = delta;
        tape.delta_in = delta_in;
    }
}

/// A host snapshot of an [`ActorCritic`] for the batched forwards of one rollout (the
/// parameters do not change while it is collected): one copy of the weights, then gemm forwards
/// with no tensor allocated per step.
pub struct HostActorCritic {
    params: Vec<Vec<f32>>,
    actor: DenseMlp,
    critic: DenseMlp,
    actor_tape: Tape,
    critic_tape: Tape,
}

impl HostActorCritic {
    /// Copies `net`'s current parameters.
    pub fn of(net: &ActorCritic) -> Result<Self> {
        let mut names = Vec::new();
        let mut params = Vec::new();
        for mlp in [&net.actor, &net.critic] {
            let (n, p) = mlp.host_params()?;
            names.extend(n);
            params.extend(p);
        }
        let bind = |mlp: &Mlp| DenseMlp::bind(mlp.dims(), mlp.param_names(), &names, &params);
        Ok(HostActorCritic {
            actor: bind(&net.actor)?,
            critic: bind(&net.critic)?,
            params,
            actor_tape: Tape::default(),
            critic_tape: Tape::default(),
        })
    }

    /// `(logits [m * n_actions], values [m])` of `m` input rows.
    pub fn forward(&mut self, rows: &[f32], m: usize) -> (&[f32], &[f32]) {
        self.run(rows, m, true);
        (&self.actor_tape.out, &self.critic_tape.out)
    }

    /// The values alone of `m` input rows.
    pub fn values(&mut self, rows: &[f32], m: usize) -> &[f32] {
        self.run(rows, m, false);
        &self.critic_tape.out
    }

    /// The forwards (the actor's only with `actor`), compiled for AVX2 where the CPU has it.
    fn run(&mut self, rows: &[f32], m: usize, actor: bool) {
        #[cfg(target_arch = "x86_64")]
        {
            if avx2_fma() {
                // SAFETY: the CPU has AVX2 and FMA (checked just above).
                unsafe { self.run_avx2(rows, m, actor) };
                return;
            }
        }
        self.run_inlined(rows, m, actor);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn run_avx2(&mut self, rows: &[f32], m: usize, actor: bool) {
        self.run_inlined(rows, m, actor);
    }

    #[inline(always)]
    fn run_inlined(&mut self, rows: &[f32], m: usize, actor: bool) {
        if actor {
            self.actor
                .forward(&self.params, rows, m, &mut self.actor_tape);
        }
        self.critic
            .forward(&self.params, rows, m, &mut self.critic_tape);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive_matmul(m: usize, n: usize, k: usize, a: &[f32], b: &[f32]) -> Vec<f32> {
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                c[i * n + j] = (0..k).map(|p| a[i * k + p] * b[p * n + j]).sum();
            }
        }
        c
    }

    fn transpose(r: usize, c: usize, a: &[f32]) -> Vec<f32> {
        let mut t = vec![0.0; r * c];
        for i in 0..r {
            for j in 0..c {
                t[j * r + i] = a[i * c + j];
            }
        }
        t
    }

    /// Distance in units in the last place between two finite f32 of the same sign.
    fn ulps(a: f32, b: f32) -> u32 {
        (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs() as u32
    }

    #[test]
    fn fast_exp_tanh_sigmoid_match_libm() {
        let n = 2_000_000;
        let (mut worst_exp, mut worst_tanh_ulp, mut worst_tanh_abs, mut worst_sig) =
            (0u32, 0u32, 0.0f32, 0.0f32);
        for i in 0..=n {
            let x = -87.0 + 175.0 * i as f32 / n as f32;
            worst_exp = worst_exp.max(ulps(exp_f32(x), x.exp()));
            let y = x / 8.0;
            let (t, want) = (tanh_f32(y), y.tanh());
            worst_tanh_abs = worst_tanh_abs.max((t - want).abs());
            if want != 0.0 {
                worst_tanh_ulp = worst_tanh_ulp.max(ulps(t, want));
            }
            let want = 1.0 / ((-y).exp() + 1.0);
            worst_sig = worst_sig.max((sigmoid_f32(y) - want).abs());
        }
        // Small arguments, where tanh's polynomial branch and its relative accuracy matter.
        for i in 1..=100_000 {
            let y = i as f32 * 1e-5;
            worst_tanh_ulp = worst_tanh_ulp.max(ulps(tanh_f32(y), y.tanh()));
            worst_tanh_ulp = worst_tanh_ulp.max(ulps(tanh_f32(-y), (-y).tanh()));
        }
        assert!(worst_exp <= 2, "exp: {worst_exp} ulp");
        assert!(
            worst_tanh_ulp <= 4 && worst_tanh_abs <= 2e-7,
            "tanh: {worst_tanh_ulp} ulp, {worst_tanh_abs}"
        );
        assert!(worst_sig <= 2e-7, "sigmoid: {worst_sig}");
        assert_eq!(tanh_f32(0.0), 0.0);
        assert_eq!((tanh_f32(30.0), tanh_f32(-30.0)), (1.0, -1.0));
        assert!(exp_f32(-200.0) > 0.0 && exp_f32(200.0).is_finite());
        eprintln!("exp {worst_exp} ulp, tanh {worst_tanh_ulp} ulp / {worst_tanh_abs}, sigmoid {worst_sig}");
    }

    #[test]
    fn matmul_layouts_match_the_naive_product() {
        let (m, n, k) = (5, 3, 4);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.53).cos()).collect();
        let want = naive_matmul(m, n, k, &a, &b);
        for (a_t, b_t) in [(false, false), (true, false), (false, true), (true, true)] {
            let aa = if a_t { transpose(m, k, &a) } else { a.clone() };
            let bb = if b_t { transpose(k, n, &b) } else { b.clone() };
            let mut c = vec![1.0; m * n];
            matmul(m, n, k, &mut c, true, &aa, a_t, &bb, b_t);
            for (x, w) in c.iter().zip(&want) {
                assert!((x - (w + 1.0)).abs() < 1e-5, "{a_t} {b_t}: {x} vs {w} + 1");
            }
            matmul(m, n, k, &mut c, false, &aa, a_t, &bb, b_t);
            for (x, w) in c.iter().zip(&want) {
                assert!((x - w).abs() < 1e-5, "{a_t} {b_t}: {x} vs {w}");
            }
        }
    }

    /// Central differences of `0.5 * sum(out^2)` against the backward, on a 3 -> 4 -> 2 MLP.
    #[test]
    fn backward_matches_finite_differences() {
        let dims = [3, 4, 2];
        let names = vec![
            ("w0".to_string(), "b0".to_string()),
            ("w1".to_string(), "b1".to_string()),
        ];
        let pnames: Vec<String> = ["b0", "b1", "w0", "w1"].map(String::from).to_vec();
        let mut params: Vec<Vec<f32>> = [4usize, 2, 12, 8]
            .iter()
            .enumerate()
            .map(|(p, &n)| {
                (0..n)
                    .map(|i| ((i * 7 + p * 3) as f32 * 0.41).sin())
                    .collect()
            })
            .collect();
        let mlp = DenseMlp::bind(&dims, &names, &pnames, &params).unwrap();
        let m = 6;
        let x: Vec<f32> = (0..m * 3).map(|i| (i as f32 * 0.29).cos() * 2.0).collect();
        let loss = |params: &[Vec<f32>]| -> f64 {
            let mut t = Tape::default();
            mlp.forward(params, &x, m, &mut t);
            t.out.iter().map(|&o| 0.5 * (o as f64).powi(2)).sum()
        };
        let mut tape = Tape::default();
        mlp.forward(&params, &x, m, &mut tape);
        let d_out = tape.out.clone();
        let mut grads: Vec<Vec<f32>> = params.iter().map(|p| vec![0.0; p.len()]).collect();
        mlp.backward(&params, &x, &mut tape, &d_out, &mut grads);
        let h = 1e-3;
        for p in 0..params.len() {
            for i in 0..params[p].len() {
                let v = params[p][i];
                params[p][i] = v + h;
                let up = loss(&params);
                params[p][i] = v - h;
                let down = loss(&params);
                params[p][i] = v;
                let num = (up - down) / (2.0 * h as f64);
                let g = grads[p][i] as f64;
                assert!(
                    (num - g).abs() < 2e-2 * (1.0 + g.abs()),
                    "param {p}[{i}]: {num} vs {g}"
                );
            }
        }
    }

    #[test]
    fn host_actor_critic_matches_candle() {
        use crate::core::nn::PolicySpec;
        use candle_core::{Device, Tensor};
        use rand::SeedableRng;
        let spec = PolicySpec {
            obs_dim: 7,
            n_goals: 2,
            n_agent_ids: 3,
            n_actions: 4,
            hidden: vec![16, 16],
        };
        let varmap = candle_nn::VarMap::new();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let net = ActorCritic::new(&spec, &varmap, &mut rng).unwrap();
        let m = 5;
        let rows: Vec<f32> = (0..m * 12).map(|i| (i as f32 * 0.7).sin() * 3.0).collect();
        let x = Tensor::from_slice(&rows, (m, 12), &Device::Cpu).unwrap();
        let want_l = net
            .logits(&x)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let want_v = net.value(&x).unwrap().to_vec1::<f32>().unwrap();
        let mut host = HostActorCritic::of(&net).unwrap();
        let (l, v) = host.forward(&rows, m);
        let v_copy = v.to_vec();
        for (a, b) in l.iter().zip(&want_l).chain(v.iter().zip(&want_v)) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
        assert_eq!((l.len(), v.len()), (m * 4, m));
        let values = host.values(&rows, m).to_vec();
        assert_eq!(values, v_copy);
    }

    #[test]
    fn binding_names_a_missing_or_missized_parameter() {
        let names = vec![("w".to_string(), "b".to_string())];
        let pnames = vec!["w".to_string()];
        let err = DenseMlp::bind(&[2, 3], &names, &pnames, &[vec![0.0; 6]]).unwrap_err();
        assert!(err.to_string().contains("`b`"), "{err}");
        let pnames = vec!["w".to_string(), "b".to_string()];
        let err =
            DenseMlp::bind(&[2, 3], &names, &pnames, &[vec![0.0; 5], vec![0.0; 3]]).unwrap_err();
        assert!(err.to_string().contains("needs 6"), "{err}");
    }
}
