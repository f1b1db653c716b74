//! Fuzz-style checks of the trainer's file parsers: `--config` files, `meta.json`,
//! `config.json` and safetensors headers, from generated inputs (random bytes, truncations,
//! byte flips and JSON value swaps of real files). Every input must give `Ok` or a clear
//! error, never a panic or an abort; sizes read from a file are bounded by the file.

mod common;

use common::copy_dir;

use std::path::Path;

use gmah_trainer::harness::checkpoint::{load_tensors, RunDir, META_FILE, MODEL_FILE};
use gmah_trainer::harness::config;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A mutation of `good`: truncated, a few bytes flipped, bytes inserted, or pure noise.
fn mutate(good: &[u8], rng: &mut ChaCha8Rng) -> Vec<u8> {
    let mut b = good.to_vec();
    match rng.gen_range(0..5) {
        0 => b.truncate(rng.gen_range(0..=good.len())),
        1 => {
            for _ in 0..rng.gen_range(1..8) {
                if !b.is_empty() {
                    let i = rng.gen_range(0..b.len());
                    b[i] ^= 1 << rng.gen_range(0..8);
                }
            }
        }
        2 => {
            let i = rng.gen_range(0..=b.len());
            let junk: Vec<u8> = (0..rng.gen_range(1..16)).map(|_| rng.gen()).collect();
            b.splice(i..i, junk);
        }
        3 => b = (0..rng.gen_range(0..64)).map(|_| rng.gen()).collect(),
        _ => {
            // The 8-byte length prefix of a safetensors file set to something huge or odd.
            if b.len() >= 8 {
                let v: u64 = match rng.gen_range(0..3) {
                    0 => u64::MAX,
                    1 => rng.gen_range(0..(b.len() as u64 * 2 + 1)),
                    _ => 1 << rng.gen_range(20..63),
                };
                b[..8].copy_from_slice(&v.to_le_bytes());
            }
        }
    }
    b
}

/// JSON values of every kind, nested a little.
fn json_value(rng: &mut ChaCha8Rng, depth: u32) -> serde_json::Value {
    use serde_json::json;
    match rng.gen_range(0..if depth > 2 { 5 } else { 7 }) {
        0 => json!(null),
        1 => json!(rng.gen::<bool>()),
        2 => json!(rng.gen_range(-1e12f64..1e12)),
        3 => json!(rng.gen::<u64>()),
        4 => json!("x".repeat(rng.gen_range(0..5))),
        5 => serde_json::Value::Array(
            (0..rng.gen_range(0..4))
                .map(|_| json_value(rng, depth + 1))
                .collect(),
        ),
        _ => {
            let keys = [
                "lr",
                "ppo",
                "hidden",
                "n_envs",
                "env",
                "max_steps",
                "epochs",
                "seed",
                "zz",
            ];
            let mut m = serde_json::Map::new();
            for _ in 0..rng.gen_range(0..4) {
                m.insert(
                    keys[rng.gen_range(0..keys.len())].into(),
                    json_value(rng, depth + 1),
                );
            }
            serde_json::Value::Object(m)
        }
    }
}

/// Replaces a random leaf of `v` with a random value.
fn swap_leaf(v: &mut serde_json::Value, rng: &mut ChaCha8Rng) {
    match v {
        serde_json::Value::Object(m) if !m.is_empty() && rng.gen_bool(0.7) => {
            let k = m.keys().nth(rng.gen_range(0..m.len())).unwrap().clone();
            swap_leaf(m.get_mut(&k).unwrap(), rng);
        }
        serde_json::Value::Array(a) if !a.is_empty() && rng.gen_bool(0.7) => {
            let i = rng.gen_range(0..a.len());
            swap_leaf(&mut a[i], rng);
        }
        other => *other = json_value(rng, 0),
    }
}

#[test]
fn config_files_never_panic() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let dir = common::tmp("fuzz-config");
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("c.json");
    let good =
        serde_json::to_vec(&serde_json::json!({"ppo": {"lr": 3e-4, "hidden": [64, 64]}})).unwrap();
    for _ in 0..2000 {
        let bytes = if rng.gen_bool(0.5) {
            mutate(&good, &mut rng)
        } else {
            serde_json::to_vec(&json_value(&mut rng, 0)).unwrap()
        };
        std::fs::write(&p, &bytes).unwrap();
        let low = config::load(
            Some(&p),
            gmah_trainer::gmah::doorkey::low::LowConfig::default(),
        );
        let trash = config::load(
            Some(&p),
            gmah_trainer::gmah::trash::pipeline::TrashConfig::default(),
        );
        let qmix = config::load(Some(&p), gmah_trainer::algos::qmix::QmixConfig::default());
        // Whatever loads must also pass (or be refused by) the size check, without panicking.
        if let Ok(c) = low {
            let _ = config::check_sizes(&c);
        }
        if let Ok(c) = trash {
            let _ = config::check_sizes(&c);
        }
        if let Ok(c) = qmix {
            let _ = config::check_sizes(&c);
        }
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn meta_and_safetensors_files_never_panic() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/v1/ppo");
    let good_meta = std::fs::read(src.join(META_FILE)).unwrap();
    let good_model = std::fs::read(src.join(MODEL_FILE)).unwrap();
    let meta_json: serde_json::Value = serde_json::from_slice(&good_meta).unwrap();
    let dir = common::tmp("fuzz-meta");
    for i in 0..400 {
        let _ = std::fs::remove_dir_all(&dir);
        copy_dir(&src, &dir);
        let meta = if i % 2 == 0 {
            mutate(&good_meta, &mut rng)
        } else {
            let mut v = meta_json.clone();
            swap_leaf(&mut v, &mut rng);
            serde_json::to_vec(&v).unwrap()
        };
        std::fs::write(dir.join(META_FILE), meta).unwrap();
        if i % 3 == 0 {
            std::fs::write(dir.join(MODEL_FILE), mutate(&good_model, &mut rng)).unwrap();
        }
        // Reading the folder the ways the commands do: meta, tensors, the flat policy.
        if let Ok(run) = RunDir::open(&dir) {
            let _ = run.meta();
            let _ = gmah_trainer::algos::ppo::load_flat_policy(&run);
        }
        let _ = load_tensors(&dir.join(MODEL_FILE));
        let _ = gmah_trainer::registry::recognise(&dir);
    }
    let _ = std::fs::remove_dir_all(dir);
}
