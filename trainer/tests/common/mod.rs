//! Helpers shared by the trainer's integration tests: temp run folders and DoorKey evaluation.

#![allow(dead_code)]

use std::path::PathBuf;

use gmah_env::doorkey::{DoorKey, DoorKeyConfig};
use gmah_trainer::core::rng::rng_for;
use gmah_trainer::eval::{evaluate, report, Controller, EvalReport, RandomController};
use gmah_trainer::harness::RunOpts;

/// The learning columns of a run's metrics CSV: every column but `perf/steps_per_s` (the 10th;
/// wall-clock timing differs between otherwise identical runs).
pub fn learning_columns(dir: &std::path::Path) -> Vec<String> {
    std::fs::read_to_string(dir.join(gmah_trainer::checkpoint::METRICS_FILE))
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
