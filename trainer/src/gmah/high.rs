//! GMAH's high level `pi_h(g | o)` on DoorKey (SPEC §3.2-3.3), read top to bottom: config,
//! the adaptive trigger's pre-training, the SMDP rollout with the frozen low level, the PPO
//! update, the training loop, and the controller used for evaluation.
//!
//! - PPO over the subgoal set (the same networks and hyper-parameters as the PPO baseline, the
//!   paper: "they use the same hyperparameters").
//! - A subgoal stays until [`SubgoalScheduler::after_step`] says otherwise: achieved, `C` steps
//!   passed, or (GMAH-adapt) the adaptive trigger fired; the env episode ending also closes it.
//! - Each closed segment is one SMDP transition `<o_t, g_t, sum of env rewards, o_{t+c}>` with
//!   discount `gamma^c`; a truncated episode bootstraps from the final observation's value.
//! - Every update consumes `n_envs * n_steps` env frames (the same budget unit as PPO/A2C). A
//!   segment still open at the end of a rollout carries over into the next one.
//! - GMAH-adapt pre-trains the trigger's autoencoder on `trigger.pretrain_frames` frames of the
//!   frozen low level under uniformly random subgoals; those frames are reported in
//!   `meta.json` (`extra.trigger_pretrain_frames`), not counted as high-level frames.
//!
//! Run folder: the usual files, plus `low/` (a copy of the low-level run's `meta.json`,
//! `config.json` and `model.safetensors`) and, for GMAH-adapt, `trigger.safetensors`.

use std::collections::HashMap;
use std::path::Path;
use std::time::Instant;

use gmah_env::{Action, ParallelEnv, StepInfo};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::algos::ppo::{build_policy, ppo_update, FlatPolicy, PpoConfig};
use crate::checkpoint::{
    load_into_varmap, load_tensors, save_tensors, varmap_tensors, RunDir, CONFIG_FILE, META_FILE,
    MODEL_FILE,
};
use crate::core::dist::{kl_rows, sample_row};
use crate::core::gae::{gae, GaeInput};
use crate::core::normalize::RunningMeanStd;
use crate::core::optim::{linear_lr, Adam, AdamParams};
use crate::core::rng::{derive, rng_for};
use crate::error::{Result, TrainerError};
use crate::eval::Controller;
use crate::gmah::low::GoalPolicy;
use crate::gmah::scheduler::{adaptive_fires, SchedulerConfig, SubgoalScheduler, SwitchReason};
use crate::gmah::trigger::{Autoencoder, TriggerConfig};
use crate::harness::{
    Extra, Net, Opened, Optim, Parts, Run, RunOpts, RunSpec, RunSummary, TrainState,
};
use crate::logger::EpisodeWindow;
use crate::pool::EnvPool;
use crate::rollout::{forward_host, values_host, Rollout, Timing};

pub const TRIGGER_FILE: &str = "trigger.safetensors";
pub const LOW_DIR: &str = "low";

/// High-level hyper-parameters.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HighConfig {
    /// PPO settings (defaults: the PPO baseline's, CleanRL's).
    pub ppo: PpoConfig,
    /// Switching rule: C = 16 and adaptive on (GMAH-adapt); `adaptive: false` is GMAH-no.
    pub scheduler: SchedulerConfig,
    /// The adaptive trigger (autoencoder and thresholds).
    pub trigger: TriggerConfig,
}

/// A subgoal segment not yet closed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OpenSegment {
    /// The high-level input row at the decision.
    pub row: Vec<f32>,
    pub goal: usize,
    pub log_prob: f32,
    pub value: f32,
    pub reward: f32,
    pub steps: u32,
}

/// Per-env high-level state that survives rollouts (and checkpoints).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HighEnvState {
    pub scheds: Vec<SubgoalScheduler>,
    pub open: Vec<Option<OpenSegment>>,
}

/// Counters of what the scheduler did (for the summary).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct SwitchCounts {
    pub initial: u64,
    pub achieved: u64,
    pub interval: u64,
    pub adaptive: u64,
    pub episode_end: u64,
    /// Stage-1 (cosine) firings, and stage-2 checks that passed.
    pub cosine_fired: u64,
    pub kl_fired: u64,
}

/// The frozen pieces the high level runs on.
pub struct Frozen {
    pub low: GoalPolicy,
    pub trigger: Option<Autoencoder>,
}

fn low_rows(
    low: &GoalPolicy,
    obs: &[f32],
    goals: &[usize],
    d: usize,
    rows: &mut [f32],
    scratch: &mut [f32],
) {
    let w = low.net.input_dim();
    for (e, &g) in goals.iter().enumerate() {
        low.write_row(
            &obs[e * d..(e + 1) * d],
            g,
            &mut rows[e * w..(e + 1) * w],
            scratch,
        );
    }
}

fn low_normalised(low: &GoalPolicy, obs: &[f32], d: usize) -> Vec<f32> {
    let mut out = obs.to_vec();
    if let Some(n) = &low.norm {
        for (src, dst) in obs.chunks_exact(d).zip(out.chunks_exact_mut(d)) {
            n.normalize(src, dst);
        }
    }
    out
}

// Indexes several parallel per-env buffers at once: explicit indices read clearer here.
#[allow(clippy::needless_range_loop)]
/// Collects trigger pre-training data with the frozen low level under uniformly random subgoals
/// (scheduler without adaptation) and trains the autoencoder on it.
pub fn pretrain_trigger<E: ParallelEnv>(
    low: &GoalPolicy,
    make_env: &dyn Fn() -> Result<E>,
    cfg: &HighConfig,
    seed: u64,
) -> Result<(Autoencoder, u64, (f64, f64))> {
    let p = &cfg.ppo;
    let envs = (0..p.n_envs)
        .map(|_| make_env())
        .collect::<Result<Vec<E>>>()?;
    let spec = envs[0].spec();
    let mut pool = EnvPool::new(envs, derive(seed, &[77]))?;
    let mut rng = rng_for(seed, 78);
    let (n, d, ng, na) = (
        p.n_envs,
        spec.observation_dim,
        spec.n_subgoals,
        spec.n_actions,
    );
    let sc = SchedulerConfig {
        adaptive: false,
        ..cfg.scheduler
    };
    let mut scheds = vec![SubgoalScheduler::new(); n];
    let mut goals = vec![0usize; n];
    let w = low.net.input_dim();
    let mut rows = vec![0.0; n * w];
    let mut scratch = vec![0.0; d.max(na)];
    let mut actions: Vec<Action> = vec![0; n];
    let mut data = Vec::new();
    let mut rewards = Vec::new();
    let steps = (cfg.trigger.pretrain_frames / n as u64).max(1);
    for _ in 0..steps {
        for e in 0..n {
            if scheds[e].pending().is_some() {
                let g = rng.gen_range(0..ng);
                scheds[e].assign(g);
                goals[e] = g;
            }
        }
        low_rows(low, &pool.obs, &goals, d, &mut rows, &mut scratch);
        let (logits, _) = forward_host(&low.net, &rows, n)?;
        for e in 0..n {
            actions[e] =
                sample_row(&logits[e * na..(e + 1) * na], &mut scratch[..na], &mut rng).0 as Action;
        }
        pool.step(&actions)?;
        data.extend(low_normalised(low, &pool.next_obs, d));
        for e in 0..n {
            rewards.push(pool.rewards[e]);
            let st = pool.status[e];
            let r = scheds[e].after_step(&sc, pool.infos[e].achieved(), false);
            if r.is_some() || st.done() {
                scheds[e].reset();
            }
        }
    }
    let ae = Autoencoder::new(d, &cfg.trigger, &mut rng_for(seed, 79))?;
    let losses = ae.train(&data, &rewards, &cfg.trigger, &mut rng)?;
    Ok((ae, steps * n as u64, losses))
}

struct Closed {
    env: usize,
    seg: OpenSegment,
    discount: f32,
    terminal: bool,
    cut: bool,
    /// Raw observation to bootstrap from.
    next_obs: Vec<f32>,
}

/// One high-level rollout of `n_steps` env steps per env; returns the SMDP batch.
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
fn collect_high<E: ParallelEnv>(
    pool: &mut EnvPool<E>,
    high: &mut FlatPolicy,
    frozen: &Frozen,
    state: &mut HighEnvState,
    cfg: &HighConfig,
    rng: &mut ChaCha8Rng,
    window: &mut EpisodeWindow,
    counts: &mut SwitchCounts,
    timing: &mut Timing,
) -> Result<Rollout> {
    let p = &cfg.ppo;
    let (n, d) = (pool.len(), pool.obs_dim);
    let low = &frozen.low;
    let na = low.net.spec.n_actions;
    let ng = high.net.spec.n_actions;
    let wl = low.net.input_dim();
    let wh = high.net.input_dim();
    let mut low_in = vec![0.0; n * wl];
    let mut scratch = vec![0.0; d.max(na).max(ng)];
    let mut actions: Vec<Action> = vec![0; n];
    let mut goals = vec![0usize; n];
    let mut closed: Vec<Closed> = Vec::new();
    let mut hrow = vec![0.0; wh];
    for _t in 0..p.n_steps {
        // 1. High-level decisions where needed.
        let need: Vec<usize> = (0..n)
            .filter(|&e| state.scheds[e].pending().is_some())
            .collect();
        // A decision at an episode's first step is the `initial` one.
        counts.initial += need.iter().filter(|&&e| pool.episode_len(e) == 0).count() as u64;
        if !need.is_empty() {
            let mut rows = Vec::with_capacity(need.len() * wh);
            let obs: Vec<f32> = need
                .iter()
                .flat_map(|&e| pool.obs_of(e, 0).to_vec())
                .collect();
            if let Some(nm) = high.norm.as_mut() {
                nm.update(&obs);
            }
            for o in obs.chunks_exact(d) {
                match &high.norm {
                    Some(nm) => nm.normalize(o, &mut hrow),
                    None => hrow.copy_from_slice(o),
                }
                rows.extend_from_slice(&hrow);
            }
            let t0 = Instant::now();
            let (logits, values) = forward_host(&high.net, &rows, need.len())?;
            timing.forward += t0.elapsed().as_secs_f64();
            for (j, &e) in need.iter().enumerate() {
                let (g, lp) = sample_row(&logits[j * ng..(j + 1) * ng], &mut scratch[..ng], rng);
                state.scheds[e].assign(g);
                state.open[e] = Some(OpenSegment {
                    row: rows[j * wh..(j + 1) * wh].to_vec(),
                    goal: g,
                    log_prob: lp,
                    value: values[j],
                    reward: 0.0,
                    steps: 0,
                });
            }
        }
        for e in 0..n {
            goals[e] = state.scheds[e].goal.unwrap_or(0);
        }
        // 2. Low-level actions under the active subgoals.
        let t0 = Instant::now();
        low_rows(low, &pool.obs, &goals, d, &mut low_in, &mut scratch);
        let (logits, _) = forward_host(&low.net, &low_in, n)?;
        timing.forward += t0.elapsed().as_secs_f64();
        for e in 0..n {
            actions[e] =
                sample_row(&logits[e * na..(e + 1) * na], &mut scratch[..na], rng).0 as Action;
        }
        let prev_obs = pool.obs.clone();
        let t0 = Instant::now();
        pool.step(&actions)?;
        timing.env += t0.elapsed().as_secs_f64();
        window.extend(&pool.finished);
        // 3. The adaptive trigger: cosine of consecutive features, then KL of pi_h.
        let mut fired = vec![false; n];
        if let (true, Some(ae)) = (cfg.scheduler.adaptive, &frozen.trigger) {
            let t0 = Instant::now();
            let mut both = low_normalised(low, &prev_obs, d);
            both.extend(low_normalised(low, &pool.next_obs, d));
            let phi = ae.encode_host(&both, 2 * n)?;
            let f = ae.features;
            let cand: Vec<usize> = (0..n)
                .filter(|&e| {
                    crate::gmah::scheduler::cosine(
                        &phi[e * f..(e + 1) * f],
                        &phi[(n + e) * f..(n + e + 1) * f],
                    ) < cfg.trigger.thresholds.eps1
                })
                .collect();
            counts.cosine_fired += cand.len() as u64;
            if !cand.is_empty() {
                let mut rows = Vec::with_capacity(2 * cand.len() * wh);
                for src in [&prev_obs, &pool.next_obs] {
                    for &e in &cand {
                        let o = &src[e * d..(e + 1) * d];
                        match &high.norm {
                            Some(nm) => nm.normalize(o, &mut hrow),
                            None => hrow.copy_from_slice(o),
                        }
                        rows.extend_from_slice(&hrow);
                    }
                }
                let (hl, _) = forward_host(&high.net, &rows, 2 * cand.len())?;
                let m = cand.len();
                for (j, &e) in cand.iter().enumerate() {
                    let pt = &hl[j * ng..(j + 1) * ng];
                    let pn = &hl[(m + j) * ng..(m + j + 1) * ng];
                    let th = &cfg.trigger.thresholds;
                    // Stage 1 already passed for candidates; `adaptive_fires` re-checks it.
                    let (a, b) = (&phi[e * f..(e + 1) * f], &phi[(n + e) * f..(n + e + 1) * f]);
                    fired[e] = adaptive_fires(th, a, b, || kl_rows(pt, pn));
                    counts.kl_fired += fired[e] as u64;
                }
            }
            timing.other += t0.elapsed().as_secs_f64();
        }
        // 4. Scheduling: close segments that end here.
        for e in 0..n {
            let st = pool.status[e];
            if let Some(seg) = state.open[e].as_mut() {
                seg.reward += pool.rewards[e];
                seg.steps += 1;
            }
            let reason =
                state.scheds[e].after_step(&cfg.scheduler, pool.infos[e].achieved(), fired[e]);
            if reason.is_none() && !st.done() {
                continue;
            }
            match reason {
                _ if st.done() => counts.episode_end += 1,
                Some(SwitchReason::Achieved) => counts.achieved += 1,
                Some(SwitchReason::Interval) => counts.interval += 1,
                Some(SwitchReason::Adaptive) => counts.adaptive += 1,
                // `after_step` never returns `Initial`; initial decisions are counted above.
                Some(SwitchReason::Initial) | None => {}
            }
            state.scheds[e].reset();
            if let Some(seg) = state.open[e].take() {
                closed.push(Closed {
                    env: e,
                    discount: p.gamma.powi(seg.steps as i32),
                    seg,
                    terminal: st.terminated,
                    cut: st.done(),
                    next_obs: pool.next_obs[e * d..(e + 1) * d].to_vec(),
                });
            }
        }
    }
    // Bootstrap values of every transition's next observation, then GAE per env stream.
    let m = closed.len();
    let mut ro = Rollout {
        input_dim: wh,
        ..Default::default()
    };
    if m == 0 {
        return Ok(ro);
    }
    let mut rows = Vec::with_capacity(m * wh);
    for c in &closed {
        match &high.norm {
            Some(nm) => nm.normalize(&c.next_obs, &mut hrow),
            None => hrow.copy_from_slice(&c.next_obs),
        }
        rows.extend_from_slice(&hrow);
    }
    let next_v = values_host(&high.net, &rows, m)?;
    let mut by_env: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (k, c) in closed.iter().enumerate() {
        by_env[c.env].push(k);
    }
    for stream in by_env.iter().filter(|s| !s.is_empty()) {
        let pick_f = |f: &dyn Fn(&Closed) -> f32| {
            stream.iter().map(|&k| f(&closed[k])).collect::<Vec<f32>>()
        };
        let rewards = pick_f(&|c| c.seg.reward);
        let values = pick_f(&|c| c.seg.value);
        let discounts = pick_f(&|c| c.discount);
        let nv: Vec<f32> = stream.iter().map(|&k| next_v[k]).collect();
        let terminal: Vec<bool> = stream.iter().map(|&k| closed[k].terminal).collect();
        let cut: Vec<bool> = stream.iter().map(|&k| closed[k].cut).collect();
        let mut adv = vec![0.0; stream.len()];
        let mut ret = vec![0.0; stream.len()];
        gae(
            &GaeInput {
                n_envs: 1,
                rewards: &rewards,
                values: &values,
                next_values: &nv,
                terminal: &terminal,
                cut: &cut,
                discounts: &discounts,
            },
            p.gae_lambda,
            &mut adv,
            &mut ret,
        );
        for (j, &k) in stream.iter().enumerate() {
            let c = &closed[k];
            ro.inputs.extend_from_slice(&c.seg.row);
            ro.actions.push(c.seg.goal as u32);
            ro.log_probs.push(c.seg.log_prob);
            ro.values.push(c.seg.value);
            ro.rewards.push(c.seg.reward);
            ro.advantages.push(adv[j]);
            ro.returns.push(ret[j]);
        }
    }
    Ok(ro)
}

/// Copies the low level's run files into `<high run>/low/`.
fn copy_low(low_run: &Path, dest: &Path) -> Result<()> {
    std::fs::create_dir_all(dest).map_err(|e| TrainerError::io(dest, e))?;
    for f in [META_FILE, CONFIG_FILE, MODEL_FILE] {
        let (s, t) = (low_run.join(f), dest.join(f));
        let bytes = std::fs::read(&s).map_err(|e| TrainerError::io(&s, e))?;
        crate::checkpoint::write_atomic(&t, &bytes)?;
    }
    Ok(())
}

/// The high level's training state (the frozen low level and trigger live beside it).
struct HighState<E: ParallelEnv> {
    high: FlatPolicy,
    opt: Adam,
    rng: ChaCha8Rng,
    pool: EnvPool<E>,
    window: EpisodeWindow,
    envs: HighEnvState,
    counts: SwitchCounts,
    hidden: Vec<usize>,
    adaptive: bool,
    pretrain_frames: u64,
    pretrain_losses: serde_json::Value,
}

impl<E: ParallelEnv> TrainState for HighState<E> {
    fn parts(&mut self) -> Parts<'_> {
        Parts {
            nets: vec![Net::plain(&self.high.varmap)],
            targets: Vec::new(),
            optims: vec![Optim::plain(&mut self.opt)],
            rng: &mut self.rng,
            obs_norm: Some(&mut self.high.norm),
            pool: Some(&mut self.pool),
            window: Some(&mut self.window),
        }
    }

    fn extra(&self) -> serde_json::Value {
        serde_json::json!({
            "obs_dim": self.high.net.spec.obs_dim,
            "n_actions": self.high.net.spec.n_actions,
            "hidden": self.hidden,
            "env_state": self.envs,
            "switches": self.counts,
            "adaptive": self.adaptive,
            "trigger_pretrain_frames": self.pretrain_frames,
            "trigger_pretrain_losses": self.pretrain_losses,
        })
    }

    fn restore_extra(&mut self, extra: &Extra) -> Result<()> {
        self.envs = extra.get("env_state")?;
        self.counts = extra.get("switches")?;
        self.pretrain_frames = extra.get("trigger_pretrain_frames")?;
        self.pretrain_losses = extra.raw("trigger_pretrain_losses");
        Ok(())
    }
}

/// Trains the high level into `out` on top of the low-level run `low_run` (resuming `out`'s
/// checkpoint if present; then the copy in `out/low/` is used).
pub fn train<E: ParallelEnv>(
    cfg: &HighConfig,
    env_name: &str,
    make_env: &dyn Fn() -> Result<E>,
    low_run: &Path,
    out: &Path,
    opts: &RunOpts,
) -> Result<RunSummary> {
    let p = &cfg.ppo;
    p.validate()?;
    let n_updates = p.n_updates();
    let spec = RunSpec::new(
        "gmah-high",
        env_name,
        p.seed,
        n_updates * p.batch() as u64,
        opts.env_config.clone(),
    );
    let mut run = match Run::open(out, cfg, spec, opts)? {
        Opened::Done(meta) => return Ok(RunSummary::of_finished(&meta, p.log_window)),
        Opened::Train(run) => *run,
    };
    let low_dir = run.dir.file(LOW_DIR);
    if !run.is_resume() {
        copy_low(low_run, &low_dir)?;
    }
    let (low, _) = GoalPolicy::load(&RunDir::open(&low_dir)?)?;
    let envs = (0..p.n_envs)
        .map(|_| make_env())
        .collect::<Result<Vec<E>>>()?;
    let spec = envs[0].spec();
    if low.net.spec.obs_dim != spec.observation_dim || low.net.spec.n_goals != spec.n_subgoals {
        return Err(TrainerError::BadRun {
            path: low_dir,
            msg: "the low level was trained for a different observation or subgoal size".into(),
        });
    }
    let pool = EnvPool::new(envs, derive(p.seed, &[1]))?;
    let mut high = build_policy(spec.observation_dim, spec.n_subgoals, &p.hidden, p.seed)?;
    high.norm = p
        .norm_obs
        .then(|| RunningMeanStd::new(spec.observation_dim));
    let opt = Adam::new(
        &high.varmap,
        AdamParams {
            max_grad_norm: Some(p.max_grad_norm),
            ..Default::default()
        },
    )?;
    let mut st = HighState {
        high,
        opt,
        rng: rng_for(p.seed, 2),
        pool,
        window: EpisodeWindow::new(p.log_window),
        envs: HighEnvState {
            scheds: vec![SubgoalScheduler::new(); p.n_envs],
            open: vec![None; p.n_envs],
        },
        counts: SwitchCounts::default(),
        hidden: p.hidden.clone(),
        adaptive: cfg.scheduler.adaptive,
        pretrain_frames: 0,
        pretrain_losses: serde_json::json!([null, null]),
    };
    // The trigger is frozen: pre-trained once into its own file, then loaded from it.
    let trigger_path = run.dir.file(TRIGGER_FILE);
    let trigger = if !cfg.scheduler.adaptive {
        None
    } else if run.is_resume() {
        let ae = Autoencoder::new(spec.observation_dim, &cfg.trigger, &mut rng_for(p.seed, 79))?;
        let (t, _) = load_tensors(&trigger_path)?;
        load_into_varmap(&ae.varmap, &t, &trigger_path, false)?;
        Some(ae)
    } else {
        let (ae, frames, losses) = pretrain_trigger(&low, make_env, cfg, p.seed)?;
        save_tensors(
            &trigger_path,
            &varmap_tensors(&[&ae.varmap]),
            HashMap::new(),
        )?;
        st.pretrain_frames = frames;
        st.pretrain_losses = serde_json::json!([losses.0, losses.1]);
        Some(ae)
    };
    let frozen = Frozen { low, trigger };
    run.restore(&mut st)?;
    while run.update < n_updates && !run.stop_requested() {
        let t_update = Instant::now();
        let lr = linear_lr(p.lr, run.update, n_updates, p.anneal_lr);
        let ro = collect_high(
            &mut st.pool,
            &mut st.high,
            &frozen,
            &mut st.envs,
            cfg,
            &mut st.rng,
            &mut st.window,
            &mut st.counts,
            &mut run.timing,
        )?;
        let t0 = Instant::now();
        let stats = if ro.is_empty() {
            Default::default()
        } else {
            ppo_update(&st.high.net, &mut st.opt, &ro, p, lr, &mut st.rng)?
        };
        run.timing.update += t0.elapsed().as_secs_f64();
        run.end_update(p.batch() as u64, t_update, &st.window, &stats, lr, true)?;
        if run.due(p.checkpoint_every) && run.update < n_updates {
            run.checkpoint(&mut st, false)?;
        }
    }
    let finished = run.update >= n_updates;
    run.finish(&mut st, finished)?;
    Ok(run.summary(&st.window, finished))
}

/// GMAH (high + low level, optional trigger) as an evaluation controller.
pub struct GmahController {
    pub high: FlatPolicy,
    pub frozen: Frozen,
    pub cfg: HighConfig,
    pub rng: ChaCha8Rng,
    pub greedy: bool,
    sched: SubgoalScheduler,
    prev_obs: Vec<f32>,
    /// Subgoal switches by reason over the controller's life.
    pub counts: SwitchCounts,
}

impl GmahController {
    /// Loads a GMAH high-level run folder (with its `low/` copy and trigger).
    pub fn load(run: &RunDir, seed: u64, greedy: bool) -> Result<Self> {
        let meta = run.meta()?;
        let cfg: HighConfig = crate::checkpoint::read_json(&run.file(CONFIG_FILE))?;
        let (high, _) = crate::algos::ppo::load_flat_policy(run)?;
        let (low, _) = GoalPolicy::load(&RunDir::open(&run.file(LOW_DIR))?)?;
        let trigger = if cfg.scheduler.adaptive {
            let ae = Autoencoder::new(low.net.spec.obs_dim, &cfg.trigger, &mut rng_for(0, 0))?;
            let path = run.file(TRIGGER_FILE);
            let (t, _) = load_tensors(&path)?;
            load_into_varmap(&ae.varmap, &t, &path, false)?;
            Some(ae)
        } else {
            None
        };
        let _ = meta;
        Ok(GmahController {
            high,
            frozen: Frozen { low, trigger },
            cfg,
            rng: rng_for(seed, 98),
            greedy,
            sched: SubgoalScheduler::new(),
            prev_obs: Vec::new(),
            counts: SwitchCounts::default(),
        })
    }

    fn high_logits(&self, obs: &[f32]) -> Result<Vec<f32>> {
        let mut row = vec![0.0; obs.len()];
        match &self.high.norm {
            Some(n) => n.normalize(obs, &mut row),
            None => row.copy_from_slice(obs),
        }
        Ok(forward_host(&self.high.net, &row, 1)?.0)
    }

    /// The active subgoal (after [`Controller::act`]).
    pub fn goal(&self) -> Option<usize> {
        self.sched.goal
    }
}

impl<E: ParallelEnv> Controller<E> for GmahController {
    fn reset(&mut self, _env: &E) -> Result<()> {
        self.sched.reset();
        Ok(())
    }

    fn act(&mut self, _env: &E, obs: &[f32]) -> Result<Action> {
        if self.sched.pending().is_some() {
            let logits = self.high_logits(obs)?;
            let g = if self.greedy {
                crate::core::dist::argmax_row(&logits)
            } else {
                let mut s = vec![0.0; logits.len()];
                sample_row(&logits, &mut s, &mut self.rng).0
            };
            self.sched.assign(g);
        }
        let g = self.sched.goal.unwrap_or(0);
        let low = &self.frozen.low;
        let mut row = vec![0.0; low.net.input_dim()];
        let mut scratch = vec![0.0; obs.len()];
        low.write_row(obs, g, &mut row, &mut scratch);
        let logits = forward_host(&low.net, &row, 1)?.0;
        let a = if self.greedy {
            crate::core::dist::argmax_row(&logits)
        } else {
            let mut s = vec![0.0; logits.len()];
            sample_row(&logits, &mut s, &mut self.rng).0
        };
        self.prev_obs = obs.to_vec();
        Ok(a as Action)
    }

    fn observe(&mut self, _env: &E, info: &E::Info, next_obs: &[f32]) -> Result<()> {
        let mut fired = false;
        if let (true, Some(ae)) = (self.cfg.scheduler.adaptive, &self.frozen.trigger) {
            let d = next_obs.len();
            let mut both = low_normalised(&self.frozen.low, &self.prev_obs, d);
            both.extend(low_normalised(&self.frozen.low, next_obs, d));
            let phi = ae.encode_host(&both, 2)?;
            let f = ae.features;
            let (pt, pn) = (
                self.high_logits(&self.prev_obs)?,
                self.high_logits(next_obs)?,
            );
            fired = adaptive_fires(&self.cfg.trigger.thresholds, &phi[..f], &phi[f..], || {
                kl_rows(&pt, &pn)
            });
        }
        let reason = self
            .sched
            .after_step(&self.cfg.scheduler, info.achieved(), fired);
        if let Some(r) = reason {
            match r {
                SwitchReason::Achieved => self.counts.achieved += 1,
                SwitchReason::Interval => self.counts.interval += 1,
                SwitchReason::Adaptive => self.counts.adaptive += 1,
                SwitchReason::Initial => self.counts.initial += 1,
            }
            self.sched.reset();
        }
        Ok(())
    }
}
