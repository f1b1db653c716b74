//! Run folders and checkpoints. A run folder holds:
//!
//! | file | content |
//! |---|---|
//! | `config.json` | the resolved configuration of the run |
//! | `model.safetensors` | every network parameter, by its stable name (`actor.0.weight`, ...) |
//! | `optimizer.safetensors` | Adam moments (`<param>.m`, `<param>.v`) |
//! | `meta.json` | [`Meta`]: algorithm, env, step counts, seed, observation normaliser, optimiser step, RNG and env-pool positions |
//! | `metrics.csv` | one row per update (see `logger`) |
//!
//! Every file is written atomically (temp file, fsync, rename). `meta.json` is written last and
//! the safetensors files (and any blob such as QMIX's `replay.bin`) carry the checkpoint's
//! `global_step`, so the files of one checkpoint can be told from another's.
//!
//! A checkpoint is atomic as a whole: before its files are replaced, the previous checkpoint's
//! files are hard-linked into `.prev/` ([`RunDir::begin_checkpoint`]), and `.prev/` goes only
//! once the new set is complete ([`RunDir::end_checkpoint`]). If a save fails half-way (a full
//! disk, a `kill -9`), the next open finds `.prev/` and a set whose step tags disagree, and puts
//! the previous checkpoint back ([`RunDir::recover`]); a set that is complete wins. Stray
//! `.tmp` files of an interrupted write are removed then too. Non-finite tensors (NaN, Inf) are
//! refused on load, naming the file and the tensor.

use std::collections::{HashMap, HashSet};
use std::io::Write;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use serde::{de::DeserializeOwned, Deserialize, Serialize};

use crate::core::normalize::RunningMeanStd;
use crate::core::rng::RngState;
use crate::error::{expect_tensor, Result, TrainerError};
use crate::pool::PoolState;

pub const MODEL_FILE: &str = "model.safetensors";
pub const OPTIM_FILE: &str = "optimizer.safetensors";
pub const META_FILE: &str = "meta.json";
pub const CONFIG_FILE: &str = "config.json";
pub const METRICS_FILE: &str = "metrics.csv";
/// Where the previous checkpoint waits while a new one is written.
pub const PREV_DIR: &str = ".prev";
/// Files a checkpoint may consist of (the blob files of [`crate::harness::Blob`] included).
const CHECKPOINT_FILES: [&str; 4] = [MODEL_FILE, OPTIM_FILE, "replay.bin", META_FILE];

/// Everything besides tensors that a resumed run needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Meta {
    /// Layout version: absent (0) in folders written before the shared harness, which
    /// [`crate::harness::legacy`] upgrades on load; [`crate::harness::legacy::FORMAT`] now.
    #[serde(default)]
    pub format: u32,
    /// A [`crate::registry`] name: `ppo`, `a2c`, `gmah-low`, `gmah-trash-mix`, `qmix`, ...
    pub algorithm: String,
    /// `doorkey`, `trash-grid`.
    pub env: String,
    /// Environment frames consumed so far (agent steps of the trained level).
    pub global_step: u64,
    /// Updates done so far.
    pub update: u64,
    pub seed: u64,
    pub obs_norm: Option<RunningMeanStd>,
    /// Format 0 only: Adam's step counter (now `extra.optimizer_steps`, one per optimiser).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub optimizer_step: Option<u64>,
    /// The training RNG (action sampling, minibatch shuffles).
    pub rng: RngState,
    /// Where every training env is mid-episode.
    pub pool: Option<PoolState>,
    /// Wall-clock seconds of training so far (summed over resumes).
    pub wall_time_s: f64,
    /// Whether training reached its frame budget.
    pub finished: bool,
    /// The episodes in the logging window (so logged averages continue identically too).
    #[serde(default)]
    pub recent: Vec<crate::pool::Episode>,
    /// Algorithm-specific state (e.g. GMAH's per-env subgoal bookkeeping).
    #[serde(default)]
    pub extra: serde_json::Value,
}

/// Writes `bytes` to `path` atomically.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension(format!(
        "{}.tmp",
        path.extension().and_then(|e| e.to_str()).unwrap_or("")
    ));
    let written = std::fs::File::create(&tmp).and_then(|mut f| {
        f.write_all(bytes)?;
        f.sync_all()
    });
    if let Err(e) = written {
        // A full disk must not leave a partial temp file behind.
        let _ = std::fs::remove_file(&tmp);
        return Err(TrainerError::io(&tmp, e));
    }
    std::fs::rename(&tmp, path).map_err(|e| TrainerError::io(path, e))
}

pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let s = serde_json::to_vec_pretty(value).map_err(|e| TrainerError::Json {
        path: path.to_path_buf(),
        source: e,
    })?;
    write_atomic(path, &s)
}

pub fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let s = std::fs::read(path).map_err(|e| TrainerError::io(path, e))?;
    serde_json::from_slice(&s).map_err(|e| TrainerError::Json {
        path: path.to_path_buf(),
        source: e,
    })
}

/// Saves named tensors with string metadata, atomically.
pub fn save_tensors(
    path: &Path,
    tensors: &HashMap<String, Tensor>,
    metadata: HashMap<String, String>,
) -> Result<()> {
    let mut sorted: Vec<(&String, &Tensor)> = tensors.iter().collect();
    sorted.sort_by(|a, b| a.0.cmp(b.0));
    let bytes = safetensors::serialize(sorted, Some(metadata)).map_err(|e| {
        TrainerError::CorruptCheckpoint {
            path: path.to_path_buf(),
            msg: format!("cannot serialise: {e}"),
        }
    })?;
    write_atomic(path, &bytes)
}

/// Loads every tensor of a safetensors file and its metadata; a truncated or garbled file is a
/// [`TrainerError::CorruptCheckpoint`] naming it.
pub fn load_tensors(path: &Path) -> Result<(HashMap<String, Tensor>, HashMap<String, String>)> {
    let bytes = std::fs::read(path).map_err(|e| TrainerError::io(path, e))?;
    let corrupt = |msg: String| TrainerError::CorruptCheckpoint {
        path: path.to_path_buf(),
        msg,
    };
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| corrupt(e.to_string()))?;
    let (_, header) =
        safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| corrupt(e.to_string()))?;
    let metadata = header.metadata().clone().unwrap_or_default();
    let mut out = HashMap::new();
    for (name, view) in st.tensors() {
        if view.dtype() != safetensors::Dtype::F32 {
            return Err(corrupt(format!(
                "tensor `{name}` is {:?}, expected F32",
                view.dtype()
            )));
        }
        let t = candle_core::safetensors::Load::load(&view, &Device::Cpu)
            .map_err(|e| corrupt(format!("tensor `{name}`: {e}")))?;
        let values = t.flatten_all()?.to_vec1::<f32>()?;
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(corrupt(format!(
                "tensor `{name}` holds a non-finite value ({} at index {i})",
                values[i]
            )));
        }
        out.insert(name, t);
    }
    Ok((out, metadata))
}

/// Every parameter of `varmaps` (names must not collide) as one map, for [`save_tensors`].
pub fn varmap_tensors(varmaps: &[&VarMap]) -> HashMap<String, Tensor> {
    let mut out = HashMap::new();
    for vm in varmaps {
        let data = vm.data().lock().expect("var map lock poisoned");
        for (k, v) in data.iter() {
            out.insert(k.clone(), v.as_tensor().clone());
        }
    }
    out
}

/// Sets every parameter of `varmap` (in name order) from `tensors` (loaded from `path`) under
/// `prefix` + its name: each key must be there with the parameter's shape. Returns the keys used.
pub fn load_prefixed(
    varmap: &VarMap,
    prefix: &str,
    tensors: &HashMap<String, Tensor>,
    path: &Path,
) -> Result<HashSet<String>> {
    let data = varmap.data().lock().expect("var map lock poisoned");
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    let mut used = HashSet::with_capacity(names.len());
    for name in names {
        let var = &data[name];
        let key = format!("{prefix}{name}");
        var.set(expect_tensor(tensors, &key, var.dims(), path)?)?;
        used.insert(key);
    }
    Ok(used)
}

/// Copies `tensors` (loaded from `path`) into `varmap`: every parameter must be present with
/// the right shape. Tensors outside `varmap` are ignored only if `allow_extra`.
pub fn load_into_varmap(
    varmap: &VarMap,
    tensors: &HashMap<String, Tensor>,
    path: &Path,
    allow_extra: bool,
) -> Result<()> {
    let used = load_prefixed(varmap, "", tensors, path)?;
    if !allow_extra {
        let mut extra: Vec<&String> = tensors.keys().filter(|k| !used.contains(*k)).collect();
        extra.sort();
        if let Some(name) = extra.first() {
            return Err(TrainerError::UnexpectedTensor {
                path: path.to_path_buf(),
                tensor: (*name).clone(),
            });
        }
    }
    Ok(())
}

/// The `global_step` tag of a safetensors file, read from its header only.
fn tensor_step(path: &Path) -> Option<String> {
    use std::io::Read;
    let mut f = std::fs::File::open(path).ok()?;
    let mut n = [0u8; 8];
    f.read_exact(&mut n).ok()?;
    let len = u64::from_le_bytes(n);
    // A header larger than the file (or than any header of ours) is corrupt.
    if len > f.metadata().ok()?.len() || len > 64 << 20 {
        return None;
    }
    let mut header = vec![0u8; len as usize];
    f.read_exact(&mut header).ok()?;
    let v: serde_json::Value = serde_json::from_slice(&header).ok()?;
    v["__metadata__"]["global_step"]
        .as_str()
        .map(str::to_string)
}

/// fsync of a directory, so the renames in it are durable.
fn sync_dir(path: &Path) -> Result<()> {
    std::fs::File::open(path)
        .and_then(|d| d.sync_all())
        .map_err(|e| TrainerError::io(path, e))
}

/// A run folder.
#[derive(Debug, Clone)]
pub struct RunDir {
    pub path: PathBuf,
}

impl Meta {
    /// `extra.<key>` read as `T`; a missing or malformed value is an error naming `run`'s
    /// `meta.json` and the key.
    pub fn extra_as<T: DeserializeOwned>(&self, key: &str, run: &RunDir) -> Result<T> {
        serde_json::from_value(self.extra[key].clone()).map_err(|e| TrainerError::BadRun {
            path: run.file(META_FILE),
            msg: format!("extra.{key}: {e}"),
        })
    }

    /// The saved observation normaliser, checked against the model's input width `dim` (a
    /// normaliser of another length is refused, naming the run's `meta.json`).
    pub fn obs_norm_for(&self, dim: usize, run: &RunDir) -> Result<Option<RunningMeanStd>> {
        match &self.obs_norm {
            Some(n) if n.mean.len() != dim || n.var.len() != dim => Err(TrainerError::BadRun {
                path: run.file(META_FILE),
                msg: format!(
                    "obs_norm has {} means and {} variances, the model's input has {dim}",
                    n.mean.len(),
                    n.var.len()
                ),
            }),
            n => Ok(n.clone()),
        }
    }

    /// The RNG a resumed run continues with; an unreadable state is an error naming the run's
    /// `meta.json`.
    pub fn resume_rng(&self, run: &RunDir) -> Result<rand_chacha::ChaCha8Rng> {
        self.rng.restore().ok_or_else(|| TrainerError::BadRun {
            path: run.file(META_FILE),
            msg: "unreadable rng.word_pos".into(),
        })
    }
}

impl RunDir {
    /// Creates the folder if needed (recovering an interrupted checkpoint save in it).
    pub fn create(path: &Path) -> Result<Self> {
        std::fs::create_dir_all(path).map_err(|e| TrainerError::io(path, e))?;
        let dir = RunDir {
            path: path.to_path_buf(),
        };
        dir.recover()?;
        Ok(dir)
    }

    /// An existing run folder.
    pub fn open(path: &Path) -> Result<Self> {
        if path.join(PREV_DIR).is_dir() {
            RunDir {
                path: path.to_path_buf(),
            }
            .recover()?;
        }
        if !path.join(META_FILE).is_file() {
            return Err(TrainerError::BadRun {
                path: path.to_path_buf(),
                msg: format!("not a run folder with a checkpoint (no {META_FILE})"),
            });
        }
        Ok(RunDir {
            path: path.to_path_buf(),
        })
    }

    pub fn file(&self, name: &str) -> PathBuf {
        self.path.join(name)
    }

    /// Whether the folder holds a checkpoint to resume from.
    pub fn has_checkpoint(&self) -> bool {
        self.file(META_FILE).is_file()
    }

    /// Writes a whole checkpoint: tensors first, `meta.json` last.
    pub fn save(
        &self,
        model: &HashMap<String, Tensor>,
        optimizer: Option<&HashMap<String, Tensor>>,
        meta: &Meta,
    ) -> Result<()> {
        let md = || {
            HashMap::from([
                ("global_step".to_string(), meta.global_step.to_string()),
                ("algorithm".to_string(), meta.algorithm.clone()),
            ])
        };
        save_tensors(&self.file(MODEL_FILE), model, md())?;
        if let Some(opt) = optimizer {
            save_tensors(&self.file(OPTIM_FILE), opt, md())?;
        }
        write_json(&self.file(META_FILE), meta)
    }

    /// The checkpoint's `meta.json`, in the current key convention (older folders upgraded).
    pub fn meta(&self) -> Result<Meta> {
        let mut meta: Meta = read_json(&self.file(META_FILE))?;
        crate::harness::legacy::upgrade_meta(&mut meta);
        Ok(meta)
    }

    /// [`RunDir::meta`] of a folder that must hold an `algorithm` run; another algorithm's
    /// folder is refused as "not `what`".
    pub fn meta_of(&self, algorithm: &str, what: &str) -> Result<Meta> {
        let meta = self.meta()?;
        if meta.algorithm != algorithm {
            return Err(TrainerError::BadRun {
                path: self.path.clone(),
                msg: format!("holds a `{}` run, not {what}", meta.algorithm),
            });
        }
        Ok(meta)
    }

    /// Keeps the current checkpoint's files (hard links, or copies where links fail) in
    /// `.prev/` while a new checkpoint is written.
    pub fn begin_checkpoint(&self) -> Result<()> {
        let prev = self.file(PREV_DIR);
        if prev.exists() {
            std::fs::remove_dir_all(&prev).map_err(|e| TrainerError::io(&prev, e))?;
        }
        std::fs::create_dir(&prev).map_err(|e| TrainerError::io(&prev, e))?;
        for name in CHECKPOINT_FILES {
            let (from, to) = (self.file(name), prev.join(name));
            if from.is_file() && std::fs::hard_link(&from, &to).is_err() {
                std::fs::copy(&from, &to).map_err(|e| TrainerError::io(&to, e))?;
            }
        }
        sync_dir(&prev)
    }

    /// The new checkpoint is complete: drops `.prev/`.
    pub fn end_checkpoint(&self) -> Result<()> {
        sync_dir(&self.path)?;
        let prev = self.file(PREV_DIR);
        std::fs::remove_dir_all(&prev).map_err(|e| TrainerError::io(&prev, e))
    }

    /// After an interrupted save (`.prev/` still there): keeps the current files if they form a
    /// complete checkpoint, otherwise puts the previous checkpoint back (or, if the interrupted
    /// save was the first, removes its partial files). Removes stray `.tmp` files.
    pub fn recover(&self) -> Result<()> {
        let prev = self.file(PREV_DIR);
        if prev.is_dir() {
            if self.consistent() {
                std::fs::remove_dir_all(&prev).map_err(|e| TrainerError::io(&prev, e))?;
            } else {
                for name in CHECKPOINT_FILES {
                    let (kept, cur) = (prev.join(name), self.file(name));
                    if kept.is_file() {
                        std::fs::rename(&kept, &cur).map_err(|e| TrainerError::io(&cur, e))?;
                    } else if cur.is_file() {
                        std::fs::remove_file(&cur).map_err(|e| TrainerError::io(&cur, e))?;
                    }
                }
                std::fs::remove_dir_all(&prev).map_err(|e| TrainerError::io(&prev, e))?;
                log::warn!(
                    "{}: the last checkpoint save was interrupted; restored the checkpoint before it",
                    self.path.display()
                );
            }
        }
        let entries = std::fs::read_dir(&self.path).map_err(|e| TrainerError::io(&self.path, e))?;
        for e in entries.flatten() {
            let p = e.path();
            if p.extension().is_some_and(|x| x == "tmp") && p.is_file() {
                let _ = std::fs::remove_file(&p);
            }
        }
        Ok(())
    }

    /// Whether the current files are one checkpoint: `meta.json` reads and every tensor file
    /// and blob present is tagged with its step.
    fn consistent(&self) -> bool {
        let Ok(meta) = read_json::<Meta>(&self.file(META_FILE)) else {
            return false;
        };
        let step = meta.global_step.to_string();
        let model_ok = tensor_step(&self.file(MODEL_FILE)).as_deref() == Some(step.as_str());
        let optim = self.file(OPTIM_FILE);
        let optim_ok = !optim.is_file() || tensor_step(&optim).as_deref() == Some(step.as_str());
        let blob = self.file("replay.bin");
        let blob_ok = !blob.is_file()
            || std::fs::read(&blob)
                .ok()
                .is_some_and(|b| b.len() >= 16 && b[8..16] == meta.global_step.to_le_bytes());
        model_ok && optim_ok && blob_ok
    }

    /// Loads a tensor file of this checkpoint and checks it belongs to `meta`'s step.
    pub fn load_checked(&self, name: &str, meta: &Meta) -> Result<HashMap<String, Tensor>> {
        let path = self.file(name);
        let (tensors, md) = load_tensors(&path)?;
        let step = md.get("global_step").cloned().unwrap_or_default();
        if step != meta.global_step.to_string() {
            return Err(TrainerError::BadRun {
                path,
                msg: format!(
                    "written at step {step:?} but {META_FILE} is at step {} (the run was killed \
                     while saving; delete the folder or restore a backup)",
                    meta.global_step
                ),
            });
        }
        Ok(tensors)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_nn::VarBuilder;

    fn tmpdir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("gmah-ckpt-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn varmap(out: usize) -> VarMap {
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, candle_core::DType::F32, &Device::Cpu);
        vb.pp("actor")
            .get_with_hints((out, 3), "weight", candle_nn::Init::Const(0.5))
            .unwrap();
        vm
    }

    #[test]
    fn tensors_round_trip_and_errors_name_file_and_tensor() {
        let d = tmpdir("rt");
        let p = d.join("m.safetensors");
        let vm = varmap(2);
        save_tensors(&p, &varmap_tensors(&[&vm]), HashMap::new()).unwrap();
        let (t, _) = load_tensors(&p).unwrap();
        let vm2 = varmap(2);
        vm2.data().lock().unwrap()["actor.weight"]
            .set(&Tensor::zeros((2, 3), candle_core::DType::F32, &Device::Cpu).unwrap())
            .unwrap();
        load_into_varmap(&vm2, &t, &p, false).unwrap();
        let w = vm2.data().lock().unwrap()["actor.weight"]
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        assert_eq!(w, vec![0.5; 6]);

        let wrong = varmap(4);
        let e = load_into_varmap(&wrong, &t, &p, false)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("m.safetensors") && e.contains("actor.weight"),
            "{e}"
        );
        assert!(e.contains("[4, 3]") && e.contains("[2, 3]"), "{e}");

        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() - 5]).unwrap();
        let e = load_tensors(&p).unwrap_err().to_string();
        assert!(e.contains("m.safetensors") && e.contains("corrupt"), "{e}");
        std::fs::write(&p, b"garbage").unwrap();
        assert!(matches!(
            load_tensors(&p),
            Err(TrainerError::CorruptCheckpoint { .. })
        ));
    }
}
