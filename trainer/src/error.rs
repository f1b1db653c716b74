//! The trainer's error type: every failure a library caller can see, with the file, tensor or
//! field that was wrong named in the message.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::Tensor;

/// Errors of `gmah_trainer`.
#[derive(Debug, thiserror::Error)]
pub enum TrainerError {
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("environment: {0}")]
    Env(#[from] gmah_env::EnvError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: invalid JSON: {source}")]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("{path}: corrupt or unreadable safetensors file: {msg}")]
    CorruptCheckpoint { path: PathBuf, msg: String },
    #[error("{path}: tensor `{tensor}` has shape {found:?}, the model expects {expected:?}")]
    WrongShape {
        path: PathBuf,
        tensor: String,
        expected: Vec<usize>,
        found: Vec<usize>,
    },
    #[error("{path}: tensor `{tensor}` is missing")]
    MissingTensor { path: PathBuf, tensor: String },
    #[error("{path}: unexpected tensor `{tensor}` (not part of this model)")]
    UnexpectedTensor { path: PathBuf, tensor: String },
    #[error("{path}: {msg}")]
    BadRun { path: PathBuf, msg: String },
    #[error("invalid configuration: {0}")]
    Config(String),
    #[error("statistics: {0}")]
    Stats(String),
}

/// Shorthand for results of this crate.
pub type Result<T> = std::result::Result<T, TrainerError>;

impl TrainerError {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        TrainerError::Io {
            path: path.into(),
            source,
        }
    }
}

/// The tensor `key` of the file `path` (loaded as `tensors`), which must have the shape `dims`:
/// a missing key or another shape is an error naming the file and the key.
pub fn expect_tensor<'t>(
    tensors: &'t HashMap<String, Tensor>,
    key: &str,
    dims: &[usize],
    path: &Path,
) -> Result<&'t Tensor> {
    let t = tensors
        .get(key)
        .ok_or_else(|| TrainerError::MissingTensor {
            path: path.to_path_buf(),
            tensor: key.to_string(),
        })?;
    if t.dims() != dims {
        return Err(TrainerError::WrongShape {
            path: path.to_path_buf(),
            tensor: key.to_string(),
            expected: dims.to_vec(),
            found: t.dims().to_vec(),
        });
    }
    Ok(t)
}
