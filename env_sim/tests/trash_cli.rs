//! The `gmah-env trash ...` and `gmah-env bench` commands, run as the built binary: layouts,
//! JSON Lines replays (checked against the library), renders, and refusals of malformed input
//! with a clear message and a non-zero exit.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use gmah_env::trash_grid::{TrashGrid, TrashGridConfig, TrashLayout};
use gmah_env::ParallelEnv;
use serde_json::Value;

fn gmah_env(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gmah-env"))
        .args(args)
        .output()
        .expect("the gmah-env binary runs")
}

fn stdout(out: &Output) -> String {
    String::from_utf8(out.stdout.clone()).unwrap()
}

fn stderr(out: &Output) -> String {
    String::from_utf8(out.stderr.clone()).unwrap()
}

/// A fresh scratch directory for one test.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("gmah-env-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn write(dir: &Path, name: &str, text: &str) -> String {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path.to_str().unwrap().to_owned()
}

const LAYOUT: &str = r#"{"agents":[[8,6,3],[0,2,1],[0,4,1]],
  "trash":[[7,6,"small"],[3,1,"small"],[3,2,"small"],[3,3,"small"],[3,4,"small"],
           [4,0,"big"],[4,1,"big"],[4,2,"big"],[4,3,"big"],[4,4,"big"]],"max_steps":128}"#;

#[test]
fn layout_prints_the_seeds_layout() {
    let out = gmah_env(&["trash", "layout", "--seed", "42"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let config = TrashGridConfig::default();
    let expected = TrashLayout::generate(42, &config).unwrap();
    assert_eq!(stdout(&out).trim_end(), expected.to_json());
    assert_eq!(
        TrashLayout::from_json(&stdout(&out), &config).unwrap(),
        expected
    );
}

#[test]
fn replay_prints_json_lines_matching_the_library() {
    let dir = scratch("replay");
    let actions: Vec<[u8; 3]> = vec![[3, 0, 2], [4, 0, 5], [1, 0, 0], [0, 3, 0]];
    let file = write(
        &dir,
        "actions.json",
        &serde_json::to_string(&actions).unwrap(),
    );
    let out = gmah_env(&["trash", "replay", "--seed", "7", "--actions", &file]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    let raw: Vec<&str> = text.lines().collect();
    let lines: Vec<Value> = raw
        .iter()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 5, "t = 0 and one line per step");
    // Keys in the issue's order.
    assert!(raw[0].starts_with(r#"{"t":0,"obs":[["#) && raw[0].contains(r#"]],"state":["#));
    let order = [
        "{\"t\":",
        ",\"obs\":",
        ",\"rewards\":",
        ",\"terminated\":",
        ",\"truncated\":",
        ",\"achieved\":",
        ",\"state\":",
    ];
    for line in &raw[1..] {
        let at: Vec<usize> = order.iter().map(|k| line.find(k).unwrap()).collect();
        assert!(at.windows(2).all(|w| w[0] < w[1]), "{line}");
    }

    let mut env = TrashGrid::new(TrashGridConfig::default()).unwrap();
    let obs = env.reset(7);
    let first = lines[0].as_object().unwrap();
    assert_eq!(first.len(), 3);
    assert_eq!(first["t"], 0);
    assert_eq!(as_f32s(&first["obs"]), obs);
    assert_eq!(as_f32s(&first["state"])[0], env.state());
    for (k, joint) in actions.iter().enumerate() {
        let r = env.step(joint).unwrap();
        let line = lines[k + 1].as_object().unwrap();
        assert_eq!(line.len(), 7);
        assert_eq!(line["t"], k as u64 + 1);
        assert_eq!(as_f32s(&line["obs"]), r.obs);
        let rewards: Vec<f32> = line["rewards"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap() as f32)
            .collect();
        assert_eq!(rewards, r.rewards);
        assert_eq!(line["terminated"], false);
        assert_eq!(line["truncated"], false);
        let achieved: Vec<u8> = r.infos.iter().map(|i| i.achieved).collect();
        assert_eq!(line["achieved"], serde_json::json!(achieved));
        assert_eq!(as_f32s(&line["state"])[0], env.state());
    }
}

/// `[[...]...]` or `[...]` as rows of f32.
fn as_f32s(v: &Value) -> Vec<Vec<f32>> {
    let arr = v.as_array().unwrap();
    if arr.first().is_some_and(Value::is_array) {
        arr.iter().flat_map(as_f32s).collect()
    } else {
        vec![arr.iter().map(|x| x.as_f64().unwrap() as f32).collect()]
    }
}

#[test]
fn replay_stops_at_the_end_of_the_episode_or_of_the_actions() {
    let dir = scratch("stops");
    // 140 turning steps: truncated at t = 128, the rest is ignored.
    let file = write(
        &dir,
        "long.json",
        &serde_json::to_string(&vec![[1u8, 1, 1]; 140]).unwrap(),
    );
    let out = gmah_env(&["trash", "replay", "--seed", "1", "--actions", &file]);
    assert!(out.status.success(), "{}", stderr(&out));
    let lines: Vec<Value> = stdout(&out)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 129);
    assert_eq!(lines[128]["t"], 128);
    assert_eq!(lines[128]["truncated"], true);
    assert_eq!(lines[127]["truncated"], false);
    // Ignored (SPEC §2.1 rule 10), but said on stderr, not silently.
    assert!(
        stderr(&out).contains("the episode ended at step 128; the last 12 step(s) of"),
        "{}",
        stderr(&out)
    );
    // A layout with T = 3 and a file of 2 steps: stops after the last given step.
    let layout = write(&dir, "layout.json", &LAYOUT.replace("128", "3"));
    let file = write(&dir, "short.json", "[[3,0,0],[4,0,0]]");
    let out = gmah_env(&["trash", "replay", "--layout", &layout, "--actions", &file]);
    assert!(out.status.success(), "{}", stderr(&out));
    let lines: Vec<Value> = stdout(&out)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 3);
    // Agent 0 picked up (7,6) at t=1 and delivered it in the station at t=2 with T = 3.
    assert_eq!(lines[1]["achieved"][0], 0b0010);
    assert_eq!(lines[2]["achieved"][0], 0b1000);
    let expected = -0.01f32 + 1.0 * (1.0 - 0.5 * 2.0 / 3.0);
    assert_eq!(lines[2]["rewards"][0].as_f64().unwrap() as f32, expected);
    // Invalid actions after the end are ignored too.
    let file = write(&dir, "after.json", "[[1,1,1],[1,1,1],[1,1,1],[9,9,9]]");
    let out = gmah_env(&["trash", "replay", "--layout", &layout, "--actions", &file]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(stdout(&out).lines().count(), 4);
    assert!(
        stderr(&out).contains("the last 1 step(s)"),
        "{}",
        stderr(&out)
    );
    // A file that ends with the episode leaves nothing to report.
    let file = write(&dir, "exact.json", "[[1,1,1],[1,1,1],[1,1,1]]");
    let out = gmah_env(&["trash", "replay", "--layout", &layout, "--actions", &file]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(stderr(&out), "");
}

#[test]
fn render_png_into_a_directory_is_refused_and_leaves_nothing() {
    let dir = scratch("png-dir");
    let target = dir.join("frames");
    std::fs::create_dir_all(&target).unwrap();
    let out = gmah_env(&[
        "trash",
        "render",
        "--seed",
        "1",
        "--png",
        target.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("is a directory"), "{}", stderr(&out));
    let left: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(left, vec![std::ffi::OsString::from("frames")]);
    assert_eq!(std::fs::read_dir(&target).unwrap().count(), 0);
    // The same for DoorKey.
    let out = gmah_env(&[
        "doorkey",
        "render",
        "--seed",
        "1",
        "--png",
        target.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("is a directory"), "{}", stderr(&out));
    // A destination folder that does not exist: an error, and no temporary file anywhere.
    let missing = dir.join("nope/grid.png");
    let out = gmah_env(&[
        "trash",
        "render",
        "--seed",
        "1",
        "--png",
        missing.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
}

#[test]
fn replay_refuses_bad_action_files() {
    let dir = scratch("bad-actions");
    for (text, needle) in [
        (
            "[[0,0,0],[0,7,0]]",
            "step 2 (entry 1), agent 1: action 7 is outside 0..=5",
        ),
        ("[[0,0,-1]]", "agent 2: action -1 is outside 0..=5"),
        (
            "[[0,0,0],[0,0]]",
            "step 2 (entry 1) has 2 actions, expected 3",
        ),
        ("[[0,0,\"x\"]]", "expected JSON [[a0,a1,...], ...]"),
        ("{\"a\":1}", "expected JSON"),
    ] {
        let file = write(&dir, "a.json", text);
        let out = gmah_env(&["trash", "replay", "--seed", "0", "--actions", &file]);
        assert!(!out.status.success(), "{text} was accepted");
        assert!(stderr(&out).contains(needle), "{text}: {}", stderr(&out));
        assert!(
            stdout(&out).is_empty(),
            "nothing is printed for a refused file"
        );
    }
    let out = gmah_env(&[
        "trash",
        "replay",
        "--seed",
        "0",
        "--actions",
        "/nonexistent/a.json",
    ]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("/nonexistent/a.json"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn malformed_layouts_are_refused_with_a_message() {
    let dir = scratch("bad-layouts");
    let actions = write(&dir, "a.json", "[[0,0,0]]");
    for (text, needle) in [
        (
            LAYOUT.replace("[0,2,1]", "[8,6,1]"),
            "agents[1] at (8,6) overlaps agents[0]",
        ),
        (
            LAYOUT.replace(r#"[3,1,"small"]"#, r#"[12,1,"small"]"#),
            "off the 10x10 grid",
        ),
        (
            LAYOUT.replace(r#"[3,1,"small"]"#, r#"[9,9,"small"]"#),
            "in the recycling station",
        ),
        (
            LAYOUT.replace(r#",[4,4,"big"]"#, ""),
            "expected 5 small and 5 big trash",
        ),
        (
            LAYOUT.replace(r#""big"]]"#, r#""large"]]"#),
            "kind \"large\"",
        ),
        (LAYOUT.replace("[0,4,1]", "[0,4,5]"), "direction 5"),
        (
            LAYOUT.replace("\"max_steps\"", "\"colour\":1,\"max_steps\""),
            "unknown field `colour`",
        ),
        ("[1,2,3]".to_string(), "invalid layout"),
    ] {
        let file = write(&dir, "layout.json", &text);
        for args in [
            vec!["trash", "replay", "--layout", &file, "--actions", &actions],
            vec!["trash", "render", "--layout", &file],
        ] {
            let out = gmah_env(&args);
            assert!(!out.status.success(), "{text} was accepted");
            let err = stderr(&out);
            assert!(
                err.contains(needle) && err.contains("layout file"),
                "{text}: {err}"
            );
            assert!(!err.contains("panicked"), "{err}");
        }
    }
}

#[test]
fn seed_and_layout_exclude_each_other() {
    let out = gmah_env(&["trash", "render", "--seed", "1", "--layout", "x.json"]);
    assert!(!out.status.success());
    let out = gmah_env(&["trash", "render"]);
    assert!(!out.status.success());
}

#[test]
fn render_prints_ascii_and_writes_a_png() {
    let dir = scratch("render");
    let png_path = dir.join("grid.png");
    let layout = write(&dir, "layout.json", LAYOUT);
    let actions = write(&dir, "a.json", "[[3,2,2],[1,5,5]]");
    let out = gmah_env(&[
        "trash",
        "render",
        "--layout",
        &layout,
        "--actions",
        &actions,
        "--png",
        png_path.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 12);
    assert_eq!(lines[0], "t=2/128 delivered 0/10 on grid 9 loads [1 0 0]");
    assert_eq!(lines[10], " 8  .  .  .  .  .  . 0<1 =  =  = ");
    assert_eq!(lines[2], " 0  .  . 1<0 . 2<0 .  .  .  .  . ");
    let bytes = std::fs::read(&png_path).unwrap();
    let decoder = png::Decoder::new(bytes.as_slice());
    let reader = decoder.read_info().unwrap();
    assert_eq!((reader.info().width, reader.info().height), (320, 328));
    // Seeded render without actions: the start.
    let out = gmah_env(&["trash", "render", "--seed", "3"]);
    assert!(out.status.success());
    assert!(stdout(&out).starts_with("t=0/128 delivered 0/10 on grid 10 loads [0 0 0]\n"));
    assert!(stdout(&out)
        .lines()
        .nth(2)
        .unwrap()
        .starts_with(" 0 0v0 . 1v0 . 2v0"));
}

#[test]
fn bench_prints_json() {
    let out = gmah_env(&["bench", "--env", "trash", "--envs", "4", "--steps", "20000"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let v: Value = serde_json::from_str(stdout(&out).trim()).unwrap();
    assert_eq!(v["env"], "trash");
    assert_eq!(v["envs"], 4);
    assert_eq!(v["steps"], 20000);
    for key in [
        "env_steps_per_s",
        "agent_steps_per_s",
        "obs_write_only_steps_per_s",
        "obs_write_share",
    ] {
        assert!(v[key].as_f64().unwrap() > 0.0, "{key}");
    }
    let ratio = v["agent_steps_per_s"].as_f64().unwrap() / v["env_steps_per_s"].as_f64().unwrap();
    assert!((ratio - 3.0).abs() < 1e-9);
    let out = gmah_env(&["bench", "--env", "trash", "--envs", "0"]);
    assert!(!out.status.success());
}

#[test]
fn scripted_summary_and_its_actions_replay() {
    let dir = scratch("scripted");
    let actions = dir.join("scripted.json");
    let out = gmah_env(&[
        "trash",
        "scripted",
        "--episodes",
        "5",
        "--seed",
        "3",
        "--actions-out",
        actions.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let v: Value = serde_json::from_str(stdout(&out).trim()).unwrap();
    assert_eq!(v["episodes"], 5);
    assert!(v["full_clear_rate"].as_f64().unwrap() >= 0.8);
    assert!(v["mean_steps"].as_f64().unwrap() > 10.0);
    // The written actions replay seed 3 to its termination.
    let out = gmah_env(&[
        "trash",
        "replay",
        "--seed",
        "3",
        "--actions",
        actions.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let last: Value = serde_json::from_str(stdout(&out).lines().last().unwrap()).unwrap();
    assert_eq!(last["terminated"], true);
}
