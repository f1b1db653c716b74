//! QMIX (Rashid et al. 2018, "QMIX: Monotonic Value Function Factorisation for Deep
//! Multi-Agent Reinforcement Learning"), laid out as EPyMARL's `qmix`:
//!
//! - agent network (shared, `agent.*`): `[obs_i / 9 | last action one-hot | agent one-hot]` ->
//!   Linear 64 -> ReLU -> GRU cell 64 -> Linear -> Q_i(tau_i, .) over the 6 actions;
//! - mixer (`mixer.*`): `Q_tot = elu(q . |W1(s)| + b1(s)) . |W2(s)| + V(s)` with hypernetworks on
//!   the global state (`W1`: s -> 64 -> N * 32, `W2`: s -> 64 -> 32, `b1`: s -> 32, `V`: s -> 32
//!   -> 1), so `dQ_tot / dQ_i >= 0`;
//! - epsilon-greedy over the available actions, epsilon linearly annealed;
//! - an episode replay buffer (observations stored as the env's small integers, i8), saved with
//!   every checkpoint as `replay.bin` (~37 KB per T = 128 episode; see [`crate::algos::marl`]);
//! - the double-Q target `y = r + gamma (1 - terminated) Q_tot'(s', argmax_u Q_i(tau', u))`
//!   (online argmax, target evaluation), target networks hard-copied every
//!   `target_update_episodes` episodes.
//!
//! Truncation at T bootstraps: every stored episode keeps its final observation and state.
//!
//! Defaults (`train_steps` 8, epsilon anneal 200k, target copy every 50 episodes) differ from
//! EPyMARL's: with EPyMARL's settings the team learns only "turn in place, never collide"; the
//! measurements are in `trainer/results/marl_tuning.md`.
//!
//! Speed (issue 14): the gradient steps run on the host ([`host`]: the agent unrolled with the
//! non-recurrent layers as one gemm over all time steps, its backpropagation through time, the
//! mixer's backward and the TD loss gradient in closed form, Adam on the parameter buffers),
//! and so do the collection's forwards (`host::HostAgent`); the candle path is kept as the
//! reference the tests compare with (`train_step_autograd`). A default gradient step (32
//! episodes x 129 steps x 3 agents, online and target networks) is ~3.6 GFLOP of
//! multiply-adds, 8 of them per 1024 env steps, so 5,000 env steps/s would need ~140 GFLOP/s,
//! above one core's AVX2 peak here; measured ~1.6k steps/s (was ~0.68k), and ~11k at EPyMARL's
//! `train_steps` 1. The step packs its rows (only the episodes still running at each t are
//! computed, the same gradients), so it costs `sum_b (len_b + 1)` time steps, not
//! `bsz * (l_max + 1)`: late in training, when most episodes are short but a batch nearly
//! always holds one that ran to the limit, 1.7-2.6x less (`gmah-train bench-qmix`). Figures and
//! commands: `trainer/README.md`, "QMIX and COMA speed".

pub mod bench;
mod host;
mod replay;

use std::path::Path;

#[cfg(test)]
use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use gmah_env::trash_grid::TrashGridConfig;
use gmah_env::Action;
use rand::Rng;
use serde::{Deserialize, Serialize};

#[cfg(test)]
use crate::algos::marl::write_state_row;
use crate::algos::marl::{
    episode_counters, Dims, Encoding, MarlRun, MarlSummary, ObsEncoder, Opened, Parts, TeamEnvs,
    UpdateStats, REPLAY_FILE,
};
use crate::core::optim::{hard_update, named_vars, Adam};
use crate::core::rng::rng_for;
use crate::error::{Result, TrainerError};
use crate::harness::RunOpts;
use replay::{to_i8, Replay, StoredEpisode};

mod nets;
pub use nets::*;

/// QMIX hyper-parameters. Defaults: EPyMARL's `default.yaml` + `qmix.yaml` unless noted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QmixConfig {
    pub env: TrashGridConfig,
    /// Joint env steps (issue budget 1,000,000).
    pub total_steps: u64,
    pub seed: u64,
    /// Episodes collected in parallel per iteration (EPyMARL parallel runner; ours 8).
    pub n_envs: usize,
    /// Gradient steps per iteration of `n_envs` episodes (8: EPyMARL's episode runner, one step
    /// per episode; 1 would be its parallel runner, one step per batch, which gave only 977
    /// gradient steps in 1M env steps and never delivered; see the module docs). ~8x slower.
    pub train_steps: usize,
    /// Agent network width (EPyMARL `hidden_dim` 64).
    pub hidden: usize,
    /// Mixer embedding (EPyMARL `mixing_embed_dim` 32).
    pub mixing_embed: usize,
    /// Hypernetwork hidden width (EPyMARL `hypernet_embed` 64, `hypernet_layers` 2).
    pub hypernet_embed: usize,
    /// Adam learning rate (EPyMARL: 5e-4).
    pub lr: f64,
    /// Discount (0.99).
    pub gamma: f32,
    /// Episodes per gradient step (EPyMARL `batch_size` 32).
    pub batch_size: usize,
    /// Replay capacity in episodes (EPyMARL 5000; ours 1000 to bound memory at T = 128).
    pub buffer_episodes: usize,
    /// Epsilon schedule (EPyMARL: 1.0 -> 0.05 over 50,000 steps; ours over 200,000, tuned).
    pub epsilon_start: f64,
    pub epsilon_finish: f64,
    pub epsilon_anneal_steps: u64,
    /// Target hard update interval in episodes (EPyMARL `target_update_interval` 200; ours 50,
    /// tuned: ~6.4k env steps per copy here vs ~12k on SMAC with EPyMARL's 200).
    pub target_update_episodes: u64,
    /// Double Q-learning target (EPyMARL `double_q` true).
    pub double_q: bool,
    /// Gradient-norm clip (EPyMARL `grad_norm_clip` 10).
    pub max_grad_norm: f64,
    /// Restrict greedy and random choices to available actions (EPyMARL does).
    pub use_action_mask: bool,
    /// Checkpoint every this many iterations (and at the end).
    pub save_every: u64,
    /// How the agent sees its observation (ours: `raw`; `features`: GMAH's low-level features,
    /// issue 14's second encoding; see [`crate::algos::marl::Encoding`]).
    pub encoding: Encoding,
}

impl Default for QmixConfig {
    fn default() -> Self {
        QmixConfig {
            env: TrashGridConfig::default(),
            total_steps: 1_000_000,
            seed: 1,
            n_envs: 8,
            train_steps: 8,
            hidden: 64,
            mixing_embed: 32,
            hypernet_embed: 64,
            lr: 5e-4,
            gamma: 0.99,
            batch_size: 32,
            buffer_episodes: 1000,
            epsilon_start: 1.0,
            epsilon_finish: 0.05,
            epsilon_anneal_steps: 200_000,
            target_update_episodes: 50,
            double_q: true,
            max_grad_norm: 10.0,
            use_action_mask: true,
            save_every: 50,
            encoding: Encoding::Raw,
        }
    }
}

impl QmixConfig {
    pub fn validate(&self) -> Result<()> {
        if self.n_envs == 0 || self.batch_size == 0 || self.buffer_episodes == 0 || self.hidden == 0
        {
            return Err(TrainerError::Config(
                "n_envs, batch_size, buffer_episodes and hidden must be positive".into(),
            ));
        }
        Ok(())
    }

    /// Epsilon after `steps` env steps (linear, then constant).
    pub fn epsilon(&self, steps: u64) -> f64 {
        let f = (steps as f64 / self.epsilon_anneal_steps.max(1) as f64).min(1.0);
        self.epsilon_start + f * (self.epsilon_finish - self.epsilon_start)
    }
}

/// The online agent and mixer (variables in `vm`), the target networks' variables (`tvm`, a
/// copy of the online ones) and the optimiser, as a fresh run starts.
pub(super) struct Networks {
    pub(super) vm: VarMap,
    pub(super) tvm: VarMap,
    pub(super) agent: RnnAgent,
    pub(super) mixer: Mixer,
    pub(super) opt: Adam,
}

impl Networks {
    pub(super) fn new(
        cfg: &QmixConfig,
        d: Dims,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Result<Self> {
        let (vm, tvm) = (VarMap::new(), VarMap::new());
        let enc = ObsEncoder::new(cfg.encoding, &cfg.env, d);
        let agent = RnnAgent::new(d, enc.clone(), cfg.hidden, &vm, rng)?;
        let mixer = Mixer::new(d, cfg.mixing_embed, cfg.hypernet_embed, &vm, rng)?;
        // The target networks' variables live in `tvm` (the host step reads them from there);
        // the modules themselves are only built to declare them, drawing their init from `rng`
        // as before so that runs stay the same.
        let _t_agent = RnnAgent::new(d, enc, cfg.hidden, &tvm, rng)?;
        let _t_mixer = Mixer::new(d, cfg.mixing_embed, cfg.hypernet_embed, &tvm, rng)?;
        hard_update(&named_vars(&tvm), &named_vars(&vm))?;
        let opt = Adam::clipped(&vm, cfg.max_grad_norm)?;
        Ok(Networks {
            vm,
            tvm,
            agent,
            mixer,
            opt,
        })
    }
}

/// Trains QMIX into `out` (resuming it if it holds a checkpoint; see [`crate::algos::marl`]).
pub fn train(cfg: &QmixConfig, out: &Path, opts: &RunOpts) -> Result<MarlSummary> {
    cfg.validate()?;
    let mut run = match MarlRun::open(out, cfg, "qmix", cfg.seed, &cfg.env, cfg.total_steps, opts)?
    {
        Opened::Done(summary) => return Ok(summary),
        Opened::Train(run) => *run,
    };
    let mut rng = rng_for(cfg.seed, 0);
    let mut envs = TeamEnvs::new(&cfg.env, cfg.n_envs, cfg.seed, false)?;
    let d = envs.dims;
    let (n_envs, n, na) = (cfg.n_envs, d.n_agents, d.n_actions);
    let Networks {
        vm,
        tvm,
        agent,
        mixer,
        mut opt,
    } = Networks::new(cfg, d, &mut rng)?;
    let (vars, tvars) = (named_vars(&vm), named_vars(&tvm));
    let mut replay = Replay {
        eps: Vec::new(),
        cap: cfg.buffer_episodes,
        next: 0,
    };
    let aw = agent.in_dim();
    let t_max = cfg.env.max_steps as usize;
    let mut episodes_done = 0u64;
    let mut last_target_update = 0u64;
    if let Some((r, extra)) = run.restore(&[&vm], &[&tvm], &mut [&mut opt], &mut envs)? {
        rng = r;
        (episodes_done, last_target_update) = episode_counters(&run, &extra)?;
        let bytes = run.read_blob(REPLAY_FILE)?;
        replay = Replay::decode(&bytes, cfg.buffer_episodes, d, &run.dir.file(REPLAY_FILE))?;
    }
    // What a checkpoint holds (a macro: the borrows must end before the next batch). The
    // epsilon schedule is a function of `run.global_step`, restored with the counters.
    macro_rules! parts {
        () => {
            Parts {
                nets: vec![&vm],
                targets: vec![&tvm],
                optims: vec![&mut opt],
                rng: &mut rng,
                envs: &mut envs,
                extra: serde_json::json!({
                    "episodes_done": episodes_done,
                    "last_target_update": last_target_update,
                }),
                blob: Some((REPLAY_FILE, replay.encode())),
            }
        };
    }
    let mut actions = vec![0 as Action; n_envs * n];
    let mut x = vec![0.0f32; n_envs * n * aw];

    while run.global_step < cfg.total_steps && !run.stop_requested() {
        // ---- collect one episode per env ----
        let mut bufs: Vec<StoredEpisode> = (0..n_envs)
            .map(|_| StoredEpisode {
                len: 0,
                obs: Vec::new(),
                state: Vec::new(),
                avail: Vec::new(),
                actions: Vec::new(),
                reward: Vec::new(),
                terminated: false,
            })
            .collect();
        // The collection's forwards run on a host snapshot of the agent (see `host`).
        let mut actor = host::HostAgent::new(&agent, &opt, d, n_envs * n)?;
        let mut last: Vec<Option<Action>> = vec![None; n_envs * n];
        let epsilon = cfg.epsilon(run.global_step);
        for _ in 0..t_max {
            if envs.all_done() {
                break;
            }
            for r in 0..n_envs * n {
                write_agent_row(
                    &mut x[r * aw..(r + 1) * aw],
                    d,
                    &agent.enc,
                    &envs.obs[r * d.obs_dim..(r + 1) * d.obs_dim],
                    last[r],
                    r % n,
                );
            }
            let q = actor.step(&x);
            epsilon_greedy(
                q,
                &envs.avail,
                na,
                epsilon,
                cfg.use_action_mask,
                &mut rng,
                &mut actions,
            );
            let live: Vec<bool> = (0..n_envs).map(|e| envs.running(e)).collect();
            for e in (0..n_envs).filter(|&e| live[e]) {
                let b = &mut bufs[e];
                b.obs
                    .extend(to_i8(&envs.obs[e * n * d.obs_dim..(e + 1) * n * d.obs_dim]));
                b.state
                    .extend(to_i8(&envs.state[e * d.state_dim..(e + 1) * d.state_dim]));
                b.avail
                    .extend_from_slice(&envs.avail[e * n * na..(e + 1) * n * na]);
                b.actions.extend_from_slice(&actions[e * n..(e + 1) * n]);
            }
            envs.step(&actions)?;
            for e in (0..n_envs).filter(|&e| live[e]) {
                run.global_step += 1;
                let b = &mut bufs[e];
                b.len += 1;
                b.reward.push(envs.rewards[e * n..(e + 1) * n].iter().sum());
                if !envs.running(e) {
                    b.terminated = envs.status[e].terminated;
                    b.obs.extend(to_i8(
                        &envs.final_obs[e * n * d.obs_dim..(e + 1) * n * d.obs_dim],
                    ));
                    b.state.extend(to_i8(
                        &envs.final_state[e * d.state_dim..(e + 1) * d.state_dim],
                    ));
                    b.avail
                        .extend_from_slice(&envs.final_avail[e * n * na..(e + 1) * n * na]);
                }
            }
            for r in 0..n_envs * n {
                last[r] = Some(actions[r]);
            }
            run.window.extend(&envs.finished);
        }
        for b in bufs {
            if b.len > 0 {
                replay.push(b);
            }
        }
        episodes_done += n_envs as u64;
        envs.reset_all();

        // ---- train ----
        let mut stats = UpdateStats {
            learning_rate: cfg.lr,
            epsilon,
            value_loss: f64::NAN,
            ..Default::default()
        };
        if replay.eps.len() >= cfg.batch_size {
            let mut loss_sum = 0.0;
            // The iteration's gradient steps run on host copies of the parameters, written
            // back once (the next collection reads them from the variables).
            let mut learner = host::HostQmix::new(&agent, &mixer, &opt, &tvm, d)?;
            for _ in 0..cfg.train_steps {
                let idx: Vec<usize> = (0..cfg.batch_size)
                    .map(|_| rng.gen_range(0..replay.eps.len()))
                    .collect();
                let eps: Vec<&StoredEpisode> = idx.iter().map(|&i| &replay.eps[i]).collect();
                loss_sum += learner.step(cfg, &eps, &mut opt);
            }
            learner.write_back(&opt)?;
            stats.value_loss = loss_sum / cfg.train_steps.max(1) as f64;
        }
        if episodes_done - last_target_update >= cfg.target_update_episodes {
            hard_update(&tvars, &vars)?;
            last_target_update = episodes_done;
        }
        if run.end_update(&stats, cfg.save_every)? {
            run.checkpoint(parts!(), false)?;
        }
    }
    run.finish(parts!())
}

/// One gradient step on the episodes `idx` of the buffer through candle's autograd; returns
/// the TD loss. The reference the host step ([`host::HostQmix`]) is tested against.
#[cfg(test)]
#[allow(clippy::too_many_arguments)]
fn train_step_autograd(
    cfg: &QmixConfig,
    d: Dims,
    agent: &RnnAgent,
    mixer: &Mixer,
    t_agent: &RnnAgent,
    t_mixer: &Mixer,
    replay: &Replay,
    idx: &[usize],
    opt: &mut Adam,
) -> Result<f64> {
    let dev = Device::Cpu;
    let (n, na, aw) = (d.n_agents, d.n_actions, agent.in_dim());
    let bsz = idx.len();
    let eps: Vec<&StoredEpisode> = idx.iter().map(|&i| &replay.eps[i]).collect();
    let l_max = eps.iter().map(|e| e.len).max().unwrap_or(0);
    let rows = bsz * n;
    // Unroll both agent networks over t = 0..=l_max; rows are [episode][agent].
    let mut h = agent.zero_hidden(rows)?;
    let mut th = t_agent.zero_hidden(rows)?;
    let mut q_online = Vec::with_capacity(l_max + 1);
    let mut q_target_host = Vec::with_capacity(l_max + 1);
    let mut q_online_host = Vec::with_capacity(l_max + 1);
    let mut x = vec![0.0f32; rows * aw];
    let mut obs_f = vec![0.0f32; d.obs_dim];
    for t in 0..=l_max {
        for (b, e) in eps.iter().enumerate() {
            for a in 0..n {
                let r = b * n + a;
                let row = &mut x[r * aw..(r + 1) * aw];
                if t <= e.len {
                    let o = (t * n + a) * d.obs_dim;
                    for (f, &v) in obs_f.iter_mut().zip(&e.obs[o..o + d.obs_dim]) {
                        *f = v as f32;
                    }
                    let last = (t > 0).then(|| e.actions[(t - 1) * n + a]);
                    write_agent_row(row, d, &agent.enc, &obs_f, last, a);
                } else {
                    row.iter_mut().for_each(|v| *v = 0.0);
                }
            }
        }
        let xt = Tensor::from_slice(&x, (rows, aw), &dev)?;
        let (q, h2) = agent.step(&xt, &h)?;
        h = h2;
        let (tq, th2) = t_agent.step(&xt, &th)?;
        th = th2.detach();
        q_online_host.push(q.detach().flatten_all()?.to_vec1::<f32>()?);
        q_target_host.push(tq.flatten_all()?.to_vec1::<f32>()?);
        q_online.push(q);
    }
    // Chosen Q_i(tau_t, u_t) for t < l_max: [l_max, rows, na] gathered -> [l_max * bsz, n].
    let q_all = Tensor::stack(&q_online[..l_max], 0)?.reshape((l_max * rows, na))?;
    let mut taken = vec![0u32; l_max * rows];
    let mut next_q = vec![0.0f32; l_max * rows];
    let mut s_now = vec![0.0f32; l_max * bsz * d.state_dim];
    let mut s_next = vec![0.0f32; l_max * bsz * d.state_dim];
    let mut rew = vec![0.0f32; l_max * bsz];
    let mut term = vec![true; l_max * bsz];
    let mut valid = vec![0.0f32; l_max * bsz];
    let all = vec![true; na];
    let mut st_f = vec![0.0f32; d.state_dim];
    for t in 0..l_max {
        for (b, e) in eps.iter().enumerate() {
            if t >= e.len {
                continue;
            }
            let k = t * bsz + b;
            valid[k] = 1.0;
            rew[k] = e.reward[t];
            term[k] = e.terminated && t + 1 == e.len;
            for (tt, dst) in [(t, &mut s_now), (t + 1, &mut s_next)] {
                let s = &e.state[tt * d.state_dim..(tt + 1) * d.state_dim];
                for (f, &v) in st_f.iter_mut().zip(s) {
                    *f = v as f32;
                }
                write_state_row(&mut dst[k * d.state_dim..(k + 1) * d.state_dim], &st_f);
            }
            for a in 0..n {
                let r = b * n + a;
                taken[t * rows + r] = e.actions[t * n + a] as u32;
                let m = ((t + 1) * n + a) * na;
                let av = if cfg.use_action_mask {
                    &e.avail[m..m + na]
                } else {
                    &all[..]
                };
                next_q[t * rows + r] = next_agent_values(
                    &q_online_host[t + 1][r * na..(r + 1) * na],
                    &q_target_host[t + 1][r * na..(r + 1) * na],
                    av,
                    cfg.double_q,
                );
            }
        }
    }
    let taken = Tensor::from_vec(taken, (l_max * rows, 1), &dev)?;
    let chosen = q_all.gather(&taken, 1)?.reshape((l_max * bsz, n))?;
    let q_tot = mixer.forward(
        &chosen,
        &Tensor::from_vec(s_now, (l_max * bsz, d.state_dim), &dev)?,
    )?;
    let next = Tensor::from_vec(next_q, (l_max * bsz, n), &dev)?;
    let q_tot_next = t_mixer
        .forward(
            &next,
            &Tensor::from_vec(s_next, (l_max * bsz, d.state_dim), &dev)?,
        )?
        .to_vec1::<f32>()?;
    let y: Vec<f32> = (0..l_max * bsz)
        .map(|k| td_target(rew[k], cfg.gamma, term[k], q_tot_next[k]))
        .collect();
    let y = Tensor::from_vec(y, l_max * bsz, &dev)?;
    let mask = Tensor::from_vec(valid.clone(), l_max * bsz, &dev)?;
    let n_valid = valid.iter().sum::<f32>().max(1.0);
    let loss = (((q_tot - y)?.sqr()? * mask)?.sum_all()? / n_valid as f64)?;
    opt.step(&loss.backward()?, cfg.lr)?;
    Ok(loss.to_scalar::<f32>()? as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The raw encoding for test sizes (its width is `d.obs_dim` whatever the env config).
    fn raw(d: Dims) -> ObsEncoder {
        ObsEncoder::new(Encoding::Raw, &TrashGridConfig::default(), d)
    }
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn dims() -> Dims {
        Dims {
            n_agents: 3,
            obs_dim: 58,
            state_dim: 106,
            n_actions: 6,
        }
    }

    /// A replay of `k` random episodes of lengths 2..=12 (some terminated), the env's value
    /// ranges.
    fn random_replay(d: Dims, k: usize, rng: &mut ChaCha8Rng) -> Replay {
        let mut r = Replay {
            eps: Vec::new(),
            cap: k,
            next: 0,
        };
        for _ in 0..k {
            let len = rng.gen_range(2..=12);
            r.push(bench::random_episode(d, len, rng));
        }
        r
    }

    /// The host step against candle's autograd: the same start (online and target nets
    /// initialised independently), the same batches; after 4 Adam steps every parameter agrees
    /// to float rounding, and so do the losses.
    #[test]
    fn host_update_matches_autograd() {
        let d = dims();
        for double_q in [true, false] {
            let cfg = QmixConfig {
                double_q,
                batch_size: 5,
                lr: 1e-3,
                ..QmixConfig::default()
            };
            let mut data_rng = ChaCha8Rng::seed_from_u64(11);
            let replay = random_replay(d, 8, &mut data_rng);
            let batches: Vec<Vec<usize>> = (0..4)
                .map(|_| {
                    (0..cfg.batch_size)
                        .map(|_| data_rng.gen_range(0..8))
                        .collect()
                })
                .collect();
            let build = || {
                let mut rng = ChaCha8Rng::seed_from_u64(3);
                let (vm, tvm) = (VarMap::new(), VarMap::new());
                let agent = RnnAgent::new(d, raw(d), cfg.hidden, &vm, &mut rng).unwrap();
                let mixer = Mixer::new(d, 32, 64, &vm, &mut rng).unwrap();
                let t_agent = RnnAgent::new(d, raw(d), cfg.hidden, &tvm, &mut rng).unwrap();
                let t_mixer = Mixer::new(d, 32, 64, &tvm, &mut rng).unwrap();
                let opt = Adam::clipped(&vm, cfg.max_grad_norm).unwrap();
                (vm, tvm, agent, mixer, t_agent, t_mixer, opt)
            };
            let (vm_a, _tvm_a, agent_a, mixer_a, ta_a, tm_a, mut opt_a) = build();
            let (vm_b, tvm_b, agent_b, mixer_b, _ta_b, _tm_b, mut opt_b) = build();
            let mut learner = host::HostQmix::new(&agent_b, &mixer_b, &opt_b, &tvm_b, d).unwrap();
            for idx in &batches {
                let la = train_step_autograd(
                    &cfg, d, &agent_a, &mixer_a, &ta_a, &tm_a, &replay, idx, &mut opt_a,
                )
                .unwrap();
                let eps: Vec<&StoredEpisode> = idx.iter().map(|&i| &replay.eps[i]).collect();
                let lb = learner.step(&cfg, &eps, &mut opt_b);
                assert!(
                    (la - lb).abs() <= 1e-5 * (1.0 + la.abs()),
                    "double_q {double_q}: loss {la} vs {lb}"
                );
            }
            learner.write_back(&opt_b).unwrap();
            let (va, vb) = (named_vars(&vm_a), named_vars(&vm_b));
            let mut worst = 0.0f32;
            let host = |v: &candle_core::Var| {
                v.as_tensor()
                    .flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap()
            };
            for ((name, a), (_, b)) in va.iter().zip(&vb) {
                let (a, b) = (host(a), host(b));
                for (x, y) in a.iter().zip(&b) {
                    worst = worst.max((x - y).abs());
                    assert!(
                        (x - y).abs() <= 5e-6,
                        "double_q {double_q}: {name}: {x} vs {y}"
                    );
                }
            }
            // The steps moved the parameters by far more than the tolerance.
            let start = build().0;
            let moved = named_vars(&start)
                .iter()
                .zip(&va)
                .map(|((_, s), (_, a))| {
                    let (s, a) = (host(s), host(a));
                    s.iter()
                        .zip(&a)
                        .map(|(x, y)| (x - y).abs())
                        .fold(0.0f32, f32::max)
                })
                .fold(0.0f32, f32::max);
            assert!(
                moved > 1e-3,
                "double_q {double_q}: parameters moved only {moved}"
            );
            eprintln!("double_q {double_q}: worst difference {worst}, largest move {moved}");
        }
    }

    /// The collection's host agent against candle's `RnnAgent::step` over a few steps.
    #[test]
    fn host_agent_steps_match_candle() {
        let d = dims();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let vm = VarMap::new();
        let agent = RnnAgent::new(d, raw(d), 64, &vm, &mut rng).unwrap();
        let _mixer = Mixer::new(d, 32, 64, &vm, &mut rng).unwrap();
        let opt = Adam::clipped(&vm, 10.0).unwrap();
        let rows = 5;
        let mut host = host::HostAgent::new(&agent, &opt, d, rows).unwrap();
        let mut h = agent.zero_hidden(rows).unwrap();
        let aw = agent.in_dim();
        for _ in 0..6 {
            let x: Vec<f32> = (0..rows * aw).map(|_| rng.gen_range(-1.0..2.0)).collect();
            let (q, h2) = agent
                .step(
                    &Tensor::from_slice(&x, (rows, aw), &Device::Cpu).unwrap(),
                    &h,
                )
                .unwrap();
            h = h2;
            let want = q.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let got = host.step(&x);
            assert_eq!(got.len(), want.len());
            for (a, b) in got.iter().zip(&want) {
                assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "{a} vs {b}");
            }
        }
    }

    #[test]
    fn mixer_is_monotonic_in_every_agent_q() {
        let vm = VarMap::new();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mixer = Mixer::new(dims(), 32, 64, &vm, &mut rng).unwrap();
        let b = 256;
        let q: Vec<f32> = (0..b * 3).map(|_| rng.gen_range(-5.0..5.0)).collect();
        let s: Vec<f32> = (0..b * 106).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let q = candle_core::Var::from_vec(q, (b, 3), &Device::Cpu).unwrap();
        let s = Tensor::from_vec(s, (b, 106), &Device::Cpu).unwrap();
        let out = mixer.forward(q.as_tensor(), &s).unwrap();
        let g = out.sum_all().unwrap().backward().unwrap();
        let g = g
            .get(q.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        assert!(g.iter().all(|&x| x >= 0.0), "negative dQ_tot/dQ_i");
        assert!(
            g.iter().filter(|&&x| x > 0.0).count() > g.len() / 2,
            "mixer ignores q"
        );
    }

    // Hand example (3 actions, action 2 unavailable). Online Q' = [1, 3, 9], target Q' = [5, 2,
    // 7]: the online greedy available action is 1, so double Q takes target[1] = 2; plain max
    // over the available target values takes 5. TD target: 0.5 + 0.9 * 4 = 4.1; terminated -> 0.5.
    #[test]
    fn double_q_target_hand_example() {
        let (online, target, avail) = ([1.0, 3.0, 9.0], [5.0, 2.0, 7.0], [true, true, false]);
        assert_eq!(next_agent_values(&online, &target, &avail, true), 2.0);
        assert_eq!(next_agent_values(&online, &target, &avail, false), 5.0);
        assert!((td_target(0.5, 0.9, false, 4.0) - 4.1).abs() < 1e-6);
        assert_eq!(td_target(0.5, 0.9, true, 4.0), 0.5);
    }

    #[test]
    fn replay_buffer_round_trips_through_bytes() {
        let d = Dims {
            n_agents: 2,
            obs_dim: 3,
            state_dim: 2,
            n_actions: 5,
        };
        let ep = |len: usize, k: i8| StoredEpisode {
            len,
            obs: (0..(len + 1) * 6).map(|i| i as i8 - k).collect(),
            state: vec![k; (len + 1) * 2],
            avail: (0..(len + 1) * 10).map(|i| i % 3 != 0).collect(),
            actions: (0..len * 2).map(|i| (i % 5) as Action).collect(),
            reward: (0..len).map(|i| i as f32 * -0.37).collect(),
            terminated: k > 0,
        };
        let mut r = Replay {
            eps: Vec::new(),
            cap: 2,
            next: 0,
        };
        for (len, k) in [(3, -9), (1, 4), (2, 7)] {
            r.push(ep(len, k));
        }
        let bytes = r.encode();
        let p = Path::new("replay.bin");
        let back = Replay::decode(&bytes, 2, d, p).unwrap();
        assert_eq!((back.cap, back.next, back.eps.len()), (2, 1, 2));
        for (a, b) in r.eps.iter().zip(&back.eps) {
            assert_eq!((a.len, &a.obs, &a.state), (b.len, &b.obs, &b.state));
            assert_eq!(
                (&a.avail, &a.actions, &a.reward),
                (&b.avail, &b.actions, &b.reward)
            );
            assert_eq!(a.terminated, b.terminated);
        }
        let e = Replay::decode(&bytes[..bytes.len() - 1], 2, d, p)
            .err()
            .unwrap();
        assert!(e.to_string().contains("replay.bin") && e.to_string().contains("truncated"));
        assert!(
            Replay::decode(&bytes, 3, d, p).is_err(),
            "capacity mismatch accepted"
        );
    }

    #[test]
    fn epsilon_anneals_linearly() {
        let c = QmixConfig::default();
        assert_eq!(c.epsilon_anneal_steps, 200_000);
        assert_eq!(c.epsilon(0), 1.0);
        assert!((c.epsilon(100_000) - 0.525).abs() < 1e-9);
        assert!((c.epsilon(10_000_000) - 0.05).abs() < 1e-12);
    }

    #[test]
    fn agent_row_layout() {
        let d = Dims {
            n_agents: 2,
            obs_dim: 1,
            state_dim: 1,
            n_actions: 3,
        };
        let mut row = vec![7.0; agent_in(d, &raw(d))];
        write_agent_row(&mut row, d, &raw(d), &[9.0], Some(2), 1);
        assert_eq!(row, vec![1.0, 0.0, 0.0, 1.0, 0.0, 1.0]);
    }
}
