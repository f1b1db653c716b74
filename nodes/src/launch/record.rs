//! `gmah-launch --record`: the part folder every node taps into (`gmah_nodes::tap`) and the merge
//! of its parts into one MCAP file when the run ends (`gmah-record merge`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context as _};

use crate::tap::part_files;

/// `exec` next to this executable (where cargo puts every binary of the workspace), else PATH.
pub fn locate(exec: &str) -> PathBuf {
    if exec.contains('/') {
        return PathBuf::from(exec);
    }
    std::env::current_exe()
        .ok()
        .and_then(|me| me.parent().map(|dir| dir.join(exec)))
        .filter(|p| p.is_file())
        .unwrap_or_else(|| PathBuf::from(exec))
}

/// The part folder of `--record FILE`: `FILE.parts/`, emptied of part files a previous run left.
pub fn prepare_tap_dir(file: &Path) -> anyhow::Result<PathBuf> {
    let mut name = file.as_os_str().to_owned();
    name.push(".parts");
    let dir = PathBuf::from(name);
    std::fs::create_dir_all(&dir)
        .with_context(|| format!("--record: creating the part folder {}", dir.display()))?;
    for stale in part_files(&dir)? {
        std::fs::remove_file(&stale)
            .with_context(|| format!("--record: removing the old part {}", stale.display()))?;
    }
    Ok(dir)
}

/// Runs `gmah-record merge DIR -o FILE` and removes the part folder when it succeeded; returns
/// the line to report.
pub fn merge_recording(dir: &Path, file: &Path) -> anyhow::Result<String> {
    let started = Instant::now();
    let out = std::process::Command::new(locate("gmah-record"))
        .arg("merge")
        .arg(dir)
        .arg("-o")
        .arg(file)
        .arg("--json")
        .output()
        .context("starting gmah-record merge")?;
    if !out.status.success() {
        bail!(
            "gmah-record merge {} failed ({}), the parts are kept: {}",
            dir.display(),
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    let summary: serde_json::Value =
        serde_json::from_slice(&out.stdout).context("reading gmah-record merge's summary")?;
    let messages: u64 = summary["messages"]
        .as_object()
        .map_or(0, |m| m.values().filter_map(|v| v.as_u64()).sum());
    std::fs::remove_dir_all(dir)
        .with_context(|| format!("removing the part folder {}", dir.display()))?;
    Ok(format!(
        "recorded {messages} messages on {} topics from {} nodes into {} (merged in {:.2} s)",
        summary["messages"].as_object().map_or(0, |m| m.len()),
        summary["parts"],
        file.display(),
        started.elapsed().as_secs_f64()
    ))
}
