//! `--config` files are deep-merged over each command's defaults: a partial nested block
//! changes only the fields it names and keeps the algorithm's other defaults (before the one
//! loader, `doorkey low --config {"ppo":{"lr":..}}` reset the low level's clip 0.1, 10 epochs
//! and 32 minibatches to plain PPO's 0.2, 4 and 4). One check per algorithm, and one through
//! the `gmah-train` binary.

mod common;

use std::path::Path;

use gmah_trainer::harness::config::load;

fn write(name: &str, json: serde_json::Value) -> std::path::PathBuf {
    let p = std::env::temp_dir().join(format!("gmah-config-{name}-{}.json", std::process::id()));
    std::fs::write(&p, serde_json::to_vec(&json).unwrap()).unwrap();
    p
}

/// Loads `overlay` over `defaults`, and checks that the result equals `defaults` with `edit`
/// applied (so every field not named keeps its default).
fn check<C>(name: &str, defaults: C, overlay: serde_json::Value, edit: impl Fn(&mut C))
where
    C: serde::Serialize + serde::de::DeserializeOwned + PartialEq + std::fmt::Debug + Clone,
{
    let p = write(name, overlay);
    let got = load(Some(&p), defaults.clone()).unwrap();
    let mut want = defaults;
    edit(&mut want);
    assert_eq!(got, want, "{name}");
    let _ = std::fs::remove_file(p);
}

#[test]
fn a_partial_nested_config_keeps_every_other_default() {
    use gmah_trainer::algos::{a2c::A2cConfig, ppo::PpoConfig};
    use gmah_trainer::algos::{coma::ComaConfig, mappo::MappoConfig, qmix::QmixConfig};
    use gmah_trainer::gmah::doorkey::{high::HighConfig, low::LowConfig};
    use gmah_trainer::gmah::trash::pipeline::TrashConfig;
    check(
        "ppo",
        PpoConfig::default(),
        serde_json::json!({"lr": 3e-4}),
        |c| c.lr = 3e-4,
    );
    check(
        "a2c",
        A2cConfig::default(),
        serde_json::json!({"gamma": 0.9}),
        |c| c.gamma = 0.9,
    );
    check(
        "doorkey-low",
        LowConfig::default(),
        serde_json::json!({"ppo": {"lr": 3e-4}}),
        |c| c.ppo.lr = 3e-4,
    );
    let low = load(
        Some(&write(
            "doorkey-low-2",
            serde_json::json!({"ppo": {"lr": 3e-4}}),
        )),
        LowConfig::default(),
    )
    .unwrap();
    assert_eq!(
        (low.ppo.clip_coef, low.ppo.epochs, low.ppo.n_minibatches),
        (0.1, 10, 32),
        "SPEC §3.1's low-level PPO settings survive a partial `ppo` block"
    );
    check(
        "doorkey-high",
        HighConfig::default(),
        serde_json::json!({"trigger": {"epochs": 3}}),
        |c| c.trigger.epochs = 3,
    );
    check(
        "trash",
        TrashConfig::default(),
        serde_json::json!({"low": {"ppo": {"lr": 3e-4}}, "mix": {"lr": 1e-5}}),
        |c| {
            c.low.ppo.lr = 3e-4;
            c.mix.lr = 1e-5;
        },
    );
    check(
        "mappo",
        MappoConfig::default(),
        serde_json::json!({"env": {"max_steps": 64}}),
        |c| c.env.max_steps = 64,
    );
    check(
        "ippo",
        gmah_trainer::algos::ippo::default_config(),
        serde_json::json!({"env": {"max_steps": 64}}),
        |c| c.env.max_steps = 64,
    );
    check(
        "coma",
        ComaConfig::default(),
        serde_json::json!({"env": {"max_steps": 64}}),
        |c| c.env.max_steps = 64,
    );
    check(
        "qmix",
        QmixConfig::default(),
        serde_json::json!({"env": {"max_steps": 64}, "lr": 1e-3}),
        |c| {
            c.env.max_steps = 64;
            c.lr = 1e-3;
        },
    );
}

#[test]
fn unknown_fields_and_non_objects_are_refused_by_name() {
    let p = write(
        "unknown",
        serde_json::json!({"ppo": {"learning_rate": 1.0}}),
    );
    let e = load(
        Some(&p),
        gmah_trainer::gmah::doorkey::low::LowConfig::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("learning_rate") && e.contains(&*p.to_string_lossy()),
        "{e}"
    );
    let p = write("array", serde_json::json!([1, 2]));
    let e = load(Some(&p), gmah_trainer::algos::ppo::PpoConfig::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("JSON object") && e.contains("an array"), "{e}");
}

#[test]
fn the_cli_writes_the_merged_config() {
    let cfg = write(
        "cli-low",
        serde_json::json!({"ppo": {"lr": 3e-4, "n_envs": 2}}),
    );
    let out = common::tmp("config-cli-low");
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_gmah-train"))
        .args([
            "doorkey",
            "low",
            "--quiet",
            "--frames",
            "256",
            "--max-steps",
            "64",
        ])
        .arg("--config")
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let written: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(Path::new(&out).join("config.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(written["ppo"]["lr"], 3e-4);
    assert_eq!(written["ppo"]["clip_coef"], 0.1);
    assert_eq!(written["ppo"]["epochs"], 10);
    assert_eq!(written["ppo"]["n_minibatches"], 32);
    let _ = std::fs::remove_dir_all(out);
}
