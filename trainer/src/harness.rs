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
/// equal `cfg` except `total_frames` / `total_steps` (which may be raised to train longer), or
/// the error names the first differing field. Returns the folder,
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
        // The frame budget may be raised to train longer (`total_steps`: the MARL baselines).
        for v in [&mut want, &mut have] {
            if let Some(o) = v.as_object_mut() {
                o.remove("total_frames");
                o.remove("total_steps");
                for (_, inner) in o.iter_mut() {
                    if let Some(io) = inner.as_object_mut() {
                        io.remove("total_frames");
                    }
                }
            }
        }
        if let Some(field) = first_difference(&want, &have, "") {
            return Err(TrainerError::BadRun {
                path: cfg_path,
                msg: format!(
                    "the run folder was started with a different configuration (field \
                     `{field}`: stored {}, now {}); use a new --out folder (or the same \
                     settings) to resume",
                    have.pointer(&pointer(&field))
                        .unwrap_or(&serde_json::Value::Null),
                    want.pointer(&pointer(&field))
                        .unwrap_or(&serde_json::Value::Null),
                ),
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

/// The dotted path (`env.max_steps`) of the first field where two JSON configs differ.
fn first_difference(a: &serde_json::Value, b: &serde_json::Value, at: &str) -> Option<String> {
    let join = |k: &str| {
        if at.is_empty() {
            k.to_string()
        } else {
            format!("{at}.{k}")
        }
    };
    match (a.as_object(), b.as_object()) {
        (Some(x), Some(y)) => {
            let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            keys.into_iter().find_map(|k| match (x.get(k), y.get(k)) {
                (Some(u), Some(v)) => first_difference(u, v, &join(k)),
                _ => Some(join(k)),
            })
        }
        _ => (a != b).then(|| {
            if at.is_empty() {
                "<root>".into()
            } else {
                at.into()
            }
        }),
    }
}

/// The JSON pointer (`/env/max_steps`) of a dotted field path.
fn pointer(field: &str) -> String {
    field.split('.').map(|k| format!("/{k}")).collect()
}
