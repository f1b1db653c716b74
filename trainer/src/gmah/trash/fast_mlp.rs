//! Batch-1 host forwards of the deployed networks (the low level, the high level, the trigger's
//! encoder and the goal mixer), for the per-step decisions of the ROS nodes and of
//! [`crate::gmah::trash::deploy::TeamEvaluator`].
//!
//! Why: a candle forward of one row pays a tensor allocation, a dispatch and a gemm set-up per
//! op (about 6 µs for the low level's 88 -> 128 -> 128 -> 6 MLP here, most of it overhead: the
//! network is only 28k multiply-adds). These are plain loops over copies of the same weights,
//! built once at load.
//!
//! Layout: each weight is stored transposed (`[in, out]`), so a layer is `y = b`, then
//! `y += x_i * W[i, :]` for each input `i` in order: the inner loop runs over contiguous
//! outputs (LLVM vectorises it without reassociating anything) and inputs that are exactly zero
//! (the one-hots, ReLU's zeros) are skipped, which adds nothing to any output. The sums are in a
//! different order than candle's gemm, so outputs agree with the candle path to float rounding
//! (tested in `deploy.rs` against it), not bit for bit; they are bit-identical between runs and
//! machines (no FMA, no runtime dispatch).

use candle_nn::VarMap;

use crate::error::{Result, TrainerError};

/// Widest layer (input or output) the host forward handles, so scratch rows live on the stack.
pub const MAX_WIDTH: usize = 512;

/// One linear layer, weight transposed.
#[derive(Debug, Clone)]
struct Layer {
    /// `[inp, out]` row-major.
    wt: Vec<f32>,
    bias: Vec<f32>,
    inp: usize,
    out: usize,
}

impl Layer {
    /// `y = W x + b` (`x` is `inp` long, `y` is `out` long): with AVX where the CPU has it
    /// (the same operations on wider registers, so the same bits), else the baseline's SSE2.
    #[inline]
    fn apply(&self, x: &[f32], y: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx") {
                // SAFETY: the CPU supports AVX (checked just above).
                unsafe { self.apply_avx(x, y) };
                return;
            }
        }
        self.apply_plain(x, y);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    unsafe fn apply_avx(&self, x: &[f32], y: &mut [f32]) {
        self.apply_plain(x, y);
    }

    /// The loop itself. `#[inline(always)]` so each caller compiles it for its own target
    /// features. No FMA: a fused multiply-add would round differently from the plain path.
    #[inline(always)]
    fn apply_plain(&self, x: &[f32], y: &mut [f32]) {
        let y = &mut y[..self.out];
        y.copy_from_slice(&self.bias);
        for (xi, w) in x[..self.inp].iter().zip(self.wt.chunks_exact(self.out)) {
            if *xi == 0.0 {
                continue;
            }
            for (yo, wo) in y.iter_mut().zip(w) {
                *yo += xi * wo;
            }
        }
    }
}

/// A ReLU MLP (`crate::core::nn::Mlp`'s architecture: Linear, ReLU, ..., Linear) on the host.
#[derive(Debug, Clone)]
pub struct HostMlp {
    layers: Vec<Layer>,
}

fn tensor_of(
    data: &std::collections::HashMap<String, candle_core::Var>,
    name: &str,
) -> Result<(Vec<usize>, Vec<f32>)> {
    let var = data
        .get(name)
        .ok_or_else(|| TrainerError::Config(format!("parameter `{name}` is not in the var map")))?;
    let t = var.as_tensor();
    Ok((t.dims().to_vec(), t.flatten_all()?.to_vec1::<f32>()?))
}

impl HostMlp {
    /// Copies the MLP stored under `prefix` in `varmap` (`<prefix>.<i>.weight` `[out, in]` and
    /// `<prefix>.<i>.bias` `[out]`, i = 0, 1, ... while present; the names `Mlp::new` declares).
    pub fn from_varmap(varmap: &VarMap, prefix: &str) -> Result<Self> {
        let data = varmap
            .data()
            .lock()
            .map_err(|_| TrainerError::Config(format!("the var map of `{prefix}` is poisoned")))?;
        let mut layers = Vec::new();
        while data.contains_key(&format!("{prefix}.{}.weight", layers.len())) {
            let i = layers.len();
            let (wd, w) = tensor_of(&data, &format!("{prefix}.{i}.weight"))?;
            let (bd, bias) = tensor_of(&data, &format!("{prefix}.{i}.bias"))?;
            let [out, inp] = wd[..] else {
                return Err(TrainerError::Config(format!(
                    "`{prefix}.{i}.weight` has shape {wd:?}, expected [out, in]"
                )));
            };
            if bd != [out] || inp == 0 || out == 0 || inp > MAX_WIDTH || out > MAX_WIDTH {
                return Err(TrainerError::Config(format!(
                    "`{prefix}.{i}`: weight {wd:?} and bias {bd:?} do not make a layer of at \
                     most {MAX_WIDTH} wide"
                )));
            }
            if let Some(prev) = layers.last().map(|l: &Layer| l.out) {
                if prev != inp {
                    return Err(TrainerError::Config(format!(
                        "`{prefix}.{i}` reads {inp} values, the layer before gives {prev}"
                    )));
                }
            }
            let mut wt = vec![0.0; inp * out];
            for o in 0..out {
                for k in 0..inp {
                    wt[k * out + o] = w[o * inp + k];
                }
            }
            layers.push(Layer { wt, bias, inp, out });
        }
        if layers.is_empty() {
            return Err(TrainerError::Config(format!(
                "no layers under `{prefix}` in the var map"
            )));
        }
        Ok(HostMlp { layers })
    }

    pub fn in_dim(&self) -> usize {
        self.layers[0].inp
    }

    pub fn out_dim(&self) -> usize {
        self.layers[self.layers.len() - 1].out
    }

    /// The forward of one row: `x` is [`HostMlp::in_dim`] long, `out` at least
    /// [`HostMlp::out_dim`] (the rest of `out` is left alone). ReLU between layers, none after
    /// the last.
    pub fn forward(&self, x: &[f32], out: &mut [f32]) {
        let mut bufs = [[0.0f32; MAX_WIDTH]; 2];
        let [a, b] = &mut bufs;
        // Swapped by reference each layer (the arrays themselves never move).
        let (mut a, mut b) = (a, b);
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            if i == last {
                let src: &[f32] = if i == 0 { x } else { &a[..layer.inp] };
                layer.apply(src, out);
                return;
            }
            if i == 0 {
                layer.apply(x, b);
            } else {
                layer.apply(&a[..layer.inp], b);
            }
            for v in &mut b[..layer.out] {
                *v = v.max(0.0);
            }
            std::mem::swap(&mut a, &mut b);
        }
    }
}

/// The goal mixer (`crate::gmah::trash::mix::GoalMixer`) on the host: the trunk on the scaled
/// state, the `|W1|`, `b1`, `|W2|` and `V` heads, then `elu(q . |W1| + b1) . |W2| + V`.
#[derive(Debug, Clone)]
pub struct HostMixer {
    trunk: HostMlp,
    w1: HostMlp,
    b1: HostMlp,
    w2: HostMlp,
    v: HostMlp,
    n_agents: usize,
    embed: usize,
    state_scale: f32,
}

impl HostMixer {
    /// Copies the mixer's weights (`mixer.trunk.*`, `mixer.w1.*`, ...) from its var map.
    pub fn from_mixer(m: &crate::gmah::trash::mix::GoalMixer) -> Result<Self> {
        let get = |name: &str| HostMlp::from_varmap(&m.varmap, &format!("mixer.{name}"));
        let (n, e) = (m.spec.n_agents, m.spec.embed);
        let h = HostMixer {
            trunk: get("trunk")?,
            w1: get("w1")?,
            b1: get("b1")?,
            w2: get("w2")?,
            v: get("v")?,
            n_agents: n,
            embed: e,
            state_scale: crate::gmah::trash::mix::STATE_SCALE as f32,
        };
        let hid = h.trunk.out_dim();
        let fits = h.trunk.in_dim() == m.spec.state_dim
            && [&h.w1, &h.b1, &h.w2, &h.v]
                .iter()
                .all(|x| x.in_dim() == hid)
            && h.w1.out_dim() == n * e
            && h.b1.out_dim() == e
            && h.w2.out_dim() == e
            && h.v.out_dim() == 1;
        if !fits {
            return Err(TrainerError::Config(format!(
                "the mixer's weights do not fit its spec {:?}",
                m.spec
            )));
        }
        Ok(h)
    }

    /// `Q_tot` of one joint step: `state` is the global state, `qs` one value per agent.
    pub fn q_tot(&self, state: &[f32], qs: &[f32]) -> Result<f32> {
        let sd = self.trunk.in_dim();
        if state.len() != sd || qs.len() != self.n_agents {
            return Err(TrainerError::Config(format!(
                "the mixer takes a {sd}-value state and {} values, got {} and {}",
                self.n_agents,
                state.len(),
                qs.len()
            )));
        }
        let mut s = [0.0f32; MAX_WIDTH];
        for (o, &x) in s.iter_mut().zip(state) {
            *o = x * self.state_scale;
        }
        let mut h = [0.0f32; MAX_WIDTH];
        self.trunk.forward(&s[..sd], &mut h);
        let hd = self.trunk.out_dim();
        for v in &mut h[..hd] {
            *v = v.max(0.0);
        }
        let h = &h[..hd];
        let e = self.embed;
        let mut w1 = [0.0f32; MAX_WIDTH];
        self.w1.forward(h, &mut w1);
        let mut b1 = [0.0f32; MAX_WIDTH];
        self.b1.forward(h, &mut b1);
        let mut w2 = [0.0f32; MAX_WIDTH];
        self.w2.forward(h, &mut w2);
        let mut b2 = [0.0f32; 1];
        self.v.forward(h, &mut b2);
        let mut total = 0.0f32;
        for j in 0..e {
            let mut z = 0.0f32;
            for (k, &q) in qs.iter().enumerate() {
                z += q * w1[k * e + j].abs();
            }
            let z = z + b1[j];
            // candle's ELU (alpha 1): x for x >= +0, else exp(x) - 1.
            let act = if z.is_sign_positive() {
                z
            } else {
                z.exp() - 1.0
            };
            total += act * w2[j].abs();
        }
        Ok(total + b2[0])
    }
}
