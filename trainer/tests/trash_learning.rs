//! Small-budget learning on Trash-Grid: a tiny GMAH pipeline (low + high + mix) must beat a
//! random team clearly (its stages' exact resume is in the table of `resume.rs`).

use std::path::PathBuf;

use gmah_trainer::envs::trash::eval::{eval_random, report};
use gmah_trainer::gmah::trash::deploy::{Pipeline, TeamEvaluator};
use gmah_trainer::gmah::trash::pipeline::{run, Stage, TrashConfig};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("gmah-trash-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn tiny_pipeline_beats_random() {
    let mut cfg = TrashConfig::default().with_seed(3);
    cfg.low.ppo.total_frames = 80_000;
    cfg.low.ppo.n_envs = 8;
    cfg.high.ppo.total_frames = 10_000;
    cfg.high.ppo.n_envs = 8;
    cfg.high.trigger.pretrain_frames = 2_048;
    cfg.mix.total_frames = 3_000;
    cfg.mix.mixer_only_updates = 100;
    cfg.mix.eval_episodes = 5;
    let dir = tmp("tiny");
    let done = run(&cfg, Stage::All, &dir, true).unwrap();
    assert_eq!(done.len(), 3);
    assert!(done.iter().all(|s| s.summary.finished));
    // summary.json: each stage's wall time and their sum (issue 18's interface).
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    let stages = summary["stages"].as_array().unwrap();
    assert_eq!(stages.len(), 3);
    let sum: f64 = stages
        .iter()
        .map(|s| s["wall_time_s"].as_f64().unwrap())
        .sum();
    assert!(sum > 0.0 && (summary["wall_time_s"].as_f64().unwrap() - sum).abs() < 1e-9);
    assert_eq!(stages[0]["stage"], "low");
    assert_eq!(stages[0]["global_step"], done[0].summary.global_step);
    let p = Pipeline::load(&dir).unwrap();
    assert_eq!(p.stage, "mix");
    let eps = TeamEvaluator::new(&p, p.default_mode(1))
        .evaluate(30, 99)
        .unwrap();
    let gmah = report("gmah", 99, &eps);
    let rnd = eval_random(&cfg.env, 30, 99).unwrap();
    println!("{}\n{}", gmah.line(), rnd.line());
    assert!(
        gmah.trash_delivered > rnd.trash_delivered + 3.0,
        "{} vs {}",
        gmah.line(),
        rnd.line()
    );
    // With collisions priced in the low level's reward (issue 13), the team return beats a
    // random team's too (measured at this budget: 3.52 against -4.43, 13.7 collisions per
    // episode against 5.9).
    assert!(
        gmah.team_return > rnd.team_return + 3.0,
        "{} vs {}",
        gmah.line(),
        rnd.line()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn contest_features_refuse_a_capacity_other_than_the_envs() {
    let mut cfg = TrashConfig::default();
    cfg.env.capacity = 2;
    cfg.low.ppo.total_frames = 1_000;
    let dir = tmp("contest-capacity");
    let err = run(&cfg, Stage::Low, &dir, true).unwrap_err().to_string();
    assert!(
        err.contains("contest.capacity is 3") && err.contains("capacity is 2"),
        "{err}"
    );
    // Turned off (`"contest": null` in a --config), the same environment trains.
    cfg.low.contest = None;
    cfg.low.ppo.n_envs = 2;
    let done = run(&cfg, Stage::Low, &dir, true).unwrap();
    assert!(done[0].summary.finished);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn train_spawn_moves_the_low_levels_layouts_and_refuses_a_block_too_small() {
    use gmah_trainer::gmah::trash::low::SpawnBlock;
    let mut cfg = TrashConfig::default();
    // One cell cannot hold 10 trash: refused before training, naming the option.
    cfg.low.train_spawn = Some(SpawnBlock {
        rows: [0, 0],
        cols: [9, 9],
        envs: None,
    });
    let dir = tmp("train-spawn");
    let err = run(&cfg, Stage::Low, &dir, true).unwrap_err().to_string();
    assert!(err.contains("low.train_spawn"), "{err}");
    // The whole grid: the training env gets the block, the pipeline's env keeps its own.
    cfg.low.train_spawn = Some(SpawnBlock {
        rows: [0, 9],
        cols: [0, 9],
        envs: None,
    });
    let train_env = cfg.low.training_env(&cfg.env).unwrap();
    assert_eq!(
        (train_env.spawn_rows, train_env.spawn_cols),
        ([0, 9], [0, 9])
    );
    assert_eq!(cfg.env.spawn_rows, [3, 7]);
    cfg.low.ppo.total_frames = 1_000;
    cfg.low.ppo.n_envs = 2;
    let done = run(&cfg, Stage::Low, &dir, true).unwrap();
    assert!(done[0].summary.finished);
    let _ = std::fs::remove_dir_all(&dir);
}
