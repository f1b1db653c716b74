//! `gmah-train experiment trash` end to end at a tiny budget: every file is written, every method
//! has finite figures that match `gmah-train eval`, a second run trains nothing, and bad
//! arguments are refused with a message naming them.

use std::path::{Path, PathBuf};
use std::process::Command;

fn exe() -> &'static str {
    env!("CARGO_BIN_EXE_gmah-train")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("gmah-trash-exp-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn experiment(out: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec![
        "experiment",
        "trash",
        "--steps",
        "3000",
        "--mix-steps",
        "1000",
        "--low-steps",
        "3000",
        "--seeds",
        "2",
        "--eval-episodes",
        "2",
        "--jobs",
        "2",
        "--out",
    ];
    args.push(out.to_str().expect("utf-8 temp path"));
    args.extend(extra);
    Command::new(exe()).args(&args).output().expect("runs")
}

fn text(o: &std::process::Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// The `meta.json` bytes of every run folder (they change whenever a run trains).
fn metas(out: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut v = Vec::new();
    for seed in ["seed1", "seed2"] {
        for run in [
            "gmah/low",
            "gmah/high",
            "gmah/mix",
            "mappo",
            "qmix",
            "coma",
            "ippo",
        ] {
            let p = out.join(seed).join(run).join("meta.json");
            let bytes = std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            v.push((p, bytes));
        }
    }
    v
}

#[test]
fn tiny_experiment_writes_everything_and_resumes_without_training() {
    let out = tmp("full");
    let o = experiment(&out, &[]);
    assert!(o.status.success(), "{}", text(&o));
    for f in [
        "curves.csv",
        "curves.png",
        "summary.json",
        "summary.md",
        "experiment.json",
        "gmah_config.json",
        "gmah_episode.png",
        "gmah_episode/step_000.png",
        "seed1/gmah/train.log",
        "seed2/qmix/train.log",
    ] {
        assert!(out.join(f).is_file(), "{f} missing\n{}", text(&o));
    }
    for m in ["gmah", "mappo"] {
        for a in 0..3 {
            let f = format!("heatmap_{m}_agent{a}.png");
            assert!(out.join(&f).is_file(), "{f} missing");
        }
    }
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let methods = s["methods"].as_array().unwrap();
    let names: Vec<&str> = methods
        .iter()
        .map(|m| m["method"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "gmah",
            "gmah-nomix",
            "gmah-notrigger",
            "gmah-noher",
            "mappo",
            "qmix",
            "coma",
            "ippo",
            "mappo-features",
            "ippo-features",
            "coma-features",
            "qmix-features",
            "mappo-epymarl",
            "qmix-epymarl",
            "scripted",
            "random"
        ]
    );
    for m in methods {
        for k in [
            "team_return",
            "trash_delivered",
            "full_clear_rate",
            "collisions",
            "episode_length",
        ] {
            assert!(
                m[k]["mean"].as_f64().is_some_and(f64::is_finite),
                "{m}: {k}"
            );
            assert!(
                m[k]["ci95"].as_f64().is_some_and(f64::is_finite),
                "{m}: {k}"
            );
        }
        let trained = !["scripted", "random"].contains(&m["method"].as_str().unwrap());
        assert_eq!(m["n_seeds"], if trained { 2 } else { 1 }, "{m}");
        if trained {
            assert!(m["steps_per_s"]["mean"].as_f64().unwrap() > 0.0, "{m}");
        }
    }
    let labels: Vec<(&str, &str)> = methods
        .iter()
        .map(|m| {
            (
                m["encoding"].as_str().unwrap(),
                m["budget"].as_str().unwrap(),
            )
        })
        .collect();
    assert_eq!(labels[0], ("features", "paper"));
    assert_eq!(labels[4], ("raw", "paper"), "mappo");
    assert_eq!(labels[8], ("features", "paper"), "mappo-features");
    assert_eq!(labels[10], ("features", "paper"), "coma-features");
    assert_eq!(labels[11], ("features", "paper"), "qmix-features");
    assert_eq!(labels[15], ("-", "-"), "random");
    let gmah = &methods[0];
    // High 2000 -> one 2048-step update; mix 1000 -> one 1024-step round.
    assert_eq!(gmah["env_steps"], 3072.0, "{gmah}");
    assert_eq!(methods[1]["env_steps"], 2048.0);
    assert_eq!(
        s["gmah_pretraining"]["low_steps"],
        serde_json::json!([4096, 4096])
    );
    assert!(s["config"]["command"]
        .as_str()
        .unwrap()
        .contains("--steps 3000"));
    // The figures are `gmah-train eval`'s.
    for (run, idx) in [("seed2/gmah", 0), ("seed2/gmah/high", 1), ("seed2/coma", 6)] {
        let e = Command::new(exe())
            .args(["eval", "--run"])
            .arg(out.join(run))
            .args(["--episodes", "2", "--json"])
            .output()
            .unwrap();
        assert!(e.status.success(), "{}", text(&e));
        let r: serde_json::Value = serde_json::from_slice(&e.stdout).unwrap();
        assert_eq!(
            r["team_return"], methods[idx]["per_seed"][1]["eval"]["team_return"],
            "{run}"
        );
    }
    // rliable's statistics: every trained row, scores normalised by the two references, and
    // P(GMAH > Y) for the five others.
    for f in ["iqm.png", "profiles.png", "improvement.png"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let st = &s["statistics"];
    let sm = st["methods"].as_array().unwrap();
    assert_eq!(sm.len(), 14, "{st}");
    let (lo, hi) = (
        st["random_return"].as_f64().unwrap(),
        st["scripted_return"].as_f64().unwrap(),
    );
    assert_eq!(lo, methods[15]["team_return"]["mean"].as_f64().unwrap());
    assert_eq!(hi, methods[14]["team_return"]["mean"].as_f64().unwrap());
    for (m, row) in sm.iter().zip(methods) {
        assert_eq!(m["method"], row["method"]);
        for (k, score) in m["scores"].as_array().unwrap().iter().enumerate() {
            let r = row["per_seed"][k]["eval"]["team_return"].as_f64().unwrap();
            assert!((score.as_f64().unwrap() - (r - lo) / (hi - lo)).abs() < 1e-12);
        }
        let iqm = &m["aggregates"]["iqm"];
        assert!(iqm["lower"].as_f64() <= iqm["point"].as_f64(), "{m}");
        assert!(iqm["point"].as_f64() <= iqm["upper"].as_f64(), "{m}");
    }
    let poi = st["probability_of_improvement"].as_array().unwrap();
    assert_eq!(poi.len(), 13);
    assert!(poi.iter().all(|p| p["x"] == "gmah" && p["y"] != "gmah"));
    assert!(std::fs::read_to_string(out.join("summary.md"))
        .unwrap()
        .contains("## Statistics (rliable)"));

    // curves.csv: the 100-point grid for each trained method.
    let csv = std::fs::read_to_string(out.join("curves.csv")).unwrap();
    assert!(csv.starts_with("method,global_step,mean,ci95_lo,ci95_hi,n_seeds\n"));
    assert_eq!(csv.lines().count(), 1 + 14 * 100);

    // The ablations train with their one change, the EPyMARL rows with EPyMARL's settings.
    let config = |run: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(out.join(run).join("config.json")).unwrap())
            .unwrap()
    };
    assert_eq!(
        config("seed1/gmah-notrigger/high")["scheduler"]["adaptive"],
        false
    );
    assert_eq!(config("seed1/gmah/high")["scheduler"]["adaptive"], true);
    assert_eq!(config("seed1/gmah-noher/low")["her"], false);
    assert_eq!(config("seed1/gmah/low")["her"], true);
    assert_eq!(config("seed1/qmix-epymarl")["epsilon_anneal_steps"], 50_000);
    assert_eq!(config("seed1/qmix")["epsilon_anneal_steps"], 200_000);
    assert_eq!(
        config("seed1/mappo-epymarl")["ent_coef"].as_f64(),
        Some(0.01)
    );
    let last_mappo = csv.lines().rfind(|l| l.starts_with("mappo,")).unwrap();
    assert!(
        last_mappo.starts_with("mappo,3000,") && last_mappo.ends_with(",2"),
        "{last_mappo}"
    );

    // Again: everything is complete, nothing trains, the files are rewritten.
    let before = metas(&out);
    std::fs::remove_file(out.join("summary.json")).unwrap();
    let o = experiment(&out, &[]);
    assert!(o.status.success(), "{}", text(&o));
    let t = text(&o);
    assert_eq!(t.matches("(complete)").count(), 26, "{t}");
    let d = experiment(&out, &["--dry-run"]);
    assert!(d.status.success(), "{}", text(&d));
    assert!(text(&d).contains("0 runs, ~0 min"), "{}", text(&d));
    assert!(!t.contains("start "), "{t}");
    assert_eq!(metas(&out), before);
    assert!(out.join("summary.json").is_file());
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn bad_arguments_are_refused_by_name() {
    let out = tmp("bad");
    let o = experiment(&out, &["--methods", "gmah,qmx"]);
    assert!(!o.status.success());
    assert!(text(&o).contains("unknown method `qmx`"), "{}", text(&o));
    let o = Command::new(exe())
        .args([
            "experiment",
            "trash",
            "--steps",
            "500",
            "--mix-steps",
            "1000",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(text(&o).contains("--steps 500 must exceed"), "{}", text(&o));
    assert!(!out.exists(), "nothing is written for bad arguments");
}
