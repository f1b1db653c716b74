//! The one small trait every trainer's state implements, so that the shared [`super::Run`] can
//! checkpoint and restore it: [`TrainState::parts`] lends the networks, optimisers, RNG, env
//! pool, normaliser and episode window; `extra` and `blob` carry what is the algorithm's own.
//!
//! Key convention of the files (one for every algorithm; older folders are upgraded on load by
//! [`super::legacy`]):
//!
//! | what | file | key |
//! |---|---|---|
//! | online network parameter | `model.safetensors` | `<prefix><name>` (`actor.0.weight`, `agent1/critic.0.bias`, `high/actor.0.weight`) |
//! | target network parameter | `model.safetensors` | `target.<prefix><name>` |
//! | Adam moments | `optimizer.safetensors` | `<prefix><name>.m`, `<prefix><name>.v` (the parameter's key) |
//! | Adam step counts, in [`Parts::optims`] order | `meta.json` | `extra.optimizer_steps` |
//! | observation normaliser | `meta.json` | `obs_norm` |
//! | env positions | `meta.json` | `pool` |
//! | episode window | `meta.json` | `recent` (single-agent episodes) or `extra.team_window` (team episodes) |
//! | time split | `meta.json` | `extra.timing` |
//! | the environment's config | `meta.json` | `extra.env_config` |
//! | the algorithm's own state | `meta.json` | `extra.<key>` (any key not listed here) |
//! | a binary blob (QMIX's replay) | its own file, tagged with the step | see [`Blob`] |

use candle_nn::VarMap;
use rand_chacha::ChaCha8Rng;

use crate::core::normalize::RunningMeanStd;
use crate::core::optim::Adam;
use crate::error::{Result, TrainerError};
use crate::harness::logger::EpisodeWindow;
use crate::pool::{Episode, PoolState};

/// A parameter store saved under `prefix` + each parameter's name.
pub struct Net<'a> {
    pub prefix: String,
    pub varmap: &'a VarMap,
}

impl<'a> Net<'a> {
    /// A store whose names are used as they are.
    pub fn plain(varmap: &'a VarMap) -> Self {
        Net {
            prefix: String::new(),
            varmap,
        }
    }
}

/// An optimiser whose moments are saved under `prefix` + the parameter's name.
pub struct Optim<'a> {
    pub prefix: String,
    pub adam: &'a mut Adam,
}

impl<'a> Optim<'a> {
    pub fn plain(adam: &'a mut Adam) -> Self {
        Optim {
            prefix: String::new(),
            adam,
        }
    }
}

/// An env batch whose position can be saved and rebuilt exactly.
pub trait Pool {
    fn state(&self) -> PoolState;
    fn restore(&mut self, saved: &PoolState) -> Result<()>;
}

impl<E: gmah_env::ParallelEnv> Pool for crate::pool::EnvPool<E> {
    fn state(&self) -> PoolState {
        crate::pool::EnvPool::state(self)
    }
    fn restore(&mut self, saved: &PoolState) -> Result<()> {
        crate::pool::EnvPool::restore(self, saved)
    }
}

/// A window of finished episodes that logged averages are taken over; restored so that a
/// resumed run logs what an uninterrupted one does.
pub trait Window {
    /// The key it is saved under: `recent` (top-level `meta.json` field) or an `extra` key.
    fn key(&self) -> &'static str;
    fn save(&self) -> serde_json::Value;
    fn restore(&mut self, saved: &serde_json::Value) -> std::result::Result<(), String>;
}

impl Window for EpisodeWindow {
    fn key(&self) -> &'static str {
        "recent"
    }
    fn save(&self) -> serde_json::Value {
        serde_json::to_value(self.episodes()).unwrap_or_default()
    }
    fn restore(&mut self, saved: &serde_json::Value) -> std::result::Result<(), String> {
        let eps: Vec<Episode> = serde_json::from_value(saved.clone()).map_err(|e| e.to_string())?;
        self.extend(&eps);
        Ok(())
    }
}

/// Everything of a training state that the harness saves and restores the same way for every
/// algorithm, lent for one checkpoint or one restore.
pub struct Parts<'a> {
    pub nets: Vec<Net<'a>>,
    /// Target networks, saved as `target.<prefix><name>`.
    pub targets: Vec<Net<'a>>,
    pub optims: Vec<Optim<'a>>,
    pub rng: &'a mut ChaCha8Rng,
    pub obs_norm: Option<&'a mut Option<RunningMeanStd>>,
    pub pool: Option<&'a mut dyn Pool>,
    pub window: Option<&'a mut dyn Window>,
}

impl<'a> Parts<'a> {
    /// One network and its optimiser, no target: the shape of every single-policy state (PPO,
    /// A2C and the DoorKey GMAH levels).
    pub fn single(
        varmap: &'a VarMap,
        opt: &'a mut Adam,
        rng: &'a mut ChaCha8Rng,
        obs_norm: &'a mut Option<RunningMeanStd>,
        pool: &'a mut dyn Pool,
        window: &'a mut dyn Window,
    ) -> Self {
        Parts {
            nets: vec![Net::plain(varmap)],
            targets: Vec::new(),
            optims: vec![Optim::plain(opt)],
            rng,
            obs_norm: Some(obs_norm),
            pool: Some(pool),
            window: Some(window),
        }
    }
}

impl<'a> Parts<'a> {
    /// Several networks and their optimisers with a normaliser and an episode window, no
    /// target and no env pool (the Trash-Grid GMAH stages, which play whole episodes per
    /// update); a stage with target networks sets `targets` after.
    pub fn stage(
        nets: Vec<Net<'a>>,
        optims: Vec<Optim<'a>>,
        rng: &'a mut ChaCha8Rng,
        obs_norm: &'a mut Option<RunningMeanStd>,
        window: &'a mut dyn Window,
    ) -> Self {
        Parts {
            nets,
            targets: Vec::new(),
            optims,
            rng,
            obs_norm: Some(obs_norm),
            pool: None,
            window: Some(window),
        }
    }
}

/// Binary state too large or too dense for JSON, written to its own file.
pub struct Blob {
    pub file: &'static str,
    pub bytes: Vec<u8>,
}

/// The training state of one algorithm.
pub trait TrainState {
    /// The parts the harness handles itself.
    fn parts(&mut self) -> Parts<'_>;

    /// The algorithm's own JSON state and facts (`meta.json` `extra.<key>`), e.g. counters,
    /// schedules, network specs for loading. Must be an object (or null).
    fn extra(&self) -> serde_json::Value {
        serde_json::Value::Null
    }

    /// Restores what [`TrainState::extra`] saved; read it with [`Extra::get`] so that a missing
    /// or malformed key is an error naming the file and the key.
    fn restore_extra(&mut self, _extra: &Extra) -> Result<()> {
        Ok(())
    }

    /// Optional binary state (QMIX's replay buffer).
    fn blob(&self) -> Option<Blob> {
        None
    }

    /// Restores the blob: `read(file)` returns the bytes [`TrainState::blob`] saved there,
    /// checked to belong to the checkpoint being resumed.
    fn restore_blob(&mut self, _read: &dyn Fn(&str) -> Result<Vec<u8>>) -> Result<()> {
        Ok(())
    }
}

/// `meta.json`'s `extra` object, read strictly: every getter names the file and the key.
pub struct Extra<'a> {
    pub value: &'a serde_json::Value,
    pub path: &'a std::path::Path,
}

impl Extra<'_> {
    fn bad(&self, key: &str, msg: String) -> TrainerError {
        TrainerError::BadRun {
            path: self.path.to_path_buf(),
            msg: format!("extra.{key}: {msg}"),
        }
    }

    /// The value at `key`, deserialised; a missing key or a wrong type is an error.
    pub fn get<T: serde::de::DeserializeOwned>(&self, key: &str) -> Result<T> {
        let v = self
            .value
            .get(key)
            .ok_or_else(|| self.bad(key, "missing".into()))?;
        serde_json::from_value(v.clone()).map_err(|e| self.bad(key, e.to_string()))
    }

    /// The raw value at `key` (`null` if absent), for state kept as JSON.
    pub fn raw(&self, key: &str) -> serde_json::Value {
        self.value
            .get(key)
            .cloned()
            .unwrap_or(serde_json::Value::Null)
    }
}
