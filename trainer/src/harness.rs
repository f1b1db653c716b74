//! What every training run shares around its algorithm: the run folder (fresh or resumed), the
//! resolved config next to it, the CSV log and progress bar, and the summary it returns.

use std::path::Path;

use serde::{de::DeserializeOwned, Serialize};

use crate::checkpoint::{read_json, write_json, Meta, RunDir, CONFIG_FILE, METRICS_FILE};
use crate::error::{Result, TrainerError};
use crate::logger::{CsvLog, Progress};
use crate::rollout::Timing;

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

/// What a finished (or stopped) run reports.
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

/// Opens `out` as a run folder. A folder with a checkpoint is resumed: its `config.json` must
/// equal `cfg` except `total_frames` (which may be raised to train longer). Returns the folder,
/// the checkpoint's meta if resuming, and the CSV log positioned after that checkpoint.
pub fn open_run<C: Serialize + DeserializeOwned>(
    out: &Path,
    cfg: &C,
    algorithm: &str,
    quiet: bool,
    total: u64,
    label: &str,
) -> Result<(RunDir, Option<Meta>, CsvLog, Progress)> {
    let run = RunDir::create(out)?;
    let cfg_path = run.file(CONFIG_FILE);
    let meta = if run.has_checkpoint() {
        let meta = run.meta()?;
        if meta.algorithm != algorithm {
            return Err(TrainerError::BadRun {
                path: out.to_path_buf(),
                msg: format!(
                    "holds a `{}` checkpoint, cannot resume it as `{algorithm}`",
                    meta.algorithm
                ),
            });
        }
        let saved: serde_json::Value = read_json(&cfg_path)?;
        // Compare through the JSON text, as written to disk (f32 fields would otherwise differ
        // in their f64 widening).
        let text = serde_json::to_string(cfg).map_err(|e| TrainerError::Json {
            path: cfg_path.clone(),
            source: e,
        })?;
        let mut want: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| TrainerError::Json {
                path: cfg_path.clone(),
                source: e,
            })?;
        let mut have = saved.clone();
        for v in [&mut want, &mut have] {
            if let Some(o) = v.as_object_mut() {
                o.remove("total_frames");
                for (_, inner) in o.iter_mut() {
                    if let Some(io) = inner.as_object_mut() {
                        io.remove("total_frames");
                    }
                }
            }
        }
        if want != have {
            return Err(TrainerError::BadRun {
                path: cfg_path,
                msg: "the run folder was started with a different configuration; use a new \
                      --out folder (or the same settings) to resume"
                    .into(),
            });
        }
        Some(meta)
    } else {
        None
    };
    write_json(&cfg_path, cfg)?;
    let log = CsvLog::open(
        &run.file(METRICS_FILE),
        meta.as_ref().map(|m| m.global_step),
    )?;
    let progress = Progress::new(total, label, quiet);
    Ok((run, meta, log, progress))
}
