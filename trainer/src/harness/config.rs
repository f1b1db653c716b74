//! The one `--config` loader of every command, and the comparison of a stored config with a new
//! one on resume.
//!
//! A config file gives any subset of the fields, nested blocks included; it is deep-merged over
//! the command's defaults (`{"ppo": {"lr": 3e-4}}` changes only `ppo.lr` and keeps the rest of
//! the algorithm's `ppo` block, such as the low level's clip 0.1 and 10 epochs). The merged
//! value is then read with the config's own serde rules, so unknown fields are refused by name.

use std::path::Path;

use serde::{de::DeserializeOwned, Serialize};

use crate::error::{Result, TrainerError};

/// Deep-merges `top` into `base`: objects merge key by key, anything else replaces.
pub fn merge(base: &mut serde_json::Value, top: serde_json::Value) {
    match (base, top) {
        (serde_json::Value::Object(b), serde_json::Value::Object(t)) => {
            for (k, v) in t {
                match b.get_mut(&k) {
                    Some(slot) => merge(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (slot, v) => *slot = v,
    }
}

fn as_json<C: Serialize>(value: &C, what: &Path) -> Result<serde_json::Value> {
    // Through the text, as written to disk (f32 fields would otherwise differ in their f64
    // widening when compared with a stored file).
    let text = serde_json::to_string(value).map_err(|e| TrainerError::Json {
        path: what.to_path_buf(),
        source: e,
    })?;
    serde_json::from_str(&text).map_err(|e| TrainerError::Json {
        path: what.to_path_buf(),
        source: e,
    })
}

/// `defaults` with the JSON object `overlay` deep-merged over it. `source` names where the
/// overlay came from in errors.
pub fn overlay<C: Serialize + DeserializeOwned>(
    defaults: &C,
    overlay: serde_json::Value,
    source: &Path,
) -> Result<C> {
    if !overlay.is_object() {
        return Err(TrainerError::Config(format!(
            "{}: a config must be a JSON object of fields, not {}",
            source.display(),
            kind(&overlay)
        )));
    }
    let mut v = as_json(defaults, source)?;
    merge(&mut v, overlay);
    serde_json::from_value(v).map_err(|e| TrainerError::Json {
        path: source.to_path_buf(),
        source: e,
    })
}

/// Reads `path` (if given) over `defaults`; see the module docs.
pub fn load<C: Serialize + DeserializeOwned>(path: Option<&Path>, defaults: C) -> Result<C> {
    let Some(path) = path else {
        return Ok(defaults);
    };
    let text = std::fs::read_to_string(path).map_err(|e| TrainerError::io(path, e))?;
    let top: serde_json::Value = serde_json::from_str(&text).map_err(|e| TrainerError::Json {
        path: path.to_path_buf(),
        source: e,
    })?;
    overlay(&defaults, top, path)
}

fn kind(v: &serde_json::Value) -> &'static str {
    match v {
        serde_json::Value::Null => "null",
        serde_json::Value::Bool(_) => "a boolean",
        serde_json::Value::Number(_) => "a number",
        serde_json::Value::String(_) => "a string",
        serde_json::Value::Array(_) => "an array",
        serde_json::Value::Object(_) => "an object",
    }
}

/// Upper bounds on the fields that size memory (a config asking for more is refused before
/// anything is allocated or a folder written): `(name fragment, largest value)`.
const SIZE_LIMITS: [(&str, u64); 6] = [
    ("hidden", 16_384),
    ("embed", 16_384),
    ("n_envs", 4_096),
    ("n_steps", 1 << 20),
    ("buffer_episodes", 20_000),
    ("buffer_size", 10_000_000),
];

/// Refuses a config whose sizes would not fit in memory (see [`SIZE_LIMITS`]), naming the
/// field.
pub fn check_sizes<C: Serialize>(cfg: &C) -> Result<()> {
    let v = serde_json::to_value(cfg).map_err(|e| TrainerError::Config(e.to_string()))?;
    check_value(&v, "")
}

fn check_value(v: &serde_json::Value, at: &str) -> Result<()> {
    let Some(o) = v.as_object() else {
        return Ok(());
    };
    for (k, x) in o {
        let field = if at.is_empty() {
            k.clone()
        } else {
            format!("{at}.{k}")
        };
        if let Some((_, max)) = SIZE_LIMITS.iter().find(|(f, _)| k.contains(f)) {
            let nums: Vec<u64> = match x {
                serde_json::Value::Array(a) => a.iter().filter_map(|n| n.as_u64()).collect(),
                n => n.as_u64().into_iter().collect(),
            };
            if let Some(n) = nums.iter().find(|&&n| n > *max) {
                return Err(TrainerError::Config(format!(
                    "`{field}` = {n} is larger than this trainer allows ({max})"
                )));
            }
        }
        check_value(x, &field)?;
    }
    Ok(())
}

/// Budget fields that may be raised when a run is resumed (to train longer).
const BUDGET_FIELDS: [&str; 2] = ["total_frames", "total_steps"];

/// `Some(message)` when the stored config `have` differs from `cfg` in anything but a budget
/// field; the message names the first differing field and both values.
///
/// The stored config is read back through `C` first, so a key added after the folder was
/// written takes the value its field declares for old folders (e.g. `collision_cost` reads 0
/// in a folder trained before it existed) instead of counting as a difference.
pub fn mismatch<C: Serialize + DeserializeOwned>(
    cfg: &C,
    have: &serde_json::Value,
    path: &Path,
) -> Result<Option<String>> {
    let mut want = as_json(cfg, path)?;
    let mut have = match serde_json::from_value::<C>(have.clone()) {
        Ok(read) => as_json(&read, path)?,
        Err(_) => have.clone(),
    };
    for v in [&mut want, &mut have] {
        strip_budget(v);
    }
    Ok(first_difference(&want, &have, "").map(|field| {
        let at = |v: &serde_json::Value| {
            v.pointer(&pointer(&field))
                .cloned()
                .unwrap_or(serde_json::Value::Null)
        };
        format!(
            "the run folder was started with a different configuration (field `{field}`: \
             stored {}, now {}); use a new --out folder (or the same settings) to resume",
            at(&have),
            at(&want)
        )
    }))
}

/// Removes the budget fields at the top level and one level down (`ppo.total_frames`).
fn strip_budget(v: &mut serde_json::Value) {
    if let Some(o) = v.as_object_mut() {
        for f in BUDGET_FIELDS {
            o.remove(f);
        }
        for (_, inner) in o.iter_mut() {
            if let Some(io) = inner.as_object_mut() {
                for f in BUDGET_FIELDS {
                    io.remove(f);
                }
            }
        }
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merge_is_deep_and_replaces_leaves() {
        let mut base = serde_json::json!({"a": {"b": 1, "c": 2}, "d": [1, 2]});
        merge(&mut base, serde_json::json!({"a": {"c": 3}, "d": [9]}));
        assert_eq!(base, serde_json::json!({"a": {"b": 1, "c": 3}, "d": [9]}));
    }

    #[test]
    fn arrays_and_scalars_are_refused_as_configs() {
        let e = overlay(
            &serde_json::json!({}),
            serde_json::json!([1]),
            Path::new("c.json"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("c.json") && e.contains("an array"), "{e}");
    }
}
