//! `gmah-record merge DIR -o FILE.mcap`: turns the part files the nodes' publication taps wrote
//! (see `gmah_nodes::tap`; `gmah-launch --record` sets it up) into one MCAP file in rosbag2's
//! `ros2` profile, the same format `gmah-record record` writes. Each part is already in time
//! order, so the parts are merged as streams (a heap of one pending sample per part), which keeps
//! memory flat however long the run was. Log time and publish time are both the publish time.

use std::cmp::Reverse;
use std::collections::{BTreeMap, BinaryHeap};
use std::fs::File;
use std::io::{BufReader, BufWriter};
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use gmah_nodes::tap::{part_files, TapMessage, TapReader};

use super::bag::BagWriter;
use super::recorder::graph_profile;
use crate::topic::registry::lookup;

/// What a merge wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct MergeSummary {
    pub output: String,
    /// Part files read.
    pub parts: usize,
    pub messages: BTreeMap<String, u32>,
    /// Part files whose last record was cut off (their node was killed mid-write).
    pub truncated_parts: Vec<String>,
    /// Samples of types that are not `gmah_msgs` types (left out), per topic.
    pub skipped: BTreeMap<String, u64>,
}

struct Part {
    name: String,
    reader: TapReader<BufReader<File>>,
}

impl Part {
    fn next(&mut self) -> anyhow::Result<Option<TapMessage>> {
        self.reader
            .next_message()
            .with_context(|| format!("reading {}", self.name))
    }
}

/// Merges every `*.tap` file in `dir` into `output`.
pub fn merge(dir: &Path, output: &Path) -> anyhow::Result<MergeSummary> {
    let paths: Vec<PathBuf> = part_files(dir)?;
    if paths.is_empty() {
        anyhow::bail!(
            "{} holds no .tap part files (were the nodes started with GMAH_RECORD_DIR set to it?)",
            dir.display()
        );
    }
    let mut parts = Vec::with_capacity(paths.len());
    for path in &paths {
        let name = path.display().to_string();
        let file = File::open(path).with_context(|| format!("opening {name}"))?;
        let reader = TapReader::new(BufReader::with_capacity(1 << 16, file), &name)?;
        parts.push(Part { name, reader });
    }
    let file = File::create(output).with_context(|| format!("creating {}", output.display()))?;
    let mut bag = BagWriter::new(BufWriter::with_capacity(1 << 20, file))?;
    let mut skipped: BTreeMap<String, u64> = BTreeMap::new();

    // One pending sample per part, smallest time first (ties: part order, so the merge is
    // deterministic).
    let mut pending: Vec<Option<TapMessage>> = vec![None; parts.len()];
    let mut heap = BinaryHeap::new();
    for i in 0..parts.len() {
        refill(&mut parts, &mut pending, &mut heap, i)?;
    }
    while let Some(Reverse((_, i))) = heap.pop() {
        let Some(m) = pending[i].take() else { continue };
        let (topic, ty) = &parts[i].reader.channels[usize::from(m.channel)];
        if !bag.has_channel(topic) {
            // Standard types (the visualization topics) are tapped under their full name.
            let standard = ty
                .contains('/')
                .then(|| gmah_nodes::ros_types::ros2msg_schema(ty))
                .flatten();
            match lookup(&format!("{}/msg/{ty}", gmah_msgs::PACKAGE)) {
                Some(kind) => bag.add_channel(topic, kind, &[(&graph_profile(topic)).into()])?,
                None if standard.is_some() => bag.add_channel_with_schema(
                    topic,
                    ty,
                    standard.as_deref().unwrap_or_default(),
                    &[(&graph_profile(topic)).into()],
                )?,
                None => {
                    *skipped.entry(topic.clone()).or_default() += 1;
                    refill(&mut parts, &mut pending, &mut heap, i)?;
                    continue;
                }
            }
        }
        bag.write(topic, m.time_ns, m.time_ns, &m.data)?;
        refill(&mut parts, &mut pending, &mut heap, i)?;
    }
    let messages = bag.counts();
    bag.finish()
        .with_context(|| format!("finishing {}", output.display()))?;
    Ok(MergeSummary {
        output: output.display().to_string(),
        parts: parts.len(),
        messages,
        truncated_parts: parts
            .iter()
            .filter(|p| p.reader.truncated)
            .map(|p| p.name.clone())
            .collect(),
        skipped,
    })
}

fn refill(
    parts: &mut [Part],
    pending: &mut [Option<TapMessage>],
    heap: &mut BinaryHeap<Reverse<(u64, usize)>>,
    i: usize,
) -> anyhow::Result<()> {
    let m = parts[i].next()?;
    if let Some(m) = &m {
        heap.push(Reverse((m.time_ns, i)));
    }
    pending[i] = m;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use gmah_msgs::{Action, GridState};
    use gmah_nodes::tap::TapWriter;

    #[test]
    fn parts_merge_in_time_order_into_one_bag() {
        let dir = std::env::temp_dir().join(format!("gmah-merge-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let state = {
            let mut b = Vec::new();
            gmah_nodes::tap::encode_into(&GridState::default(), &mut b);
            b
        };
        let action = {
            let mut b = Vec::new();
            gmah_nodes::tap::encode_into(&Action::default(), &mut b);
            b
        };
        // Two nodes, interleaved times.
        let mut sim = TapWriter::new(File::create(dir.join("sim-1.tap")).unwrap()).unwrap();
        let mut robot = TapWriter::new(File::create(dir.join("robot-2.tap")).unwrap()).unwrap();
        for t in 0..5u64 {
            sim.record_bytes("/sim/state", "GridState", 10 * t, &state)
                .unwrap();
            robot
                .record_bytes("/robot_0/action", "Action", 10 * t + 5, &action)
                .unwrap();
        }
        robot
            .record_bytes("/robot_0/odd", "NotAGmahType", 100, &action)
            .unwrap();
        sim.flush().unwrap();
        robot.flush().unwrap();
        drop((sim, robot));
        let out = dir.join("merged.mcap");
        let s = merge(&dir, &out).unwrap();
        assert_eq!(s.parts, 2);
        assert_eq!(s.messages["/sim/state"], 5);
        assert_eq!(s.messages["/robot_0/action"], 5);
        assert_eq!(s.skipped["/robot_0/odd"], 1);
        assert!(s.truncated_parts.is_empty());
        let bytes = std::fs::read(&out).unwrap();
        let (messages, truncated) = super::super::bag::read_messages(&bytes).unwrap();
        assert!(!truncated);
        let times: Vec<u64> = messages.iter().map(|m| m.log_time_ns).collect();
        assert_eq!(times, vec![0, 5, 10, 15, 20, 25, 30, 35, 40, 45]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn an_empty_part_folder_is_a_clear_error() {
        let dir = std::env::temp_dir().join(format!("gmah-merge-empty-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let err = merge(&dir, &dir.join("x.mcap")).unwrap_err();
        assert!(
            format!("{err:#}").contains("holds no .tap part files"),
            "{err:#}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
