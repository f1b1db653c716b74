//! QMIX's gradient step on the host ([`super`]): the GRU agent unrolled over whole episodes and
//! its backpropagation through time, the hypernetwork mixer forward and backward, the TD loss
//! gradient in closed form, and [`Adam::step_host`] on the parameter buffers, all on plain
//! `f32` buffers and the `gemm` kernels of [`crate::core::dense`].
//!
//! Why: the candle path (`train_step_autograd`, kept as the reference the tests compare with)
//! builds ~40 small tensors per agent step and time step, 129 steps x 2 networks per gradient
//! step, and walks that graph back; most of its time went to allocation, elementwise maps and
//! the graph walk, not to the multiply-adds. Here the non-recurrent layers (`fc1`, the GRU's
//! input projection, `fc2`) run as one gemm over every time step at once; only the hidden
//! projection `h W_hh^T` and its transpose in the backward are per time step.
//!
//! The function is the same as the candle path's:
//! - agent: `e = relu(x W1^T + b1)`, `gi = e W_ih^T + b_ih`, `gh = h W_hh^T + b_hh`, gates in
//!   candle_nn's order `(r, z, n)`: `r = sigmoid(gi_r + gh_r)`, `z = sigmoid(gi_z + gh_z)`,
//!   `n = tanh(gi_n + r gh_n)`, `h' = z h - (z - 1) n`, `q = h' W2^T + b2`; sigmoid as
//!   candle computes it (`1 / (exp(-x) + 1)`, libm's `expf`), tanh libm's `tanhf`;
//! - mixer: `Q_tot = elu(q . |W1(s)| + b1(s)) . |W2(s)| + V(s)`;
//! - loss: `sum_k mask_k (Q_tot_k - y_k)^2 / n_valid`, so `dL/dQ_tot_k = 2 mask_k (Q_tot_k - y_k)
//!   / n_valid`.
//!
//! Rows are packed: the batch's episodes are sorted longest first, so the episodes still running
//! at time t are a prefix of the batch, and only their rows are computed (the candle path pads
//! every episode to the batch's longest, and masks). A padded row's loss mask is 0, its
//! gradient is 0 and its hidden state feeds no valid row, so leaving it out changes no value:
//! the gradient step is the same, on `sum_b (len_b + 1)` time steps instead of
//! `bsz * (l_max + 1)`. Late in training, when most episodes end in 30-60 steps but a batch of 32
//! nearly always holds one that ran to the limit, that is 2-3x fewer multiply-adds.
//!
//! And so are the gradients, candle's conventions included: `d|x|/dx = 1` at `x >= 0`, else -1;
//! `d elu(x)/dx = 1` at `x > 0`, else `elu(x) + 1`; sigmoid' `= (1 - s) s`, tanh' `= 1 - t^2`.
//! ReLU passes the gradient where its output is positive (candle: where its input is `>= 0`;
//! they differ only at an input of exactly 0). Sums run in a different order than candle's, so
//! results agree to float rounding (`tests::host_update_matches_autograd`).

use crate::algos::marl::{write_state_row, Dims};
use crate::core::dense::{
    exp_f32, linear_param_grads, matmul, sigmoid_f32, tanh_f32, DenseMlp, Tape,
};
use crate::core::optim::{named_vars, Adam};
use crate::error::{Result, TrainerError};
use candle_nn::VarMap;

use super::replay::StoredEpisode;
use super::{agent_in, next_agent_values, td_target, write_agent_row, Mixer, QmixConfig, RnnAgent};
use crate::algos::marl::ObsEncoder;

/// Indices of the agent's parameters in the optimiser's list.
#[derive(Debug, Clone, Copy)]
struct AgentIx {
    /// Width of an input row (the encoded observation, last action and id one-hots).
    aw: usize,
    fc1_w: usize,
    fc1_b: usize,
    w_ih: usize,
    w_hh: usize,
    b_ih: usize,
    b_hh: usize,
    fc2_w: usize,
    fc2_b: usize,
}

/// One unroll of the agent over packed rows (`live[t]` rows at time t, starting at packed row
/// `sum(live[..t])`; see [`agent_forward`]), and what its backward needs. `mt` is the number of
/// packed rows.
#[derive(Debug, Default)]
struct AgentTape {
    /// Post-ReLU `fc1` outputs `[mt, h]`.
    e: Vec<f32>,
    /// Input projections `[mt, 3h]`.
    gi: Vec<f32>,
    /// Each row's hidden state before and after its step, `[mt, h]` each.
    hprev: Vec<f32>,
    hout: Vec<f32>,
    /// Gates `r`, `z`, `n` and the hidden projection's `n` block, `[mt, h]` each.
    r: Vec<f32>,
    z: Vec<f32>,
    n: Vec<f32>,
    ghn: Vec<f32>,
    /// Q values `[mt, n_actions]`.
    q: Vec<f32>,
    /// Scratch: one step's hidden projection `[rows, 3h]`.
    gh: Vec<f32>,
}

/// The mixer's forward on `m` rows and what its backward needs.
#[derive(Debug, Default)]
struct MixerTape {
    w1: Tape,
    b1: Tape,
    w2: Tape,
    v: Tape,
    /// `q . |W1| + b1` and its elu, `[m, embed]`.
    pre: Vec<f32>,
    hid: Vec<f32>,
    q_tot: Vec<f32>,
}

/// A sampled batch, its episodes sorted longest first, packed for the host step: time-major,
/// and at each time step only the episodes still running (a prefix of the batch).
#[derive(Debug, Default)]
struct Batch {
    /// Agent rows at t = 0..=l_max (`n_agents` per episode with `len >= t`), and the packed
    /// index of each step's first row (row `off[t] + b * n_agents + a`).
    live: Vec<usize>,
    off: Vec<usize>,
    /// Transitions at t = 0..l_max (episodes with `len > t`), and the packed index of each
    /// step's first (transition `k = off_tr[t] + b`).
    live_tr: Vec<usize>,
    off_tr: Vec<usize>,
    /// Agent inputs `[packed rows, agent_in]`.
    x: Vec<f32>,
    /// States at t and t + 1 of each transition, `[transitions, state_dim]`.
    s_now: Vec<f32>,
    s_next: Vec<f32>,
    /// Each transition's actions `[transitions, n_agents]`, team reward and terminal flag.
    taken: Vec<usize>,
    rew: Vec<f32>,
    term: Vec<bool>,
}

/// The online and target QMIX parameters as host buffers for one iteration's gradient steps.
pub(super) struct HostQmix {
    params: Vec<Vec<f32>>,
    target: Vec<Vec<f32>>,
    grads: Vec<Vec<f32>>,
    ix: AgentIx,
    /// `hyper_w1`, `hyper_b1`, `hyper_w2`, `hyper_v`.
    hyper: [DenseMlp; 4],
    d: Dims,
    /// The agent's observation encoding (its input rows).
    enc: ObsEncoder,
    hidden: usize,
    embed: usize,
    online: AgentTape,
    tgt: AgentTape,
    mix: MixerTape,
    tmix: MixerTape,
    batch: Batch,
    /// Backward scratch.
    d_q: Vec<f32>,
    d_hq: Vec<f32>,
    dh: Vec<f32>,
    dgi: Vec<f32>,
    dgh: Vec<f32>,
    de: Vec<f32>,
    d_hyper: [Vec<f32>; 4],
    d_chosen: Vec<f32>,
}

impl HostQmix {
    /// Reads the online parameters from `opt` and the target ones from `target_vm` (the same
    /// names, so the same order); `agent` and `mixer` name the layers.
    pub(super) fn new(
        agent: &RnnAgent,
        mixer: &Mixer,
        opt: &Adam,
        target_vm: &VarMap,
        d: Dims,
    ) -> Result<Self> {
        let names = opt.param_names();
        let params = opt.read_params()?;
        let tvars = named_vars(target_vm);
        if tvars.len() != names.len() || tvars.iter().zip(&names).any(|((n, _), m)| n != m) {
            return Err(TrainerError::Config(
                "the QMIX target networks' parameters are not the online ones'".into(),
            ));
        }
        let target = tvars
            .iter()
            .map(|(_, v)| Ok(v.as_tensor().flatten_all()?.to_vec1::<f32>()?))
            .collect::<Result<Vec<_>>>()?;
        let h = agent.hidden;
        let ix = agent_ix(agent, &names, &params, d)?;
        let bind =
            |m: &crate::core::nn::Mlp| DenseMlp::bind(m.dims(), m.param_names(), &names, &params);
        let hyper = [
            bind(&mixer.hyper_w1)?,
            bind(&mixer.hyper_b1)?,
            bind(&mixer.hyper_w2)?,
            bind(&mixer.hyper_v)?,
        ];
        let grads = params.iter().map(|p| vec![0.0; p.len()]).collect();
        Ok(HostQmix {
            params,
            target,
            grads,
            ix,
            enc: agent.enc.clone(),
            hyper,
            d,
            hidden: h,
            embed: mixer.embed,
            online: AgentTape::default(),
            tgt: AgentTape::default(),
            mix: MixerTape::default(),
            tmix: MixerTape::default(),
            batch: Batch::default(),
            d_q: Vec::new(),
            d_hq: Vec::new(),
            dh: Vec::new(),
            dgi: Vec::new(),
            dgh: Vec::new(),
            de: Vec::new(),
            d_hyper: Default::default(),
            d_chosen: Vec::new(),
        })
    }

    /// Writes the (updated) online parameters back into the optimiser's variables.
    pub(super) fn write_back(&self, opt: &Adam) -> Result<()> {
        opt.write_params(&self.params)
    }

    /// One gradient step on the episodes `eps`; returns the TD loss.
    pub(super) fn step(&mut self, cfg: &QmixConfig, eps: &[&StoredEpisode], opt: &mut Adam) -> f64 {
        // Longest first (stable), so that the episodes running at any t are a prefix.
        let mut sorted = eps.to_vec();
        sorted.sort_by_key(|e| std::cmp::Reverse(e.len));
        let eps = &sorted[..];
        self.fill_batch(eps);
        // A function compiled for AVX2 + FMA (see `dense::avx2_fma`; a closure would not get
        // the features: its loops stayed 4 wide and `floor` a libm call).
        #[cfg(target_arch = "x86_64")]
        if crate::core::dense::avx2_fma() {
            // SAFETY: the CPU has both features (checked just above).
            return unsafe { self.step_avx2(cfg, eps, opt) };
        }
        self.step_inlined(cfg, eps, opt)
    }

    /// [`HostQmix::step_inlined`] with AVX2 and FMA enabled (the same operations in the same
    /// order: Rust never fuses a multiply and an add by itself, so the same bits).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn step_avx2(
        &mut self,
        cfg: &QmixConfig,
        eps: &[&StoredEpisode],
        opt: &mut Adam,
    ) -> f64 {
        self.step_inlined(cfg, eps, opt)
    }

    /// The batch's inputs, packed (see [`Batch`]); `eps` sorted longest first.
    fn fill_batch(&mut self, eps: &[&StoredEpisode]) {
        let d = self.d;
        let (n, aw) = (d.n_agents, self.ix.aw);
        let l_max = eps.first().map_or(0, |e| e.len);
        let bt = &mut self.batch;
        let running = |t: usize| eps.iter().take_while(|e| e.len >= t).count();
        bt.live.clear();
        bt.off.clear();
        bt.live_tr.clear();
        bt.off_tr.clear();
        let (mut rows, mut trans) = (0, 0);
        for t in 0..=l_max {
            bt.off.push(rows);
            bt.live.push(running(t) * n);
            rows += bt.live[t];
            if t < l_max {
                bt.off_tr.push(trans);
                bt.live_tr.push(running(t + 1));
                trans += bt.live_tr[t];
            }
        }
        bt.x.clear();
        bt.x.resize(rows * aw, 0.0);
        let mut obs_f = vec![0.0f32; d.obs_dim];
        for t in 0..=l_max {
            for (b, e) in eps[..bt.live[t] / n].iter().enumerate() {
                for a in 0..n {
                    let r = bt.off[t] + b * n + a;
                    let o = (t * n + a) * d.obs_dim;
                    for (f, &v) in obs_f.iter_mut().zip(&e.obs[o..o + d.obs_dim]) {
                        *f = v as f32;
                    }
                    let last = (t > 0).then(|| e.actions[(t - 1) * n + a]);
                    write_agent_row(
                        &mut bt.x[r * aw..(r + 1) * aw],
                        d,
                        &self.enc,
                        &obs_f,
                        last,
                        a,
                    );
                }
            }
        }
        for v in [&mut bt.s_now, &mut bt.s_next] {
            v.clear();
            v.resize(trans * d.state_dim, 0.0);
        }
        bt.taken.clear();
        bt.taken.resize(trans * n, 0);
        bt.rew.clear();
        bt.rew.resize(trans, 0.0);
        bt.term.clear();
        bt.term.resize(trans, false);
        let mut st_f = vec![0.0f32; d.state_dim];
        for t in 0..l_max {
            for (b, e) in eps[..bt.live_tr[t]].iter().enumerate() {
                let k = bt.off_tr[t] + b;
                bt.rew[k] = e.reward[t];
                bt.term[k] = e.terminated && t + 1 == e.len;
                for (tt, dst) in [(t, &mut bt.s_now), (t + 1, &mut bt.s_next)] {
                    let s = &e.state[tt * d.state_dim..(tt + 1) * d.state_dim];
                    for (f, &v) in st_f.iter_mut().zip(s) {
                        *f = v as f32;
                    }
                    write_state_row(&mut dst[k * d.state_dim..(k + 1) * d.state_dim], &st_f);
                }
                for a in 0..n {
                    bt.taken[k * n + a] = e.actions[t * n + a] as usize;
                }
            }
        }
    }

    #[inline(always)]
    fn step_inlined(&mut self, cfg: &QmixConfig, eps: &[&StoredEpisode], opt: &mut Adam) -> f64 {
        let d = self.d;
        let (n, na) = (d.n_agents, d.n_actions);
        let (h, ix) = (self.hidden, self.ix);
        let bt = &self.batch;
        agent_forward(
            &self.params,
            ix,
            h,
            d,
            &bt.x,
            &bt.live,
            None,
            &mut self.online,
        );
        agent_forward(&self.target, ix, h, d, &bt.x, &bt.live, None, &mut self.tgt);
        // Chosen Q_i(tau_t, u_t) and the target mixer's per-agent inputs, [m, n] (transition k).
        let m: usize = bt.live_tr.iter().sum();
        let mut chosen = vec![0.0f32; m * n];
        let mut next_q = vec![0.0f32; m * n];
        let all = vec![true; na];
        for (t, &running) in bt.live_tr.iter().enumerate() {
            for (b, e) in eps[..running].iter().enumerate() {
                let k = bt.off_tr[t] + b;
                for a in 0..n {
                    let r = bt.off[t] + b * n + a;
                    chosen[k * n + a] = self.online.q[r * na + bt.taken[k * n + a]];
                    let mo = ((t + 1) * n + a) * na;
                    let av = if cfg.use_action_mask {
                        &e.avail[mo..mo + na]
                    } else {
                        &all[..]
                    };
                    // Episode b still runs at t + 1 (len_b > t), so it has that row.
                    let r1 = bt.off[t + 1] + b * n + a;
                    next_q[k * n + a] = next_agent_values(
                        &self.online.q[r1 * na..(r1 + 1) * na],
                        &self.tgt.q[r1 * na..(r1 + 1) * na],
                        av,
                        cfg.double_q,
                    );
                }
            }
        }
        let (n_agents, embed) = (n, self.embed);
        mixer_forward(
            &self.hyper,
            &self.params,
            n_agents,
            embed,
            &chosen,
            &bt.s_now,
            m,
            &mut self.mix,
        );
        mixer_forward(
            &self.hyper,
            &self.target,
            n_agents,
            embed,
            &next_q,
            &bt.s_next,
            m,
            &mut self.tmix,
        );
        // Every packed transition is valid (the padded ones are not there).
        let n_valid = (m as f32).max(1.0);
        let mut loss = 0.0f64;
        let mut d_qtot = vec![0.0f32; m];
        for (k, dq) in d_qtot.iter_mut().enumerate() {
            let y = td_target(bt.rew[k], cfg.gamma, bt.term[k], self.tmix.q_tot[k]);
            let diff = self.mix.q_tot[k] - y;
            loss += (diff * diff) as f64;
            *dq = 2.0 * diff / n_valid;
        }
        loss /= n_valid as f64;

        for g in &mut self.grads {
            g.iter_mut().for_each(|v| *v = 0.0);
        }
        self.mixer_backward(&d_qtot, &chosen, m);
        let bt = &self.batch;
        // Scatter dQ_tot/dq_i into the agent's Q rows.
        let mt: usize = bt.live.iter().sum();
        self.d_q.clear();
        self.d_q.resize(mt * na, 0.0);
        for (t, &running) in bt.live_tr.iter().enumerate() {
            for b in 0..running {
                let k = bt.off_tr[t] + b;
                for a in 0..n {
                    let r = bt.off[t] + b * n + a;
                    self.d_q[r * na + bt.taken[k * n + a]] += self.d_chosen[k * n + a];
                }
            }
        }
        self.agent_backward();
        opt.step_host(&mut self.params, &self.grads, cfg.lr);
        loss
    }

    /// Gradients of the mixer's hypernetworks into `grads`, and `dL/dq` into `d_chosen`.
    #[inline(always)]
    fn mixer_backward(&mut self, d_qtot: &[f32], q: &[f32], m: usize) {
        let (n, e) = (self.d.n_agents, self.embed);
        let t = &self.mix;
        let [dw1, db1, dw2, dv] = &mut self.d_hyper;
        dw1.clear();
        dw1.resize(m * n * e, 0.0);
        db1.clear();
        db1.resize(m * e, 0.0);
        dw2.clear();
        dw2.resize(m * e, 0.0);
        dv.clear();
        dv.resize(m, 0.0);
        self.d_chosen.clear();
        self.d_chosen.resize(m * n, 0.0);
        for k in 0..m {
            let g = d_qtot[k];
            dv[k] = g;
            let w1 = &t.w1.out[k * n * e..(k + 1) * n * e];
            let w2 = &t.w2.out[k * e..(k + 1) * e];
            for j in 0..e {
                let hid = t.hid[k * e + j];
                dw2[k * e + j] = g * hid * abs_grad(w2[j]);
                let dhid = g * w2[j].abs();
                let dpre = dhid
                    * if t.pre[k * e + j] > 0.0 {
                        1.0
                    } else {
                        hid + 1.0
                    };
                db1[k * e + j] = dpre;
                for i in 0..n {
                    dw1[k * n * e + i * e + j] = dpre * q[k * n + i] * abs_grad(w1[i * e + j]);
                    self.d_chosen[k * n + i] += dpre * w1[i * e + j].abs();
                }
            }
        }
        let s = &self.batch.s_now;
        let tapes = [
            &mut self.mix.w1,
            &mut self.mix.b1,
            &mut self.mix.w2,
            &mut self.mix.v,
        ];
        for ((mlp, tape), dout) in self.hyper.iter().zip(tapes).zip(&self.d_hyper) {
            mlp.backward(&self.params, s, tape, dout, &mut self.grads);
        }
    }

    /// Backpropagation through time of `d_q` into the agent's gradients, over the batch's
    /// packed rows.
    #[inline(always)]
    fn agent_backward(&mut self) {
        let (h, h3, na, aw) = (self.hidden, 3 * self.hidden, self.d.n_actions, self.ix.aw);
        let ix = self.ix;
        let tp = &self.online;
        let p = &self.params;
        let (live, off) = (&self.batch.live, &self.batch.off);
        let mt: usize = live.iter().sum();
        // fc2: dW2 = dQ^T h', db2 = sum dQ, dh' = dQ W2.
        linear_param_grads(
            &mut self.grads,
            ix.fc2_w,
            ix.fc2_b,
            (mt, na, h),
            &self.d_q,
            &tp.hout,
        );
        self.d_hq.resize(mt * h, 0.0);
        matmul(
            mt,
            h,
            na,
            &mut self.d_hq,
            false,
            &self.d_q,
            false,
            &p[ix.fc2_w],
            false,
        );
        self.dgi.resize(mt * h3, 0.0);
        self.dgh.resize(mt * h3, 0.0);
        // dL/dh of the rows running at t; rows past the last running one stay 0 until their
        // episode's last step is reached (going backwards, rows only join).
        self.dh.clear();
        self.dh.resize(live.first().copied().unwrap_or(0) * h, 0.0);
        for t in (0..live.len()).rev() {
            let (o, rows) = (off[t], live[t]);
            for (dh, g) in self.dh.iter_mut().zip(&self.d_hq[o * h..(o + rows) * h]) {
                *dh += g;
            }
            for r in 0..rows {
                let go = (o + r) * h3;
                let (dgi_r, rest) = self.dgi[go..go + h3].split_at_mut(h);
                let (dgi_z, dgi_n) = rest.split_at_mut(h);
                let (dgh_r, rest) = self.dgh[go..go + h3].split_at_mut(h);
                let (dgh_z, dgh_n) = rest.split_at_mut(h);
                let u = (o + r) * h;
                let (rg, z, nn, ghn) = (
                    &tp.r[u..u + h],
                    &tp.z[u..u + h],
                    &tp.n[u..u + h],
                    &tp.ghn[u..u + h],
                );
                let hp = &tp.hprev[u..u + h];
                let dh = &mut self.dh[r * h..(r + 1) * h];
                for j in 0..h {
                    let g = dh[j];
                    let dz = g * hp[j] - g * nn[j];
                    let dn = -(g * (z[j] - 1.0));
                    dh[j] = g * z[j];
                    let dpn = dn * (1.0 - nn[j] * nn[j]);
                    let dpr = dpn * ghn[j] * ((1.0 - rg[j]) * rg[j]);
                    let dpz = dz * ((1.0 - z[j]) * z[j]);
                    dgi_r[j] = dpr;
                    dgi_z[j] = dpz;
                    dgi_n[j] = dpn;
                    dgh_r[j] = dpr;
                    dgh_z[j] = dpz;
                    dgh_n[j] = dpn * rg[j];
                }
            }
            // dh_{t-1} += dgh W_hh.
            matmul(
                rows,
                h,
                h3,
                &mut self.dh,
                true,
                &self.dgh[o * h3..(o + rows) * h3],
                false,
                &p[ix.w_hh],
                false,
            );
        }
        // Weight gradients over every time step at once.
        linear_param_grads(
            &mut self.grads,
            ix.w_hh,
            ix.b_hh,
            (mt, h3, h),
            &self.dgh,
            &tp.hprev,
        );
        linear_param_grads(
            &mut self.grads,
            ix.w_ih,
            ix.b_ih,
            (mt, h3, h),
            &self.dgi,
            &tp.e,
        );
        self.de.resize(mt * h, 0.0);
        matmul(
            mt,
            h,
            h3,
            &mut self.de,
            false,
            &self.dgi,
            false,
            &p[ix.w_ih],
            false,
        );
        for (d, e) in self.de.iter_mut().zip(&tp.e) {
            *d = if *e > 0.0 { *d } else { 0.0 };
        }
        linear_param_grads(
            &mut self.grads,
            ix.fc1_w,
            ix.fc1_b,
            (mt, h, aw),
            &self.de,
            &self.batch.x,
        );
    }
}

/// A host snapshot of the online agent for one collection (the parameters do not change while
/// the episodes are collected): one GRU step per env step on `rows` rows with no tensor built.
pub(super) struct HostAgent {
    params: Vec<Vec<f32>>,
    ix: AgentIx,
    hidden: usize,
    d: Dims,
    tape: AgentTape,
    h: Vec<f32>,
}

impl HostAgent {
    /// Copies the agent's current parameters from `opt`, with a zero hidden state for `rows`.
    pub(super) fn new(agent: &RnnAgent, opt: &Adam, d: Dims, rows: usize) -> Result<Self> {
        let names = opt.param_names();
        let params = opt.read_params()?;
        let ix = agent_ix(agent, &names, &params, d)?;
        Ok(HostAgent {
            params,
            ix,
            hidden: agent.hidden,
            d,
            tape: AgentTape::default(),
            h: vec![0.0; rows * agent.hidden],
        })
    }

    /// One step: inputs `[rows, agent_in]` -> Q `[rows, n_actions]`; the hidden state advances.
    pub(super) fn step(&mut self, x: &[f32]) -> &[f32] {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has both features (checked just above).
            unsafe { self.step_avx2(x) };
            return &self.tape.q;
        }
        self.step_inlined(x);
        &self.tape.q
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn step_avx2(&mut self, x: &[f32]) {
        self.step_inlined(x)
    }

    #[inline(always)]
    fn step_inlined(&mut self, x: &[f32]) {
        let rows = self.h.len() / self.hidden;
        agent_forward(
            &self.params,
            self.ix,
            self.hidden,
            self.d,
            x,
            &[rows],
            Some(&self.h),
            &mut self.tape,
        );
        self.h.copy_from_slice(&self.tape.hout);
    }
}

/// Where the agent's parameters are in the optimiser's list `names` (checked for size).
fn agent_ix(agent: &RnnAgent, names: &[String], params: &[Vec<f32>], d: Dims) -> Result<AgentIx> {
    let h = agent.hidden;
    let find = |name: &str, len: usize| -> Result<usize> {
        let i = names.iter().position(|n| n == name).ok_or_else(|| {
            TrainerError::Config(format!("parameter `{name}` is not in the optimiser"))
        })?;
        if params[i].len() != len {
            return Err(TrainerError::Config(format!(
                "parameter `{name}` has {} values, expected {len}",
                params[i].len()
            )));
        }
        Ok(i)
    };
    let (fc1, fc2) = (agent.fc1.param_names(), agent.fc2.param_names());
    let (aw, na) = (agent_in(d, &agent.enc), d.n_actions);
    let ix = AgentIx {
        aw,
        fc1_w: find(&fc1[0].0, h * aw)?,
        fc1_b: find(&fc1[0].1, h)?,
        w_ih: find("agent.gru.weight_ih_l0", 3 * h * h)?,
        w_hh: find("agent.gru.weight_hh_l0", 3 * h * h)?,
        b_ih: find("agent.gru.bias_ih_l0", 3 * h)?,
        b_hh: find("agent.gru.bias_hh_l0", 3 * h)?,
        fc2_w: find(&fc2[0].0, na * h)?,
        fc2_b: find(&fc2[0].1, na)?,
    };
    if agent.fc1.dims() != [aw, h] || agent.fc2.dims() != [h, na] {
        return Err(TrainerError::Config(
            "the QMIX agent's fc1 and fc2 must be single layers".into(),
        ));
    }
    Ok(ix)
}

/// candle's `d|x|/dx`: 1 at `x >= 0`, else -1.
#[inline(always)]
fn abs_grad(x: f32) -> f32 {
    if x >= 0.0 {
        1.0
    } else {
        -1.0
    }
}

/// `y[m, width] = bias` broadcast over the rows.
#[inline(always)]
fn fill_bias(y: &mut Vec<f32>, m: usize, bias: &[f32]) {
    y.resize(m * bias.len(), 0.0);
    for row in y.chunks_exact_mut(bias.len()) {
        row.copy_from_slice(bias);
    }
}

/// The agent unrolled over packed rows: `live[t]` rows at time t (non-increasing: the rows of
/// step t are the first `live[t]` of step t - 1), step t's rows starting at packed row
/// `sum(live[..t])`. Step 0 starts from `h0` (`[live[0], h]`; `None`: zeros).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn agent_forward(
    p: &[Vec<f32>],
    ix: AgentIx,
    h: usize,
    d: Dims,
    x: &[f32],
    live: &[usize],
    h0: Option<&[f32]>,
    tp: &mut AgentTape,
) {
    let (h3, na, aw) = (3 * h, d.n_actions, ix.aw);
    let mt: usize = live.iter().sum();
    fill_bias(&mut tp.e, mt, &p[ix.fc1_b]);
    matmul(mt, h, aw, &mut tp.e, true, x, false, &p[ix.fc1_w], true);
    tp.e.iter_mut().for_each(|v| *v = v.max(0.0));
    fill_bias(&mut tp.gi, mt, &p[ix.b_ih]);
    matmul(mt, h3, h, &mut tp.gi, true, &tp.e, false, &p[ix.w_ih], true);
    for v in [
        &mut tp.hprev,
        &mut tp.hout,
        &mut tp.r,
        &mut tp.z,
        &mut tp.n,
        &mut tp.ghn,
    ] {
        v.resize(mt * h, 0.0);
    }
    let (mut o, mut o_prev) = (0, 0);
    for (t, &rows) in live.iter().enumerate() {
        let hp = &mut tp.hprev[o * h..(o + rows) * h];
        match (t, h0) {
            (0, Some(h0)) => hp.copy_from_slice(&h0[..rows * h]),
            (0, None) => hp.fill(0.0),
            _ => hp.copy_from_slice(&tp.hout[o_prev * h..(o_prev + rows) * h]),
        }
        fill_bias(&mut tp.gh, rows, &p[ix.b_hh]);
        let hp = &tp.hprev[o * h..(o + rows) * h];
        matmul(rows, h3, h, &mut tp.gh, true, hp, false, &p[ix.w_hh], true);
        for r in 0..rows {
            let go = (o + r) * h3;
            let (gi_r, gi_z, gi_n) = (
                &tp.gi[go..go + h],
                &tp.gi[go + h..go + 2 * h],
                &tp.gi[go + 2 * h..go + h3],
            );
            let gh = &tp.gh[r * h3..(r + 1) * h3];
            let (gh_r, gh_z, gh_n) = (&gh[..h], &gh[h..2 * h], &gh[2 * h..h3]);
            let u = (o + r) * h;
            let hprev = &tp.hprev[u..u + h];
            let hnext = &mut tp.hout[u..u + h];
            let out_r = &mut tp.r[u..u + h];
            let out_z = &mut tp.z[u..u + h];
            let out_n = &mut tp.n[u..u + h];
            let out_ghn = &mut tp.ghn[u..u + h];
            // Every slice is h long, so the bounds checks go and the loop vectorises.
            for j in 0..h {
                let rg = sigmoid_f32(gi_r[j] + gh_r[j]);
                let z = sigmoid_f32(gi_z[j] + gh_z[j]);
                let nn = tanh_f32(gi_n[j] + rg * gh_n[j]);
                hnext[j] = z * hprev[j] - (z - 1.0) * nn;
                out_r[j] = rg;
                out_z[j] = z;
                out_n[j] = nn;
                out_ghn[j] = gh_n[j];
            }
        }
        o_prev = o;
        o += rows;
    }
    fill_bias(&mut tp.q, mt, &p[ix.fc2_b]);
    matmul(
        mt,
        na,
        h,
        &mut tp.q,
        true,
        &tp.hout,
        false,
        &p[ix.fc2_w],
        true,
    );
}

/// The mixer on `m` rows of per-agent values `q [m, n]` and states `s [m, state_dim]`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn mixer_forward(
    hyper: &[DenseMlp; 4],
    p: &[Vec<f32>],
    n: usize,
    e: usize,
    q: &[f32],
    s: &[f32],
    m: usize,
    t: &mut MixerTape,
) {
    hyper[0].forward(p, s, m, &mut t.w1);
    hyper[1].forward(p, s, m, &mut t.b1);
    hyper[2].forward(p, s, m, &mut t.w2);
    hyper[3].forward(p, s, m, &mut t.v);
    t.pre.resize(m * e, 0.0);
    t.hid.resize(m * e, 0.0);
    t.q_tot.resize(m, 0.0);
    for k in 0..m {
        let w1 = &t.w1.out[k * n * e..(k + 1) * n * e];
        let mut out = 0.0f32;
        for j in 0..e {
            let mut pre = 0.0f32;
            for i in 0..n {
                pre += q[k * n + i] * w1[i * e + j].abs();
            }
            pre += t.b1.out[k * e + j];
            let hid = if pre.is_sign_positive() {
                pre
            } else {
                exp_f32(pre) - 1.0
            };
            t.pre[k * e + j] = pre;
            t.hid[k * e + j] = hid;
            out += hid * t.w2.out[k * e + j].abs();
        }
        t.q_tot[k] = out + t.v.out[k];
    }
}
