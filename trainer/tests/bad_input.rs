//! Absurd or damaged input to `gmah-train` gets a clear error naming what was wrong and a
//! non-zero exit, never a panic, an abort or a silent default: non-finite weights, a normaliser
//! of the wrong length, a truncated or mismatching `config.json`, a config that is not an
//! object, sizes that cannot be allocated, zero episodes or frames.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/v1")
        .join(name)
}

fn copy_of(name: &str) -> PathBuf {
    let d = common::tmp(&format!("bad-{name}"));
    common::copy_dir(&fixture(name), &d);
    d
}

/// Runs `gmah-train args`; returns (exit code, stderr).
fn run(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_gmah-train"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn eval(dir: &Path) -> (i32, String) {
    run(&["eval", "--episodes", "1", "--run", dir.to_str().unwrap()])
}

fn edit_json(path: &Path, f: impl FnOnce(&mut serde_json::Value)) {
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(path, serde_json::to_vec(&v).unwrap()).unwrap();
}

#[test]
fn damaged_run_folders_are_refused_by_eval() {
    // A NaN weight.
    let d = copy_of("ppo");
    let model = d.join("model.safetensors");
    let (mut t, md) = gmah_trainer::harness::checkpoint::load_tensors(&model).unwrap();
    let w = t["actor.0.weight"].clone();
    let mut v = w.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    v[3] = f32::NAN;
    t.insert(
        "actor.0.weight".into(),
        candle_core::Tensor::from_vec(v, w.shape(), &candle_core::Device::Cpu).unwrap(),
    );
    // Written without the loader's check, as a damaged file would be.
    gmah_trainer::harness::checkpoint::save_tensors(&model, &t, md).unwrap();
    let (code, e) = eval(&d);
    assert!(
        code != 0 && e.contains("actor.0.weight") && e.contains("non-finite"),
        "{e}"
    );

    // A normaliser of the wrong length.
    let d = copy_of("ppo");
    edit_json(&d.join("meta.json"), |m| {
        m["obs_norm"]["mean"].as_array_mut().unwrap().pop();
    });
    let (code, e) = eval(&d);
    assert!(
        code != 0 && e.contains("obs_norm") && e.contains("meta.json"),
        "{e}"
    );

    // A truncated config.json.
    let d = copy_of("mappo");
    let c = d.join("config.json");
    let text = std::fs::read(&c).unwrap();
    std::fs::write(&c, &text[..text.len() / 2]).unwrap();
    let (code, e) = eval(&d);
    assert!(code != 0 && e.contains("config.json"), "{e}");

    // A config.json naming another grid than the one trained on.
    let d = copy_of("mappo");
    edit_json(&d.join("config.json"), |c| {
        c["env"]["rows"] = 12.into();
        c["env"]["cols"] = 12.into();
    });
    let (code, e) = eval(&d);
    assert!(
        code != 0 && e.contains("config.json") && e.contains("env"),
        "{e}"
    );
}

#[test]
fn absurd_commands_are_refused_before_anything_is_written() {
    let dir = common::tmp("bad-cmd");
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("c.json");
    let out = dir.join("run");
    let out_s = out.to_str().unwrap();

    std::fs::write(&cfg, "[1, 2]").unwrap();
    let (code, e) = run(&[
        "doorkey",
        "ppo",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        out_s,
    ]);
    assert!(
        code != 0 && e.contains("JSON object") && e.contains("an array"),
        "{e}"
    );

    std::fs::write(&cfg, r#"{"hidden": [100000000000, 64]}"#).unwrap();
    let (code, e) = run(&[
        "doorkey",
        "ppo",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        out_s,
    ]);
    assert!(code != 0 && e.contains("hidden"), "{e}");
    assert!(
        !out.join("config.json").exists(),
        "a refused run wrote its folder"
    );

    std::fs::write(&cfg, r#"{"n_envs": 1000000000}"#).unwrap();
    let (code, e) = run(&[
        "trash",
        "mappo",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        out_s,
    ]);
    assert!(code != 0 && e.contains("n_envs"), "{e}");

    let (code, e) = run(&["doorkey", "ppo", "--frames", "0", "--out", out_s]);
    assert!(code != 0 && e.contains("--frames"), "{e}");
    let (code, e) = run(&["trash", "qmix", "--steps", "0", "--out", out_s]);
    assert!(code != 0 && e.contains("--steps"), "{e}");
    let (code, e) = run(&[
        "eval",
        "--episodes",
        "0",
        "--run",
        fixture("ppo").to_str().unwrap(),
    ]);
    assert!(code != 0 && e.contains("--episodes"), "{e}");
    let _ = std::fs::remove_dir_all(dir);
}
