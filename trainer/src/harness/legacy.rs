//! Reading run folders written before the shared harness (`meta.json` without `format`, i.e.
//! format 0): their conventions are rewritten into today's on load, in this one place, so the
//! rest of the code knows only the current key convention (see [`super::state`]).
//!
//! What format 0 did differently:
//! - Adam step counts: `meta.optimizer_step` (PPO, A2C, DoorKey GMAH), `extra.optimizer_steps`
//!   (Trash-Grid GMAH, MARL baselines), or `extra.opt_mix_step` + `extra.opt_high_steps` (the
//!   mixer, whose `meta.optimizer_step` counted gradient steps: now `extra.grad_steps`).
//! - The mixer kept its target networks and optimisers in `optimizer.safetensors` under
//!   `target/`, `opt_mix/` and `opt_high/`; now targets are `target.<key>` in the model file and
//!   moments sit under their parameter's key.
//! - The MARL baselines kept their own state under `extra.algo`; now it is `extra.<key>`.
//! - Only the DoorKey and Trash-Grid GMAH trainers stored `extra.timing`; a missing one reads as
//!   zero (it is a wall-clock diagnostic, not training state).

use std::collections::HashMap;

use candle_core::Tensor;

use crate::harness::checkpoint::Meta;
use crate::harness::logger::Timing;

/// The format this code writes.
pub const FORMAT: u32 = 1;

/// Name the mixer's algorithm has in `meta.json`.
const MIX: &str = "gmah-trash-mix";

/// Rewrites a format-0 `meta.json` into the current convention (a no-op on current ones).
pub fn upgrade_meta(meta: &mut Meta) {
    if meta.format >= FORMAT {
        return;
    }
    if !meta.extra.is_object() {
        meta.extra = serde_json::json!({});
    }
    let x = meta.extra.as_object_mut().expect("made an object above");
    if let Some(serde_json::Value::Object(algo)) = x.remove("algo") {
        x.extend(algo);
    }
    if !x.contains_key("optimizer_steps") {
        if meta.algorithm == MIX {
            let mut steps = vec![x.get("opt_mix_step").cloned().unwrap_or_default()];
            if let Some(serde_json::Value::Array(high)) = x.get("opt_high_steps") {
                steps.extend(high.iter().cloned());
            }
            x.insert("optimizer_steps".into(), serde_json::Value::Array(steps));
            x.insert("grad_steps".into(), meta.optimizer_step.unwrap_or(0).into());
        } else if let Some(s) = meta.optimizer_step {
            x.insert("optimizer_steps".into(), serde_json::json!([s]));
        }
    }
    x.remove("opt_mix_step");
    x.remove("opt_high_steps");
    x.entry("timing")
        .or_insert_with(|| serde_json::to_value(Timing::default()).unwrap_or_default());
    meta.optimizer_step = None;
    meta.format = FORMAT;
}

/// Moves a format-0 mixer checkpoint's targets and optimiser moments to their current keys
/// (`optim` keys `target/K` -> `model` `target.K`, `opt_mix/K` -> `K`, `opt_high/K` ->
/// `high/K`). Other folders keep their keys.
pub fn upgrade_tensors(model: &mut HashMap<String, Tensor>, optim: &mut HashMap<String, Tensor>) {
    if !optim.keys().any(|k| k.starts_with("opt_mix/")) {
        return;
    }
    let old = std::mem::take(optim);
    for (k, v) in old {
        if let Some(t) = k.strip_prefix("target/") {
            model.insert(format!("target.{t}"), v);
        } else if let Some(m) = k.strip_prefix("opt_mix/") {
            optim.insert(m.to_string(), v);
        } else if let Some(h) = k.strip_prefix("opt_high/") {
            optim.insert(format!("high/{h}"), v);
        } else {
            optim.insert(k, v);
        }
    }
}
