//! Run folders written before the shared harness keep working: `gmah-train eval --json` prints
//! byte-identical reports for them and for the pipeline that was committed as
//! `checkpoints/gmah_trash` until issue 13 replaced it (now `fixtures/v1/gmah_trash_committed`;
//! the expected outputs were printed by commit d6d8eed's binary into `tests/fixtures/v1-eval/`),
//! an old mixer folder resumes and finishes, and an old folder missing a key is refused with
//! the file and the key named, never read with a silent default.

mod common;

use common::copy_dir;

use std::path::PathBuf;
use std::process::Command;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// `gmah-train eval --run <run> --episodes <n> --json`, run from the repository root (the
/// report names the run by the path it was given).
fn eval_json(run: &str, episodes: usize) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_gmah-train"))
        .current_dir(repo())
        .args([
            "eval",
            "--run",
            run,
            "--episodes",
            &episodes.to_string(),
            "--json",
        ])
        .output()
        .expect("gmah-train runs");
    assert!(
        out.status.success(),
        "eval {run}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn expected(name: &str) -> String {
    std::fs::read_to_string(repo().join("trainer/tests/fixtures/v1-eval").join(name)).unwrap()
}

#[test]
fn eval_reports_are_byte_identical_to_the_old_code() {
    assert_eq!(
        eval_json("trainer/tests/fixtures/v1/gmah_trash_committed", 100),
        expected("gmah_trash-100.json"),
        "the previously committed checkpoints/gmah_trash"
    );
    for name in ["ppo", "a2c", "gmah-high", "mappo", "ippo", "coma", "qmix"] {
        let run = format!("trainer/tests/fixtures/v1/{name}");
        assert_eq!(
            eval_json(&run, 5),
            expected(&format!("{name}.json")),
            "{run}"
        );
    }
    assert_eq!(
        eval_json("trainer/tests/fixtures/v1/trash/high", 5),
        expected("trash-high-finished.json"),
        "trash/high"
    );
}

#[test]
fn an_old_mixer_folder_resumes_finishes_and_evaluates() {
    let pipe = common::tmp("compat-mix");
    copy_dir(&repo().join("trainer/tests/fixtures/v1/trash"), &pipe);
    let cfg: gmah_trainer::gmah::trash::pipeline::TrashConfig = serde_json::from_str(
        &std::fs::read_to_string(repo().join("trainer/tests/fixtures/v1/trash-config.json"))
            .unwrap(),
    )
    .unwrap();
    let s = gmah_trainer::gmah::trash::mix::train(
        &cfg.mix,
        &cfg.env,
        &pipe,
        &pipe.join("mix"),
        &gmah_trainer::harness::RunOpts {
            quiet: true,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(s.finished && s.updates == 4, "{s:?}");
    let meta = gmah_trainer::harness::checkpoint::RunDir::open(&pipe.join("mix"))
        .unwrap()
        .meta()
        .unwrap();
    // The old gradient-step counter and both optimisers' steps carried over.
    let steps: Vec<u64> = serde_json::from_value(meta.extra["optimizer_steps"].clone()).unwrap();
    assert_eq!(steps.len(), 2, "{steps:?}");
    assert!(meta.extra["grad_steps"].as_u64().unwrap() > 0);
    let p = gmah_trainer::gmah::trash::deploy::Pipeline::load(&pipe).unwrap();
    assert_eq!(p.stage, "mix");
    let _ = std::fs::remove_dir_all(pipe);
}

#[test]
fn an_old_folder_missing_a_key_is_refused_naming_file_and_key() {
    let d = common::tmp("compat-missing");
    copy_dir(&repo().join("trainer/tests/fixtures/v1/gmah-low"), &d);
    let meta_path = d.join("meta.json");
    let mut meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&meta_path).unwrap()).unwrap();
    meta["extra"].as_object_mut().unwrap().remove("env_state");
    std::fs::write(&meta_path, serde_json::to_vec(&meta).unwrap()).unwrap();
    let cfg: gmah_trainer::gmah::doorkey::low::LowConfig =
        serde_json::from_str(&std::fs::read_to_string(d.join("config.json")).unwrap()).unwrap();
    let e = gmah_trainer::gmah::doorkey::low::train(
        &cfg,
        "doorkey",
        &gmah_trainer::envs::doorkey::factory(64),
        &d,
        &common::opts(64),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("meta.json") && e.contains("extra.env_state") && e.contains("missing"),
        "{e}"
    );
    // And an old PPO folder without its optimiser step.
    let p = common::tmp("compat-missing-ppo");
    copy_dir(&repo().join("trainer/tests/fixtures/v1/ppo"), &p);
    let mp = p.join("meta.json");
    let mut meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&mp).unwrap()).unwrap();
    meta.as_object_mut().unwrap().remove("optimizer_step");
    std::fs::write(&mp, serde_json::to_vec(&meta).unwrap()).unwrap();
    let cfg: gmah_trainer::algos::ppo::PpoConfig =
        serde_json::from_str(&std::fs::read_to_string(p.join("config.json")).unwrap()).unwrap();
    let e = gmah_trainer::algos::ppo::train(
        &cfg,
        "doorkey",
        &gmah_trainer::envs::doorkey::factory(64),
        &p,
        &common::opts(64),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("meta.json") && e.contains("extra.optimizer_steps"),
        "{e}"
    );
    let _ = (std::fs::remove_dir_all(d), std::fs::remove_dir_all(p));
}
