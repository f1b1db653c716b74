//! Small-budget learning and resume on Trash-Grid: a tiny GMAH pipeline (low + high + mix)
//! must beat a random team clearly, and a low-level run interrupted and resumed must end in
//! exactly the state of an uninterrupted one.

use std::path::PathBuf;

use gmah_trainer::checkpoint::load_tensors;
use gmah_trainer::harness::RunOpts;
use gmah_trainer::trash::deploy::{Pipeline, TeamEvaluator};
use gmah_trainer::trash::eval::{eval_random, report};
use gmah_trainer::trash::pipeline::{run, Stage, TrashConfig};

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
    // Team return is not asserted at this budget: the low level is trained on the intrinsic
    // reward only (SPEC §3.1), which does not price collisions, and an early low level still
    // bumps into trash often (measured: ~60 collisions per episode at 80k frames, ~20 for the
    // committed model); the delivered trash is the task's progress measure.
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn low_level_resume_is_exact() {
    let mut cfg = TrashConfig::default().with_seed(5);
    cfg.low.ppo.n_envs = 2;
    cfg.low.ppo.hidden = vec![16, 16];
    cfg.low.ppo.checkpoint_every = 100;
    let opts = |stop: u64| RunOpts {
        quiet: true,
        stop_after_updates: Some(stop),
        label: String::new(),
        env_config: serde_json::Value::Null,
    };
    let (a, b) = (tmp("resume-a"), tmp("resume-b"));
    gmah_trainer::trash::low::train(&cfg.low, &cfg.env, &a, &opts(3)).unwrap();
    gmah_trainer::trash::low::train(&cfg.low, &cfg.env, &b, &opts(1)).unwrap();
    let s = gmah_trainer::trash::low::train(&cfg.low, &cfg.env, &b, &opts(3)).unwrap();
    assert_eq!(s.updates, 3);
    // Compare tensors, not bytes: the safetensors metadata map has no fixed key order.
    let (ta, _) = load_tensors(&a.join("model.safetensors")).unwrap();
    let (tb, _) = load_tensors(&b.join("model.safetensors")).unwrap();
    assert_eq!(ta.len(), tb.len());
    for (name, x) in &ta {
        let y = &tb[name];
        let (x, y) = (
            x.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            y.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
        );
        assert!(
            x == y,
            "tensor {name}: resumed weights differ from the uninterrupted run"
        );
    }
    let (ja, jb): (serde_json::Value, serde_json::Value) = (
        serde_json::from_slice(&std::fs::read(a.join("meta.json")).unwrap()).unwrap(),
        serde_json::from_slice(&std::fs::read(b.join("meta.json")).unwrap()).unwrap(),
    );
    assert_eq!(ja["global_step"], jb["global_step"]);
    assert_eq!(ja["obs_norm"], jb["obs_norm"]);
    assert_eq!(ja["rng"], jb["rng"]);
    let _ = (std::fs::remove_dir_all(&a), std::fs::remove_dir_all(&b));
}
