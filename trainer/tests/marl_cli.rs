//! The MARL baselines' command-line paths: bad configs and reused folders of another run are
//! refused with a clear message, and a tiny run of every algorithm is evaluable with the
//! Trash-Grid keys.

use gmah_trainer::algos::marl::policy::{eval_run, MarlAlgo};
use gmah_trainer::cli::marl::train;
use gmah_trainer::registry::{recognise, Family, Recognised};

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("gmah-marl-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn bad_configs_and_reused_folders_are_refused() {
    let d = tmp("bad");
    std::fs::create_dir_all(&d).unwrap();
    let cfg = d.join("c.json");
    std::fs::write(&cfg, r#"{"learning_rate_typo": 1.0}"#).unwrap();
    let e = format!(
        "{:#}",
        train(
            MarlAlgo::Mappo,
            Some(&cfg),
            Some(10),
            None,
            true,
            &d.join("r")
        )
        .unwrap_err()
    );
    assert!(
        e.contains("learning_rate_typo") && e.contains("c.json"),
        "{e}"
    );
    std::fs::write(&cfg, r#"{"critic": "global"}"#).unwrap();
    let e = format!(
        "{:#}",
        train(
            MarlAlgo::Ippo,
            Some(&cfg),
            Some(10),
            None,
            true,
            &d.join("r")
        )
        .unwrap_err()
    );
    assert!(e.contains("local"), "{e}");
    std::fs::write(&cfg, "[1, 2]").unwrap();
    let e = format!(
        "{:#}",
        train(
            MarlAlgo::Coma,
            Some(&cfg),
            Some(10),
            None,
            true,
            &d.join("r")
        )
        .unwrap_err()
    );
    assert!(e.contains("JSON object"), "{e}");

    // A finished folder given again returns its summary (resuming: see tests/marl_resume.rs);
    // another algorithm or seed in it is refused.
    let run = d.join("once");
    let first = train(MarlAlgo::Mappo, None, Some(10), None, true, &run).unwrap();
    let again = train(MarlAlgo::Mappo, None, Some(10), None, true, &run).unwrap();
    assert_eq!(
        (again.env_steps, again.updates),
        (first.env_steps, first.updates)
    );
    let e = format!(
        "{:#}",
        train(MarlAlgo::Coma, None, Some(10), None, true, &run).unwrap_err()
    );
    assert!(e.contains("mappo") && e.contains("coma"), "{e}");
    let e = format!(
        "{:#}",
        train(MarlAlgo::Mappo, None, Some(10), Some(2), true, &run).unwrap_err()
    );
    assert!(e.contains("`seed`"), "{e}");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn every_algorithm_trains_a_little_and_evaluates() {
    for algo in [
        MarlAlgo::Mappo,
        MarlAlgo::Ippo,
        MarlAlgo::Coma,
        MarlAlgo::Qmix,
    ] {
        let d = tmp(algo.name());
        let s = train(algo, None, Some(1024), Some(1), true, &d).unwrap();
        assert_eq!(s.algorithm, algo.name());
        assert!(s.env_steps >= 1024 && s.steps_per_s > 0.0);
        assert!(matches!(recognise(&d).unwrap(), Recognised::Run(a) if a.family == Family::Marl));
        for f in [
            "config.json",
            "meta.json",
            "model.safetensors",
            "metrics.csv",
            "team.csv",
        ] {
            assert!(d.join(f).is_file(), "{}: {f}", algo.name());
        }
        let r = eval_run(&d, 3, false, 9).unwrap();
        let j = serde_json::to_value(&r).unwrap();
        for k in [
            "team_return",
            "trash_delivered",
            "full_clear_rate",
            "episode_length",
            "collisions",
        ] {
            assert!(j.get(k).is_some(), "{k}");
        }
        assert_eq!(r.episodes, 3);
        // Same seed, same report (sampled policies draw from a seeded stream).
        assert_eq!(
            serde_json::to_value(eval_run(&d, 3, false, 9).unwrap()).unwrap(),
            j
        );
        let _ = std::fs::remove_dir_all(&d);
    }
}
