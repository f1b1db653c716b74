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

use gmah_env::{Action, ParallelEnv, StepInfo};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::algos::ppo::{
    flat_spec, open_stage, update_loop, FlatPolicy, FlatState, Level, LevelState, PpoConfig,
};
use crate::core::dist::{kl_rows, sample_row};
use crate::core::rng::{derive, rng_for};
use crate::envs::doorkey::eval::Controller;
use crate::error::{Result, TrainerError};
use crate::gmah::doorkey::low::{load_low, GoalPolicy};
use crate::gmah::scheduler::{adaptive_fires, SchedulerConfig, SubgoalScheduler, SwitchReason};
use crate::gmah::trigger::{Autoencoder, TriggerConfig};
use crate::harness::checkpoint::{
    load_into_varmap, load_tensors, save_tensors, varmap_tensors, RunDir, CONFIG_FILE, META_FILE,
    MODEL_FILE,
};
use crate::harness::{Extra, RunOpts, RunSummary};
use crate::pool::EnvPool;
use crate::rollout::forward_host;

mod rollout;
use rollout::*;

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
            Some(g),
            &mut rows[e * w..(e + 1) * w],
            scratch,
        );
    }
}

fn low_normalised(low: &GoalPolicy, obs: &[f32], d: usize) -> Vec<f32> {
    let mut out = obs.to_vec();
    for (src, dst) in obs.chunks_exact(d).zip(out.chunks_exact_mut(d)) {
        low.normalize_into(src, dst);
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
    let mut pool = EnvPool::from_factory(make_env, p.n_envs, derive(seed, &[77]))?;
    let spec = pool.spec();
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

/// Copies the low level's run files into `<high run>/low/`.
fn copy_low(low_run: &Path, dest: &Path) -> Result<()> {
    std::fs::create_dir_all(dest).map_err(|e| TrainerError::io(dest, e))?;
    for f in [META_FILE, CONFIG_FILE, MODEL_FILE] {
        let (s, t) = (low_run.join(f), dest.join(f));
        let bytes = std::fs::read(&s).map_err(|e| TrainerError::io(&s, e))?;
        crate::harness::checkpoint::write_atomic(&t, &bytes)?;
    }
    Ok(())
}

/// What the high level keeps beside its learner (the frozen low level and trigger live
/// beside both).
struct HighOwn {
    envs: HighEnvState,
    counts: SwitchCounts,
    adaptive: bool,
    pretrain_frames: u64,
    pretrain_losses: serde_json::Value,
}

impl<E: ParallelEnv> LevelState<E> for HighOwn {
    /// The flat policy's keys (the high level loads as one) and the level's own.
    fn extra(&self, learner: &FlatState<E>) -> serde_json::Value {
        let mut extra = learner.flat_extra();
        extra["env_state"] = serde_json::json!(self.envs);
        extra["switches"] = serde_json::json!(self.counts);
        extra["adaptive"] = self.adaptive.into();
        extra["trigger_pretrain_frames"] = self.pretrain_frames.into();
        extra["trigger_pretrain_losses"] = self.pretrain_losses.clone();
        extra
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
    let mut run = match open_stage(out, cfg, "gmah-high", env_name, p, p.log_window, opts)? {
        Ok(run) => run,
        Err(done) => return Ok(done),
    };
    let low_dir = run.dir.file(LOW_DIR);
    if !run.is_resume() {
        copy_low(low_run, &low_dir)?;
    }
    let (low, _) = load_low(&RunDir::open(&low_dir)?)?;
    let pool = EnvPool::from_factory(make_env, p.n_envs, derive(p.seed, &[1]))?;
    let spec = pool.spec();
    if low.net.spec.obs_dim != spec.observation_dim || low.net.spec.n_goals != spec.n_subgoals {
        return Err(TrainerError::BadRun {
            path: low_dir,
            msg: "the low level was trained for a different observation or subgoal size".into(),
        });
    }
    let policy = flat_spec(spec.observation_dim, spec.n_subgoals, &p.hidden);
    let learner = FlatState::new(
        pool,
        policy,
        p.norm_obs,
        p.max_grad_norm,
        p.log_window,
        p.seed,
    )?;
    let mut own = HighOwn {
        envs: HighEnvState {
            scheds: vec![SubgoalScheduler::new(); p.n_envs],
            open: vec![None; p.n_envs],
        },
        counts: SwitchCounts::default(),
        adaptive: cfg.scheduler.adaptive,
        pretrain_frames: 0,
        pretrain_losses: serde_json::json!([null, null]),
    };
    // The trigger is frozen: pre-trained once into its own file, then loaded from it.
    let trigger_path = run.dir.file(TRIGGER_FILE);
    let trigger = if !cfg.scheduler.adaptive {
        None
    } else if run.is_resume() {
        Some(load_trigger(
            spec.observation_dim,
            &cfg.trigger,
            p.seed,
            &trigger_path,
        )?)
    } else {
        let (ae, frames, losses) = pretrain_trigger(&low, make_env, cfg, p.seed)?;
        save_tensors(
            &trigger_path,
            &varmap_tensors(&[&ae.varmap]),
            HashMap::new(),
        )?;
        own.pretrain_frames = frames;
        own.pretrain_losses = serde_json::json!([losses.0, losses.1]);
        Some(ae)
    };
    let frozen = Frozen { low, trigger };
    let mut st = Level { learner, own };
    update_loop(&mut run, &mut st, p, |st, timing| {
        let (l, own) = (&mut st.learner, &mut st.own);
        let ro = collect_high(
            &mut l.pool,
            &mut l.policy,
            &frozen,
            &mut own.envs,
            cfg,
            &mut l.rng,
            &mut l.window,
            &mut own.counts,
            timing,
        )?;
        Ok((ro, p.batch() as u64))
    })
}

/// The trigger's autoencoder over `obs_dim` observations (initialised from `seed`, then
/// overwritten) loaded from `path`.
fn load_trigger(
    obs_dim: usize,
    cfg: &TriggerConfig,
    seed: u64,
    path: &Path,
) -> Result<Autoencoder> {
    let ae = Autoencoder::new(obs_dim, cfg, &mut rng_for(seed, 79))?;
    let (t, _) = load_tensors(path)?;
    load_into_varmap(&ae.varmap, &t, path, false)?;
    Ok(ae)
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
        let cfg: HighConfig = crate::harness::checkpoint::read_json(&run.file(CONFIG_FILE))?;
        let (high, _) = crate::algos::ppo::load_flat_policy(run)?;
        let (low, _) = load_low(&RunDir::open(&run.file(LOW_DIR))?)?;
        let trigger = if cfg.scheduler.adaptive {
            let path = run.file(TRIGGER_FILE);
            Some(load_trigger(low.net.spec.obs_dim, &cfg.trigger, 0, &path)?)
        } else {
            None
        };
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
        self.high.normalize_into(obs, &mut row);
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
        low.write_row(obs, Some(g), &mut row, &mut scratch);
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
