//! `gmah-env doorkey layout|replay|render` end to end: the JSON Lines format, stopping at the
//! end of the episode, refusing bad actions and layouts with a message, and writing a PNG.

use std::path::PathBuf;
use std::process::{Command, Output};

use gmah_env::doorkey::{DoorKey, DoorKeyConfig, DoorKeyLayout};
use gmah_env::ParallelEnv;
use serde_json::Value;

fn gmah_env(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gmah-env"))
        .args(args)
        .output()
        .expect("gmah-env runs")
}

fn ok(args: &[&str]) -> String {
    let out = gmah_env(args);
    assert!(
        out.status.success(),
        "{args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8 output")
}

fn err(args: &[&str]) -> String {
    let out = gmah_env(args);
    assert!(!out.status.success(), "{args:?} should fail");
    String::from_utf8(out.stderr).expect("utf-8 output")
}

fn temp(name: &str, contents: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("gmah_doorkey_cli_{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join(name);
    std::fs::write(&path, contents).expect("write temp file");
    path
}

/// Key above the agent, door to its east, box right behind the door (as in doorkey_semantics).
const LAYOUT: &str = r#"{"size":8,"wall_x":4,"door_y":3,"key":[3,2],"box":[5,3],"agent":[3,3],"agent_dir":3,"max_steps":256}"#;

#[test]
fn layout_prints_the_seeded_layout_as_json() {
    let text = ok(&["doorkey", "layout", "--seed", "11"]);
    let printed: DoorKeyLayout = serde_json::from_str(text.trim()).expect("layout JSON");
    let config = DoorKeyConfig::default();
    assert_eq!(
        printed,
        DoorKeyLayout::generate(11, &config).expect("valid config")
    );
    let short = ok(&["doorkey", "layout", "--seed", "11", "--max-steps", "64"]);
    assert!(short.contains(r#""max_steps":64"#), "{short}");
}

#[test]
fn replay_prints_one_minigrid_line_per_step_and_stops_at_the_end() {
    let layout = temp("layout.json", LAYOUT);
    // pickup, right, toggle (unlock), forward (into the doorway), toggle (the box: success), then
    // two actions that must be ignored.
    let actions = temp("actions.json", "[3, 1, 5, 2, 5, 6, 6]");
    let text = ok(&[
        "doorkey",
        "replay",
        "--layout",
        layout.to_str().expect("utf-8"),
        "--actions",
        actions.to_str().expect("utf-8"),
    ]);
    let lines: Vec<Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).expect("JSON line"))
        .collect();
    assert_eq!(
        lines.len(),
        6,
        "t = 0..=5, nothing after the terminating step"
    );
    let keys: Vec<&str> = lines[0]
        .as_object()
        .expect("object")
        .keys()
        .map(String::as_str)
        .collect();
    let mut want = vec![
        "t",
        "image",
        "direction",
        "reward",
        "terminated",
        "truncated",
        "carrying",
    ];
    want.sort_unstable();
    let mut got = keys.clone();
    got.sort_unstable();
    assert_eq!(got, want);
    assert_eq!(lines[0]["t"], 0);
    assert_eq!(lines[0]["reward"], 0.0);
    assert_eq!(lines[0]["terminated"], false);
    assert_eq!(lines[0]["truncated"], false);
    assert_eq!(lines[0]["carrying"], Value::Null);
    assert_eq!(lines[0]["direction"], 3);
    // image[x][y][c]: the key straight ahead at [3][5], the locked door at [4][6] (see
    // doorkey_semantics for the whole picture).
    assert_eq!(lines[0]["image"][3][5], serde_json::json!([5, 4, 0]));
    assert_eq!(lines[0]["image"][4][6], serde_json::json!([4, 4, 2]));
    assert_eq!(lines[0]["image"][6][0], serde_json::json!([0, 0, 0]));
    assert_eq!(lines[1]["carrying"], "key");
    assert_eq!(lines[1]["image"][3][6], serde_json::json!([5, 4, 0]));
    assert_eq!(lines[2]["direction"], 0);
    assert_eq!(
        lines[3]["image"][3][5],
        serde_json::json!([4, 4, 0]),
        "the door is open"
    );
    let last = &lines[5];
    assert_eq!(last["t"], 5);
    assert_eq!(last["terminated"], true);
    assert_eq!(last["truncated"], false);
    let reward = last["reward"].as_f64().expect("number");
    assert!(
        (reward - (1.0 - 0.5 * 5.0 / 256.0)).abs() < 1e-6,
        "{reward}"
    );

    // The same from the library, image for image.
    let parsed: DoorKeyLayout = serde_json::from_str(LAYOUT).expect("layout");
    let mut env = DoorKey::new(DoorKeyConfig::default()).expect("valid config");
    env.reset_with_layout(&parsed).expect("valid layout");
    for (k, a) in [3u8, 1, 5, 2, 5].iter().enumerate() {
        env.step_action(*a).expect("running");
        assert_eq!(
            lines[k + 1]["image"],
            serde_json::to_value(env.image()).expect("image")
        );
        assert_eq!(lines[k + 1]["t"], env.step_count());
    }
}

#[test]
fn replay_from_a_seed_truncates_at_max_steps() {
    let actions = temp("dones.json", &format!("[{}]", vec!["6"; 70].join(",")));
    let text = ok(&[
        "doorkey",
        "replay",
        "--seed",
        "4",
        "--max-steps",
        "64",
        "--actions",
        actions.to_str().expect("utf-8"),
    ]);
    let lines: Vec<Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).expect("JSON line"))
        .collect();
    assert_eq!(lines.len(), 65);
    assert_eq!(lines[64]["truncated"], true);
    assert_eq!(lines[63]["truncated"], false);
    // The 6 actions after the end are ignored (as in SPEC 2.1 rule 10), and stderr says so.
    let out = gmah_env(&[
        "doorkey",
        "replay",
        "--seed",
        "4",
        "--max-steps",
        "64",
        "--actions",
        actions.to_str().expect("utf-8"),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("the episode ended at step 64; the last 6 step(s) of"),
        "{stderr}"
    );
    let mut env = DoorKey::new(DoorKeyConfig {
        max_steps: 64,
        ..DoorKeyConfig::default()
    })
    .expect("valid config");
    env.reset_in_place(4);
    assert_eq!(
        lines[0]["image"],
        serde_json::to_value(env.image()).expect("image")
    );
}

#[test]
fn bad_actions_and_layouts_are_refused_with_a_message() {
    let layout = temp("layout2.json", LAYOUT);
    let layout = layout.to_str().expect("utf-8");
    let bad = temp("bad_actions.json", "[0, 1, 7]");
    let msg = err(&[
        "doorkey",
        "replay",
        "--layout",
        layout,
        "--actions",
        bad.to_str().expect("utf-8"),
    ]);
    assert!(
        msg.contains("action 7 at index 2 is outside 0..=6"),
        "{msg}"
    );
    let negative = temp("negative.json", "[-1]");
    let msg = err(&[
        "doorkey",
        "replay",
        "--seed",
        "1",
        "--actions",
        negative.to_str().expect("utf-8"),
    ]);
    assert!(msg.contains("action -1 at index 0"), "{msg}");
    let not_json = temp("not_json.json", "[1, 2");
    let msg = err(&[
        "doorkey",
        "replay",
        "--seed",
        "1",
        "--actions",
        not_json.to_str().expect("utf-8"),
    ]);
    assert!(msg.contains("not_json.json"), "{msg}");
    let off = temp(
        "off.json",
        &LAYOUT.replace(r#""key":[3,2]"#, r#""key":[6,2]"#),
    );
    let msg = err(&[
        "doorkey",
        "render",
        "--layout",
        off.to_str().expect("utf-8"),
    ]);
    assert!(msg.contains("key [6, 2] is not in the left room"), "{msg}");
    let extra = temp(
        "extra.json",
        &LAYOUT.replace(r#""size":8"#, r#""size":8,"goal":[6,6]"#),
    );
    let msg = err(&[
        "doorkey",
        "render",
        "--layout",
        extra.to_str().expect("utf-8"),
    ]);
    assert!(msg.contains("unknown field `goal`"), "{msg}");
    let msg = err(&["doorkey", "render", "--layout", "/nonexistent/layout.json"]);
    assert!(msg.contains("/nonexistent/layout.json"), "{msg}");
    let msg = err(&["doorkey", "render", "--seed", "1", "--layout", layout]);
    assert!(msg.contains("cannot be used with"), "{msg}");
}

#[test]
fn render_prints_minigrid_text_and_writes_a_png() {
    let layout = temp("layout3.json", LAYOUT);
    let png = std::env::temp_dir()
        .join(format!("gmah_doorkey_cli_{}", std::process::id()))
        .join("out.png");
    let text = ok(&[
        "doorkey",
        "render",
        "--layout",
        layout.to_str().expect("utf-8"),
        "--png",
        png.to_str().expect("utf-8"),
        "--tile",
        "8",
    ]);
    // MiniGrid's pprint_grid: the agent facing north as ^^, the locked yellow door LY, the key KY,
    // the blue box BB, grey walls WG.
    let want = [
        "WGWGWGWGWGWGWGWG",
        "WG      WG    WG",
        "WG    KYWG    WG",
        "WG    ^^LYBB  WG",
        "WG      WG    WG",
        "WG      WG    WG",
        "WG      WG    WG",
        "WGWGWGWGWGWGWGWG",
    ];
    assert_eq!(text.trim_end().lines().collect::<Vec<_>>(), want);
    let bytes = std::fs::read(&png).expect("PNG written");
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let reader = decoder.read_info().expect("valid PNG");
    assert_eq!((reader.info().width, reader.info().height), (64, 64));
    // After pickup + right + toggle the door shows open (__) and the agent faces east (>>).
    let actions = temp("render_actions.json", "[3, 1, 5]");
    let text = ok(&[
        "doorkey",
        "render",
        "--layout",
        layout.to_str().expect("utf-8"),
        "--actions",
        actions.to_str().expect("utf-8"),
    ]);
    assert_eq!(text.lines().nth(3), Some("WG    >>__BB  WG"));
    assert_eq!(text.lines().nth(2), Some("WG      WG    WG"));
}
