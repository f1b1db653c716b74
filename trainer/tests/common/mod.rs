//! Helpers shared by the trainer's integration tests: temp run folders, copies of fixture
//! folders, the tiny MARL configs, and DoorKey evaluation.

#![allow(dead_code)]

use std::path::{Path, PathBuf};

use gmah_env::trash_grid::TrashGridConfig;
use gmah_trainer::algos::mappo::MappoConfig;
use gmah_trainer::algos::qmix::QmixConfig;

use gmah_env::doorkey::{DoorKey, DoorKeyConfig};
use gmah_trainer::core::rng::rng_for;
use gmah_trainer::envs::doorkey::eval::{
    evaluate, report, Controller, EvalReport, RandomController,
};
use gmah_trainer::harness::RunOpts;

/// The learning columns of a run's metrics CSV: every column but `perf/steps_per_s` (the 10th;
/// wall-clock timing differs between otherwise identical runs).
pub fn learning_columns(dir: &std::path::Path) -> Vec<String> {
    std::fs::read_to_string(dir.join(gmah_trainer::harness::checkpoint::METRICS_FILE))
        .unwrap()
        .lines()
        .map(|l| {
            let mut c: Vec<&str> = l.split(',').collect();
            c.remove(9);
            c.join(",")
        })
        .collect()
}

pub fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("gmah-trainer-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

pub fn opts(max_steps: u32) -> RunOpts {
    RunOpts {
        quiet: true,
        stop_after_updates: None,
        label: String::new(),
        env_config: serde_json::to_value(DoorKeyConfig {
            max_steps,
            ..Default::default()
        })
        .unwrap(),
    }
}

pub fn env(max_steps: u32) -> DoorKey {
    DoorKey::new(DoorKeyConfig {
        max_steps,
        ..Default::default()
    })
    .unwrap()
}

pub fn eval_with<C: Controller<DoorKey>>(
    ctrl: &mut C,
    max_steps: u32,
    episodes: usize,
) -> EvalReport {
    let mut e = env(max_steps);
    let (r, l, s) = evaluate(&mut e, ctrl, episodes, 4242).unwrap();
    report("test", "test", false, &r, &l, &s)
}

pub fn random_baseline(max_steps: u32, episodes: usize) -> EvalReport {
    let mut c = RandomController {
        rng: rng_for(7, 7),
        n_actions: 7,
    };
    eval_with(&mut c, max_steps, episodes)
}

/// A copy of the folder `src` (recursively) at `dst`: tests must not write into fixtures.
pub fn copy_dir(src: &Path, dst: &Path) {
    std::fs::create_dir_all(dst).unwrap();
    for e in std::fs::read_dir(src).unwrap() {
        let e = e.unwrap();
        let to = dst.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &to);
        } else {
            std::fs::copy(e.path(), to).unwrap();
        }
    }
}

/// Short Trash-Grid episodes (T = 16), so episodes end, reset and fill the statistics window
/// within a few updates.
pub fn tenv() -> TrashGridConfig {
    TrashGridConfig {
        max_steps: 16,
        ..TrashGridConfig::default()
    }
}

pub fn small_mappo() -> MappoConfig {
    MappoConfig {
        env: tenv(),
        // 6 updates of 2 envs x 12 steps: checkpoints fall mid-episode (T = 16).
        total_steps: 6 * 2 * 12,
        n_envs: 2,
        n_steps: 12,
        hidden: vec![16],
        epochs: 2,
        minibatches: 2,
        anneal_lr: true,
        save_every: 1000,
        ..MappoConfig::default()
    }
}

pub fn small_qmix() -> QmixConfig {
    QmixConfig {
        env: tenv(),
        total_steps: 6 * 2 * 16,
        n_envs: 2,
        hidden: 16,
        mixing_embed: 8,
        hypernet_embed: 16,
        batch_size: 3,
        // The ring buffer wraps before the kill (4 episodes after 2 iterations, 6 at the kill).
        buffer_episodes: 5,
        epsilon_anneal_steps: 150,
        target_update_episodes: 4,
        save_every: 1000,
        ..QmixConfig::default()
    }
}
