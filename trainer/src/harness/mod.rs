//! The run harness every trainer shares (EPyMARL's `run_sequential`, in Rust): open the run
//! folder (fresh, resume, finished, or a config mismatch named by its field), restore, log,
//! checkpoint, finish. An algorithm adds only its state (a [`TrainState`]) and its update loop.
//!
//! ```text
//! let mut run = match Run::open(out, &cfg, spec, opts)? {
//!     Opened::Done(meta) => return Ok(summary_of(&meta)),   // nothing retrained
//!     Opened::Train(run) => *run,
//! };
//! let mut state = MyState::new(..);
//! run.restore(&mut state)?;                // no-op on a fresh folder
//! while !run.stop_requested() && run.update < n_updates {
//!     ... collect, update; run.update += 1; run.global_step += frames;
//!     run.log(&row, min_return)?;
//!     if run.due(cfg.checkpoint_every) { run.checkpoint(&mut state, false)?; }
//! }
//! run.finish(&mut state, run.update >= n_updates)?;   // the last checkpoint, if not written
//! ```
//!
//! - [`state`]: the [`TrainState`] trait and the one key convention of the checkpoint files.
//! - [`config`]: the one `--config` loader (deep merge over the defaults) and the resume check.
//! - [`legacy`]: folders written before this harness, upgraded on load.

pub mod checkpoint;
pub mod config;
pub mod legacy;
pub mod logger;
pub mod state;

use std::collections::{HashMap, HashSet};
use std::path::Path;
use std::time::Instant;

use candle_core::Tensor;
use serde::{de::DeserializeOwned, Serialize};

pub use state::{Blob, Extra, Net, Optim, Parts, Pool, TrainState, Window};

use crate::core::rng::RngState;
use crate::error::{Result, TrainerError};
use crate::harness::checkpoint::{
    load_prefixed, read_json, varmap_tensors, write_atomic, write_json, Meta, RunDir, CONFIG_FILE,
    META_FILE, METRICS_FILE, MODEL_FILE, OPTIM_FILE,
};
use crate::harness::logger::Timing;
use crate::harness::logger::{CsvLog, EpisodeWindow, LossStats, Progress, Row};

/// Options of one training invocation that are not hyper-parameters.
#[derive(Debug, Clone, Default)]
pub struct RunOpts {
    /// No progress bar.
    pub quiet: bool,
    /// Stop (after checkpointing) once this many updates are done in total: used by tests to
    /// simulate a killed run.
    pub stop_after_updates: Option<u64>,
    /// Progress-bar label.
    pub label: String,
    /// The environment's configuration, stored in `meta.json` (`extra.env_config`) for eval.
    pub env_config: serde_json::Value,
}

impl RunOpts {
    /// The defaults, with or without a progress bar.
    pub fn quiet(quiet: bool) -> Self {
        RunOpts {
            quiet,
            ..RunOpts::default()
        }
    }
}

/// What a finished (or stopped) single-level run reports.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
pub struct RunSummary {
    pub global_step: u64,
    pub updates: u64,
    /// Mean return of the last logged episode window.
    pub final_return: f64,
    pub final_success_rate: f64,
    pub wall_time_s: f64,
    pub frames_per_s: f64,
    pub timing: Timing,
    pub finished: bool,
}

impl RunSummary {
    /// The summary of a folder that had already finished, from its checkpoint (the episode
    /// window as saved, averaged over `window` episodes like the run's log).
    pub fn of_finished(meta: &Meta, window: usize) -> Self {
        let mut w = EpisodeWindow::new(window);
        w.extend(&meta.recent);
        let (ret, _, succ) = w.stats();
        let timing = serde_json::from_value(meta.extra["timing"].clone()).unwrap_or_default();
        RunSummary {
            global_step: meta.global_step,
            updates: meta.update,
            final_return: ret,
            final_success_rate: succ,
            wall_time_s: meta.wall_time_s,
            frames_per_s: meta.global_step as f64 / meta.wall_time_s.max(1e-9),
            timing,
            finished: true,
        }
    }
}

/// Who is training: written to `meta.json` and checked on resume.
#[derive(Debug, Clone)]
pub struct RunSpec<'a> {
    /// `meta.json` `algorithm` (a [`crate::registry`] name).
    pub algorithm: &'a str,
    /// `meta.json` `env` (`doorkey`, `trash-grid`).
    pub env: &'a str,
    pub seed: u64,
    /// The step budget the run reaches when it finishes (a finished folder whose step count is
    /// at least this returns [`Opened::Done`]; a larger one continues it).
    pub total: u64,
    /// Stored as `extra.env_config` (what eval rebuilds the env from).
    pub env_config: serde_json::Value,
}

impl<'a> RunSpec<'a> {
    pub fn new(
        algorithm: &'a str,
        env: &'a str,
        seed: u64,
        total: u64,
        env_config: serde_json::Value,
    ) -> Self {
        RunSpec {
            algorithm,
            env,
            seed,
            total,
            env_config,
        }
    }
}

/// What [`Run::open`] found.
pub enum Opened {
    /// A finished run at its budget: its checkpoint's meta, nothing rebuilt or retrained.
    Done(Box<Meta>),
    /// A fresh run, or a checkpoint to continue (call [`Run::restore`]).
    Train(Box<Run>),
}

/// A run folder being trained.
pub struct Run {
    pub dir: RunDir,
    algorithm: String,
    env: String,
    seed: u64,
    env_config: serde_json::Value,
    log: CsvLog,
    progress: Progress,
    start: Instant,
    wall_before: f64,
    stop_after_updates: Option<u64>,
    resumed: Option<Meta>,
    last_saved_update: Option<u64>,
    total: u64,
    /// Steps consumed so far (env frames or joint env steps, the algorithm's unit).
    pub global_step: u64,
    /// Updates done so far.
    pub update: u64,
    /// Where the training time went.
    pub timing: Timing,
}

impl Run {
    /// Opens `out`: a folder with a checkpoint of another algorithm, or one started with a
    /// different config (anything but the budget), is refused naming the algorithm or the
    /// first differing field; a finished one at the budget is [`Opened::Done`].
    pub fn open<C: Serialize + DeserializeOwned>(
        out: &Path,
        cfg: &C,
        spec: RunSpec,
        opts: &RunOpts,
    ) -> Result<Opened> {
        config::check_sizes(cfg)?;
        let dir = RunDir::create(out)?;
        let cfg_path = dir.file(CONFIG_FILE);
        let resumed = if dir.has_checkpoint() {
            let meta = dir.meta()?;
            if meta.algorithm != spec.algorithm {
                return Err(TrainerError::BadRun {
                    path: out.to_path_buf(),
                    msg: format!(
                        "holds a `{}` checkpoint, cannot resume it as `{}`",
                        meta.algorithm, spec.algorithm
                    ),
                });
            }
            let saved: serde_json::Value = read_json(&cfg_path)?;
            if let Some(msg) = config::mismatch(cfg, &saved, &cfg_path)? {
                return Err(TrainerError::BadRun {
                    path: cfg_path,
                    msg,
                });
            }
            if meta.finished && meta.global_step >= spec.total {
                return Ok(Opened::Done(Box::new(meta)));
            }
            Some(meta)
        } else {
            None
        };
        write_json(&cfg_path, cfg)?;
        let log = CsvLog::open(
            &dir.file(METRICS_FILE),
            resumed.as_ref().map(|m| m.global_step),
        )?;
        let label = if opts.label.is_empty() {
            spec.algorithm
        } else {
            &opts.label
        };
        Ok(Opened::Train(Box::new(Run {
            dir,
            algorithm: spec.algorithm.into(),
            env: spec.env.into(),
            seed: spec.seed,
            env_config: spec.env_config,
            log,
            progress: Progress::new(spec.total, label, opts.quiet),
            start: Instant::now(),
            wall_before: resumed.as_ref().map_or(0.0, |m| m.wall_time_s),
            stop_after_updates: opts.stop_after_updates,
            global_step: resumed.as_ref().map_or(0, |m| m.global_step),
            update: resumed.as_ref().map_or(0, |m| m.update),
            last_saved_update: resumed.as_ref().map(|m| m.update),
            total: spec.total,
            timing: Timing::default(),
            resumed,
        })))
    }

    /// [`Run::open`] for a single-level run: the run to train, or (`Err`) the summary of a
    /// folder that had already finished (its episode window averaged over `window` episodes).
    pub fn open_single<C: Serialize + DeserializeOwned>(
        out: &Path,
        cfg: &C,
        spec: RunSpec,
        opts: &RunOpts,
        window: usize,
    ) -> Result<std::result::Result<Run, RunSummary>> {
        Ok(match Run::open(out, cfg, spec, opts)? {
            Opened::Done(meta) => Err(RunSummary::of_finished(&meta, window)),
            Opened::Train(run) => Ok(*run),
        })
    }

    /// The step budget ([`RunSpec::total`]).
    pub fn total(&self) -> u64 {
        self.total
    }

    /// Whether this run continues a checkpoint.
    pub fn is_resume(&self) -> bool {
        self.resumed.is_some()
    }

    /// The checkpoint being continued, if any.
    pub fn resumed(&self) -> Option<&Meta> {
        self.resumed.as_ref()
    }

    /// Wall-clock seconds of training, summed over resumes.
    pub fn elapsed(&self) -> f64 {
        self.wall_before + self.start.elapsed().as_secs_f64()
    }

    /// Whether `RunOpts::stop_after_updates` says to stop now (tests simulating a kill).
    pub fn stop_requested(&self) -> bool {
        self.stop_after_updates.is_some_and(|s| self.update >= s)
    }

    /// Whether a periodic checkpoint is due after this update.
    pub fn due(&self, every: u64) -> bool {
        self.update.is_multiple_of(every.max(1))
    }

    /// Ends an update of `frames` steps that started at `started`: counts it and logs its row
    /// (the window's episode statistics, and its minimum return if `with_min`).
    pub fn end_update(
        &mut self,
        frames: u64,
        started: Instant,
        window: &EpisodeWindow,
        losses: &LossStats,
        lr: f64,
        with_min: bool,
    ) -> Result<()> {
        self.update += 1;
        self.global_step += frames;
        let sps = frames as f64 / started.elapsed().as_secs_f64();
        let row = Row::of_update(self.global_step, window, losses, lr, sps);
        let min = if with_min {
            window.min_return()
        } else {
            f64::NAN
        };
        self.log(&row, min)
    }

    /// Logs one update: `metrics.csv` (with the window's minimum return, NaN if not tracked)
    /// and the progress bar.
    pub fn log(&mut self, row: &Row, min_return: f64) -> Result<()> {
        self.log.write_with_min(row, min_return)?;
        self.progress.update(row);
        Ok(())
    }

    /// On a resumed run, loads the checkpoint into `state` (every tensor must be present with
    /// its shape, and no other may be there; errors name the file and the key) and returns
    /// `true`; on a fresh run does nothing and returns `false`.
    pub fn restore(&mut self, state: &mut dyn TrainState) -> Result<bool> {
        let Some(meta) = self.resumed.clone() else {
            return Ok(false);
        };
        let dir = &self.dir;
        let meta_path = dir.file(META_FILE);
        let bad = |msg: String| TrainerError::BadRun {
            path: meta_path.clone(),
            msg,
        };
        let extra = Extra {
            value: &meta.extra,
            path: &meta_path,
        };
        let mut model = dir.load_checked(MODEL_FILE, &meta)?;
        let mut optim = dir.load_checked(OPTIM_FILE, &meta)?;
        legacy::upgrade_tensors(&mut model, &mut optim);
        let steps: Vec<u64> = extra.get("optimizer_steps")?;
        let timing: Timing = extra.get("timing")?;
        {
            let parts = state.parts();
            let path = dir.file(MODEL_FILE);
            let mut owned = HashSet::new();
            for n in &parts.nets {
                load_net(n, "", &model, &path, &mut owned)?;
            }
            for n in &parts.targets {
                load_net(n, "target.", &model, &path, &mut owned)?;
            }
            let mut stray: Vec<&String> = model.keys().filter(|k| !owned.contains(*k)).collect();
            stray.sort();
            if let Some(k) = stray.first() {
                return Err(TrainerError::UnexpectedTensor {
                    path,
                    tensor: (*k).clone(),
                });
            }
            if steps.len() != parts.optims.len() {
                return Err(bad(format!(
                    "extra.optimizer_steps lists {} optimisers, {} expected",
                    steps.len(),
                    parts.optims.len()
                )));
            }
            let opath = dir.file(OPTIM_FILE);
            for (o, s) in parts.optims.into_iter().zip(steps) {
                let sub: HashMap<String, Tensor> = optim
                    .iter()
                    .filter_map(|(k, v)| Some((k.strip_prefix(&o.prefix)?.to_string(), v.clone())))
                    .collect();
                o.adam
                    .load_state(&sub, &opath)
                    .map_err(|e| prefixed(e, &o.prefix))?;
                o.adam.step_t = s;
            }
            *parts.rng = meta.resume_rng(dir)?;
            if let Some(norm) = parts.obs_norm {
                if let (Some(want), Some(have)) = (norm.as_ref(), meta.obs_norm.as_ref()) {
                    if want.dim() != have.dim() || have.var.len() != have.dim() {
                        return Err(bad(format!(
                            "obs_norm has {} means and {} variances, the model's input has {}",
                            have.dim(),
                            have.var.len(),
                            want.dim()
                        )));
                    }
                }
                *norm = meta.obs_norm.clone();
            }
            if let Some(pool) = parts.pool {
                let saved = meta
                    .pool
                    .as_ref()
                    .ok_or_else(|| bad("no saved env positions (`pool`)".into()))?;
                pool.restore(saved).map_err(|e| bad(format!("pool: {e}")))?;
            }
            if let Some(w) = parts.window {
                let saved = if w.key() == "recent" {
                    serde_json::to_value(&meta.recent).unwrap_or_default()
                } else {
                    extra.raw(w.key())
                };
                w.restore(&saved)
                    .map_err(|e| bad(format!("{}: {e}", window_field(w.key()))))?;
            }
        }
        state.restore_extra(&extra)?;
        let read = |name: &str| self.read_blob(name);
        state.restore_blob(&read)?;
        self.timing = timing;
        Ok(true)
    }

    /// Writes a whole checkpoint of `state` at the current counters: the blob, the tensor files
    /// and `meta.json` last (each atomically; the tensor files and the blob carry the step, so
    /// a run killed while saving is detected instead of resumed from mixed states).
    pub fn checkpoint(&mut self, state: &mut dyn TrainState, finished: bool) -> Result<()> {
        let t0 = Instant::now();
        self.dir.begin_checkpoint()?;
        if let Some(b) = state.blob() {
            self.write_blob(b.file, &b.bytes)?;
        }
        let own = state.extra();
        let parts = state.parts();
        let mut model = HashMap::new();
        for n in &parts.nets {
            for (k, v) in varmap_tensors(&[n.varmap]) {
                model.insert(format!("{}{k}", n.prefix), v);
            }
        }
        for n in &parts.targets {
            for (k, v) in varmap_tensors(&[n.varmap]) {
                model.insert(format!("target.{}{k}", n.prefix), v);
            }
        }
        let mut optim = HashMap::new();
        for o in &parts.optims {
            for (k, v) in o.adam.state_tensors()? {
                optim.insert(format!("{}{k}", o.prefix), v);
            }
        }
        let mut extra = serde_json::json!({
            "env_config": self.env_config,
            "timing": self.timing,
            "optimizer_steps": parts.optims.iter().map(|o| o.adam.step_t).collect::<Vec<_>>(),
        });
        let mut recent = Vec::new();
        if let Some(w) = &parts.window {
            if w.key() == "recent" {
                recent = serde_json::from_value(w.save()).unwrap_or_default();
            } else {
                extra[w.key()] = w.save();
            }
        }
        if let serde_json::Value::Object(o) = own {
            for (k, v) in o {
                if extra.get(&k).is_some() {
                    return Err(TrainerError::Config(format!(
                        "{}: extra key `{k}` is the harness's own",
                        self.algorithm
                    )));
                }
                extra[&k] = v;
            }
        }
        let meta = Meta {
            format: legacy::FORMAT,
            algorithm: self.algorithm.clone(),
            env: self.env.clone(),
            global_step: self.global_step,
            update: self.update,
            seed: self.seed,
            obs_norm: parts.obs_norm.and_then(|n| n.clone()),
            optimizer_step: None,
            rng: RngState::of(parts.rng),
            pool: parts.pool.map(|p| p.state()),
            wall_time_s: self.elapsed(),
            finished,
            recent,
            extra,
        };
        self.dir.save(&model, Some(&optim), &meta)?;
        self.dir.end_checkpoint()?;
        self.last_saved_update = Some(self.update);
        self.timing.other += t0.elapsed().as_secs_f64();
        Ok(())
    }

    /// Ends the run: writes the last checkpoint (unless the last one is at this update) and
    /// closes the progress bar.
    pub fn finish(&mut self, state: &mut dyn TrainState, finished: bool) -> Result<()> {
        if self.last_saved_update != Some(self.update) || finished {
            self.checkpoint(state, finished)?;
        }
        self.progress.finish();
        Ok(())
    }

    /// The summary of a single-level run with this episode window.
    pub fn summary(&self, window: &EpisodeWindow, finished: bool) -> RunSummary {
        let wall = self.elapsed();
        let (ret, _, succ) = window.stats();
        RunSummary {
            global_step: self.global_step,
            updates: self.update,
            final_return: ret,
            final_success_rate: succ,
            wall_time_s: wall,
            frames_per_s: self.global_step as f64 / wall.max(1e-9),
            timing: self.timing,
            finished,
        }
    }

    /// Writes `bytes` to the run's file `name`, tagged with the current step (atomically).
    fn write_blob(&self, name: &str, bytes: &[u8]) -> Result<()> {
        let mut all = Vec::with_capacity(bytes.len() + 16);
        all.extend_from_slice(BLOB_MAGIC);
        all.extend_from_slice(&self.global_step.to_le_bytes());
        all.extend_from_slice(bytes);
        write_atomic(&self.dir.file(name), &all)
    }

    /// Reads a blob file written by [`Run::checkpoint`] for the checkpoint being resumed (its
    /// step tag must match `meta.json`'s).
    pub fn read_blob(&self, name: &str) -> Result<Vec<u8>> {
        let step = self.resumed.as_ref().map_or(0, |m| m.global_step);
        let path = self.dir.file(name);
        let all = std::fs::read(&path).map_err(|e| TrainerError::io(&path, e))?;
        let bad = |msg: String| TrainerError::BadRun {
            path: path.clone(),
            msg,
        };
        if all.len() < 16 || &all[..8] != BLOB_MAGIC {
            return Err(bad("not a checkpoint state file (bad header)".into()));
        }
        let at = u64::from_le_bytes(all[8..16].try_into().expect("8 bytes"));
        if at != step {
            return Err(bad(format!(
                "written at step {at} but {META_FILE} is at step {step} (the run was killed \
                 while saving; delete the folder or restore a backup)"
            )));
        }
        Ok(all[16..].to_vec())
    }
}

/// First bytes of a blob file (then the checkpoint's `global_step`, u64 LE).
const BLOB_MAGIC: &[u8; 8] = b"GMAHBLB1";

fn window_field(key: &str) -> String {
    if key == "recent" {
        key.into()
    } else {
        format!("extra.{key}")
    }
}

/// Loads `net`'s parameters from `tensors` under `kind` (`""` or `"target."`) + its prefix,
/// recording the keys used in `owned`.
fn load_net(
    net: &Net,
    kind: &str,
    tensors: &HashMap<String, Tensor>,
    path: &Path,
    owned: &mut HashSet<String>,
) -> Result<()> {
    let prefix = format!("{kind}{}", net.prefix);
    owned.extend(load_prefixed(net.varmap, &prefix, tensors, path)?);
    Ok(())
}

/// Puts an optimiser's key prefix back into a tensor error's name.
fn prefixed(e: TrainerError, prefix: &str) -> TrainerError {
    match e {
        TrainerError::MissingTensor { path, tensor } => TrainerError::MissingTensor {
            path,
            tensor: format!("{prefix}{tensor}"),
        },
        TrainerError::WrongShape {
            path,
            tensor,
            expected,
            found,
        } => TrainerError::WrongShape {
            path,
            tensor: format!("{prefix}{tensor}"),
            expected,
            found,
        },
        e => e,
    }
}
