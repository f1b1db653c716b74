//! QMIX's networks and value rules: the GRU agent [`RnnAgent`] and its input rows, the
//! monotonic [`Mixer`] with hypernetworks on the state, the masked argmax, the double-Q target
//! and epsilon-greedy action selection (see [`super`]).

use crate::algos::marl::{Dims, ObsEncoder};
use crate::core::nn::Mlp;
use crate::core::optim::named_vars;
use crate::error::Result;
use candle_core::{DType, Device, Module, Tensor};
use candle_nn::rnn::{GRUConfig, GRU, RNN};
use candle_nn::{Init, VarBuilder, VarMap};
use gmah_env::Action;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Width of the agent network's input, the observation encoded by `enc`.
pub fn agent_in(d: Dims, enc: &ObsEncoder) -> usize {
    enc.width() + d.n_actions + d.n_agents
}

/// Writes `[encoded obs | one_hot(last action) | one_hot(agent)]` (`last = None` at t = 0; the
/// raw encoding is `obs / 9`).
pub fn write_agent_row(
    row: &mut [f32],
    d: Dims,
    enc: &ObsEncoder,
    raw_obs: &[f32],
    last: Option<Action>,
    agent: usize,
) {
    let w = enc.width();
    row.iter_mut().for_each(|x| *x = 0.0);
    enc.write(raw_obs, &mut row[..w]);
    if let Some(u) = last {
        row[w + u as usize] = 1.0;
    }
    row[w + d.n_actions + agent] = 1.0;
}

/// The recurrent agent network (`agent.fc1`, `agent.gru`, `agent.fc2`).
pub struct RnnAgent {
    pub(super) fc1: Mlp,
    gru: GRU,
    pub(super) fc2: Mlp,
    pub hidden: usize,
    /// How the agent sees its observation ([`crate::algos::marl::Encoding`]).
    pub enc: ObsEncoder,
}

impl RnnAgent {
    pub fn new(
        d: Dims,
        enc: ObsEncoder,
        hidden: usize,
        varmap: &VarMap,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        let vb = VarBuilder::from_varmap(varmap, DType::F32, &Device::Cpu).pp("agent");
        let fc1 = Mlp::new(vb.pp("fc1"), &[agent_in(d, &enc), hidden])?;
        let fc2 = Mlp::new(vb.pp("fc2"), &[hidden, d.n_actions])?;
        let zero = Init::Const(0.0);
        let gcfg = GRUConfig {
            w_ih_init: zero,
            w_hh_init: zero,
            b_ih_init: Some(zero),
            b_hh_init: Some(zero),
        };
        let gru = candle_nn::rnn::gru(hidden, hidden, gcfg, vb.pp("gru"))?;
        fc1.init_orthogonal(varmap, 2f64.sqrt(), 2f64.sqrt(), rng)?;
        fc2.init_orthogonal(varmap, 1.0, 1.0, rng)?;
        // PyTorch's GRUCell init: U(-1/sqrt(h), 1/sqrt(h)) for every weight and bias, seeded here.
        let bound = 1.0 / (hidden as f32).sqrt();
        for (name, var) in named_vars(varmap) {
            if name.starts_with("agent.gru.") {
                let v: Vec<f32> = (0..var.elem_count())
                    .map(|_| rng.gen_range(-bound..bound))
                    .collect();
                var.set(&Tensor::from_vec(v, var.shape().clone(), &Device::Cpu)?)?;
            }
        }
        Ok(RnnAgent {
            fc1,
            gru,
            fc2,
            hidden,
            enc,
        })
    }

    /// Width of an input row.
    pub fn in_dim(&self) -> usize {
        self.fc1.in_dim()
    }

    /// `[rows, hidden]` zeros.
    pub fn zero_hidden(&self, rows: usize) -> Result<Tensor> {
        Ok(self.gru.zero_state(rows)?.h().clone())
    }

    /// One step: inputs `[rows, agent_in]`, hidden `[rows, hidden]` -> (Q `[rows, n_actions]`,
    /// new hidden).
    pub fn step(&self, x: &Tensor, h: &Tensor) -> Result<(Tensor, Tensor)> {
        let e = self.fc1.forward(x)?.relu()?;
        let st = self
            .gru
            .step(&e, &candle_nn::rnn::GRUState { h: h.clone() })?;
        let h = st.h().clone();
        Ok((self.fc2.forward(&h)?, h))
    }
}

/// The monotonic mixing network with hypernetworks on the state (`mixer.*`).
pub struct Mixer {
    pub(super) hyper_w1: Mlp,
    pub(super) hyper_b1: Mlp,
    pub(super) hyper_w2: Mlp,
    pub(super) hyper_v: Mlp,
    n_agents: usize,
    pub(super) embed: usize,
}

impl Mixer {
    pub fn new(
        d: Dims,
        embed: usize,
        hyper: usize,
        varmap: &VarMap,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        let vb = VarBuilder::from_varmap(varmap, DType::F32, &Device::Cpu).pp("mixer");
        let s = d.state_dim;
        let hyper_w1 = Mlp::new(vb.pp("hyper_w1"), &[s, hyper, d.n_agents * embed])?;
        let hyper_b1 = Mlp::new(vb.pp("hyper_b1"), &[s, embed])?;
        let hyper_w2 = Mlp::new(vb.pp("hyper_w2"), &[s, hyper, embed])?;
        let hyper_v = Mlp::new(vb.pp("hyper_v"), &[s, embed, 1])?;
        for m in [&hyper_w1, &hyper_b1, &hyper_w2, &hyper_v] {
            m.init_orthogonal(varmap, 2f64.sqrt(), 1.0, rng)?;
        }
        Ok(Mixer {
            hyper_w1,
            hyper_b1,
            hyper_w2,
            hyper_v,
            n_agents: d.n_agents,
            embed,
        })
    }

    /// `q [b, n_agents]`, `state [b, state_dim]` (scaled) -> `Q_tot [b]`.
    pub fn forward(&self, q: &Tensor, state: &Tensor) -> Result<Tensor> {
        let b = q.dim(0)?;
        let w1 = self
            .hyper_w1
            .forward(state)?
            .abs()?
            .reshape((b, self.n_agents, self.embed))?;
        let b1 = self.hyper_b1.forward(state)?.reshape((b, 1, self.embed))?;
        let hidden = (q.reshape((b, 1, self.n_agents))?.matmul(&w1)? + b1)?.elu(1.0)?;
        let w2 = self
            .hyper_w2
            .forward(state)?
            .abs()?
            .reshape((b, self.embed, 1))?;
        let v = self.hyper_v.forward(state)?.reshape((b, 1, 1))?;
        Ok((hidden.matmul(&w2)? + v)?.reshape(b)?)
    }
}

/// Greedy choice over the available actions of one row of Q values: `(index, value)`.
pub fn masked_argmax(q: &[f32], avail: &[bool]) -> (usize, f32) {
    let mut best: Option<usize> = None;
    for (i, &ok) in avail.iter().enumerate() {
        if ok && best.is_none_or(|b| q[i] > q[b]) {
            best = Some(i);
        }
    }
    let b = best.unwrap_or(0);
    (b, q[b])
}

/// The per-agent values the target mixer gets at the next step. Double Q: the online network's
/// greedy action, valued by the target network; otherwise the target network's own max.
pub fn next_agent_values(online: &[f32], target: &[f32], avail: &[bool], double_q: bool) -> f32 {
    if double_q {
        target[masked_argmax(online, avail).0]
    } else {
        masked_argmax(target, avail).1
    }
}

/// The TD target `r + gamma * (1 - terminated) * q_tot_next`.
pub fn td_target(reward: f32, gamma: f32, terminated: bool, q_tot_next: f32) -> f32 {
    if terminated {
        reward
    } else {
        reward + gamma * q_tot_next
    }
}

/// Epsilon-greedy actions for `rows` agents from their Q rows (written into `actions`).
pub fn epsilon_greedy(
    q: &[f32],
    avail: &[bool],
    n_actions: usize,
    epsilon: f64,
    use_mask: bool,
    rng: &mut ChaCha8Rng,
    actions: &mut [Action],
) {
    let all = vec![true; n_actions];
    for (r, a) in actions.iter_mut().enumerate() {
        let av = if use_mask {
            &avail[r * n_actions..(r + 1) * n_actions]
        } else {
            &all[..]
        };
        *a = if rng.gen::<f64>() < epsilon {
            let ok: Vec<usize> = (0..n_actions).filter(|&i| av[i]).collect();
            if ok.is_empty() {
                0
            } else {
                ok[rng.gen_range(0..ok.len())] as Action
            }
        } else {
            masked_argmax(&q[r * n_actions..(r + 1) * n_actions], av).0 as Action
        };
    }
}
