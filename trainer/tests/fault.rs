//! Faults during training must not lose a run: `gmah-train` killed with SIGKILL at 20 random
//! points leaves a folder that evaluates and resumes, and a disk that fills up during a
//! checkpoint leaves the previous checkpoint usable (SPEC §5: checkpoints are atomic). Each case
//! runs the real binary; the full-disk case mounts a small tmpfs in a private mount namespace
//! (root, as the multi-process tests).

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use rand::{Rng, SeedableRng};

fn gmah_train() -> Command {
    Command::new(env!("CARGO_BIN_EXE_gmah-train"))
}

/// A short PPO run that checkpoints after every update.
fn write_config(dir: &Path) -> std::path::PathBuf {
    let p = dir.join("fault-config.json");
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(
        &p,
        r#"{"checkpoint_every": 1, "n_envs": 4, "n_steps": 32, "log_window": 4}"#,
    )
    .unwrap();
    p
}

fn train(cfg: &Path, frames: u64, out: &Path) -> Command {
    let mut c = gmah_train();
    c.args(["doorkey", "ppo", "--quiet", "--max-steps", "64"])
        .arg("--frames")
        .arg(frames.to_string())
        .arg("--config")
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    c
}

fn eval_ok(run: &Path) -> Result<(), String> {
    let out = gmah_train()
        .args(["eval", "--episodes", "1", "--json", "--run"])
        .arg(run)
        .output()
        .unwrap();
    if out.status.success() {
        Ok(())
    } else {
        Err(String::from_utf8_lossy(&out.stderr).into_owned())
    }
}

#[test]
fn sigkill_at_20_random_points_leaves_a_folder_that_evaluates_and_resumes() {
    let root = common::tmp("fault-kill");
    let cfg = write_config(&root);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(20);
    let mut evaluated = 0;
    for i in 0..20 {
        let out = root.join(format!("run{i}"));
        let mut child = train(&cfg, 2048, &out).spawn().unwrap();
        std::thread::sleep(Duration::from_millis(rng.gen_range(30..1200)));
        let _ = child.kill(); // SIGKILL
        let _ = child.wait();
        // A folder holds a checkpoint if one was complete (or kept in `.prev/` by a save that
        // was cut short); one killed during its first save has none to evaluate.
        if out.join("meta.json").is_file() || out.join(".prev/meta.json").is_file() {
            if let Err(e) = eval_ok(&out) {
                panic!("run {i}: killed folder does not evaluate: {e}");
            }
            evaluated += 1;
        }
        // Every folder resumes and finishes (a folder killed before its first checkpoint
        // starts afresh).
        let done = train(&cfg, 2048, &out).output().unwrap();
        assert!(
            done.status.success(),
            "run {i}: resume failed: {}",
            String::from_utf8_lossy(&done.stderr)
        );
        let leftovers: Vec<String> = std::fs::read_dir(&out)
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".tmp") || n == ".prev")
            .collect();
        assert!(leftovers.is_empty(), "run {i}: left {leftovers:?}");
    }
    println!("{evaluated} of 20 killed folders held a checkpoint and evaluated");
    assert!(evaluated >= 5, "the kills fell too early to test anything");
    let _ = std::fs::remove_dir_all(root);
}

#[test]
fn a_full_disk_during_a_checkpoint_keeps_the_previous_one() {
    let uid = Command::new("id").arg("-u").output().unwrap().stdout;
    if String::from_utf8_lossy(&uid).trim() != "0" {
        println!("skipped: needs root for a private tmpfs (CI runs as root)");
        return;
    }
    let root = common::tmp("fault-disk");
    let cfg = write_config(&root);
    let bin = env!("CARGO_BIN_EXE_gmah-train");
    let mnt = root.join("mnt");
    std::fs::create_dir_all(&mnt).unwrap();
    // 1. a finished 2-update run; 2. the disk filled to ~150 KB free (less than a new
    // checkpoint's tensors, more than one file); 3. training on fails; 4. eval and the folder.
    let script = format!(
        r#"set -u
mount -t tmpfs -o size=2m tmpfs {mnt}
{bin} doorkey ppo --quiet --max-steps 64 --frames 256 --config {cfg} --out {mnt}/run >/dev/null || exit 90
avail=$(df -k --output=avail {mnt} | tail -1)
dd if=/dev/zero of={mnt}/fill bs=1k count=$((avail - 150)) 2>/dev/null
{bin} doorkey ppo --quiet --max-steps 64 --frames 16384 --config {cfg} --out {mnt}/run >/dev/null 2>{mnt}/err
echo "train_exit=$?"
echo "train_err=$(head -c 300 {mnt}/err | tr '\n' ' ')"
rm -f {mnt}/fill
{bin} eval --run {mnt}/run --episodes 2 --json >/dev/null 2>{mnt}/eval_err
echo "eval_exit=$?"
echo "eval_err=$(head -c 300 {mnt}/eval_err | tr '\n' ' ')"
echo "files=$(ls -A {mnt}/run | tr '\n' ' ')"
{bin} doorkey ppo --quiet --max-steps 64 --frames 512 --config {cfg} --out {mnt}/run >/dev/null 2>&1
echo "resume_exit=$?"
"#,
        mnt = mnt.display(),
        bin = bin,
        cfg = cfg.display()
    );
    let out = Command::new("unshare")
        .args(["-m", "sh", "-c", &script])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    println!("{text}{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{text}");
    assert!(
        !text.contains("train_exit=0"),
        "the disk did not fill: {text}"
    );
    assert!(text.contains("No space left"), "{text}");
    assert!(
        text.contains("eval_exit=0"),
        "previous checkpoint lost: {text}"
    );
    assert!(text.contains("resume_exit=0"), "{text}");
    let files = text.lines().find(|l| l.starts_with("files=")).unwrap();
    assert!(
        !files.contains(".tmp") && !files.contains(".prev"),
        "{files}"
    );
    let _ = std::fs::remove_dir_all(root);
}
