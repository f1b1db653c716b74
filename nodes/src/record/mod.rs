//! `gmah-record`: record a running graph to MCAP like `ros2 bag record -s mcap` (SPEC 4.3),
//! inspect a recording like `ros2 bag info`, and render a recording's `/sim/state` as PNG
//! frames, an animated GIF and per-robot visitation heatmaps.
//!
//! | verb | does |
//! |---|---|
//! | `record -o FILE.mcap [--episodes N] [--duration S]` | records every topic of the graph until Ctrl-C / N episodes / S seconds |
//! | `merge DIR -o FILE.mcap [--json]` | merges the part files of the nodes' publication taps (`gmah-launch --record`) into one MCAP file |
//! | `info FILE.mcap [--json]` | messages per topic and type, episodes, time span |
//! | `render --from FILE.mcap [--gif OUT.gif] [--png-dir DIR] [--heatmap OUT.png]` | pictures of the recorded states |

pub mod bag;
pub mod merge;
pub mod recorder;
pub mod render;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Context as _};
use clap::{Parser, Subcommand};
use gmah_env::trash_grid::TrashGridConfig;
use gmah_msgs::{EpisodeStats, GridState};

use crate::topic::registry::decode;
use bag::read_messages;
use recorder::{record, RecordConfig};

/// `gmah-record`'s command line.
#[derive(Debug, Parser)]
#[command(
    name = "gmah-record",
    about = "Record a GMAH-ROS graph to MCAP (ROS 2 schemas, CDR payloads), and inspect or render recordings"
)]
pub struct Cli {
    #[command(subcommand)]
    pub verb: Verb,
}

#[derive(Debug, Subcommand)]
pub enum Verb {
    /// Record every topic of the graph on ROS_DOMAIN_ID into an MCAP file.
    Record {
        /// The MCAP file to write.
        #[arg(short, long)]
        output: PathBuf,
        /// Stop once this many episodes' stats are recorded.
        #[arg(long)]
        episodes: Option<u32>,
        /// Stop after this many seconds.
        #[arg(long)]
        duration: Option<f64>,
        /// Robots whose topics are subscribed before the graph starts (others are picked up by
        /// discovery).
        #[arg(long, default_value_t = 3)]
        robots: usize,
        #[arg(long, default_value = "robot_")]
        robot_prefix: String,
        /// After the last episode, keep recording this many milliseconds.
        #[arg(long, default_value_t = 300)]
        linger_ms: u64,
        /// Print the summary as one JSON line.
        #[arg(long)]
        json: bool,
        /// Run at this nice value (0..=19, 0 = unchanged): the recorder yields the CPU to the
        /// lockstep nodes and catches up from its readers' history.
        #[arg(long, default_value_t = 5)]
        nice: i32,
    },
    /// Merge the part files that nodes started with GMAH_RECORD_DIR=DIR wrote (what
    /// `gmah-launch --record` does) into one MCAP file.
    Merge {
        /// The folder holding the `*.tap` part files.
        dir: PathBuf,
        /// The MCAP file to write.
        #[arg(short, long)]
        output: PathBuf,
        /// Print the summary as one JSON line.
        #[arg(long)]
        json: bool,
    },
    /// Messages per topic of a recording.
    Info {
        file: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Pictures of a recording's `/sim/state`.
    Render {
        /// The MCAP file to read.
        #[arg(long = "from")]
        from: PathBuf,
        /// Write the frames as an animated GIF.
        #[arg(long)]
        gif: Option<PathBuf>,
        /// Write each frame as a PNG into this directory.
        #[arg(long)]
        png_dir: Option<PathBuf>,
        /// Write per-robot visitation heatmaps (one panel per robot) as PNG.
        #[arg(long)]
        heatmap: Option<PathBuf>,
        /// Only this episode (default: the first recorded episode; see --all-episodes).
        #[arg(long, conflicts_with = "all_episodes")]
        episode: Option<u32>,
        /// Every recorded episode.
        #[arg(long)]
        all_episodes: bool,
        /// The Trash-Grid configuration the graph ran (YAML/JSON `TrashGridConfig`, as the
        /// nodes' `env_config` parameter); the default configuration otherwise.
        #[arg(long)]
        env_config: Option<PathBuf>,
        /// The topic carrying the states.
        #[arg(long, default_value = "/sim/state")]
        topic: String,
        #[arg(long, default_value_t = 32)]
        cell_px: u32,
        /// GIF frames per second.
        #[arg(long, default_value_t = 8)]
        fps: u32,
    },
}

/// Runs one verb to completion.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.verb {
        Verb::Record {
            output,
            episodes,
            duration,
            robots,
            robot_prefix,
            linger_ms,
            json,
            nice,
        } => {
            lower_priority(nice)?;
            // A duration of 0 would stop before anything is recorded: at least 1 ms.
            let duration = duration
                .map(|d| {
                    gmah_nodes::duration::from_secs(
                        "--duration",
                        d,
                        0.001..=*gmah_nodes::duration::FLAG_SECONDS.end(),
                    )
                })
                .transpose()?;
            let cfg = RecordConfig {
                output,
                robots,
                robot_prefix,
                episodes,
                duration,
                linger: Duration::from_millis(linger_ms),
            };
            let runtime = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .context("starting the tokio runtime")?;
            let summary = runtime.block_on(record(cfg))?;
            if json {
                println!("{}", serde_json::to_string(&summary)?);
            } else {
                println!(
                    "recorded {} episodes into {}",
                    summary.episodes, summary.output
                );
                for (topic, n) in &summary.messages {
                    println!("  {topic}: {n} messages");
                }
            }
            Ok(())
        }
        Verb::Merge { dir, output, json } => {
            let summary = merge::merge(&dir, &output)?;
            for part in &summary.truncated_parts {
                log::warn!("{part}: its last record was cut off (its node was killed); dropped");
            }
            for (topic, n) in &summary.skipped {
                log::warn!("{topic}: {n} samples of a type that is not a gmah_msgs type, left out");
            }
            if json {
                println!("{}", serde_json::to_string(&summary)?);
            } else {
                println!(
                    "merged {} part files into {}",
                    summary.parts, summary.output
                );
                for (topic, n) in &summary.messages {
                    println!("  {topic}: {n} messages");
                }
            }
            Ok(())
        }
        Verb::Info { file, json } => {
            let info = info(&file)?;
            if json {
                println!("{}", serde_json::to_string(&info)?);
            } else {
                println!("Files:             {}", file.display());
                println!("Duration:          {:.3}s", info.duration_s);
                println!("Messages:          {}", info.messages);
                println!("Episodes:          {}", info.episodes.len());
                println!("Topic information:");
                for t in &info.topics {
                    println!(
                        "  Topic: {} | Type: {} | Count: {} | Serialization Format: cdr",
                        t.topic, t.schema, t.count
                    );
                }
            }
            Ok(())
        }
        Verb::Render {
            from,
            gif,
            png_dir,
            heatmap,
            episode,
            all_episodes,
            env_config,
            topic,
            cell_px,
            fps,
        } => {
            if gif.is_none() && png_dir.is_none() && heatmap.is_none() {
                bail!("nothing to do: give --gif, --png-dir and/or --heatmap");
            }
            let config = load_env_config(env_config.as_deref())?;
            let states = states(&from, &topic)?;
            let first = states
                .first()
                .with_context(|| format!("{} has no samples on {topic}", from.display()))?
                .episode;
            let chosen: Vec<GridState> = states
                .into_iter()
                .filter(|s| all_episodes || s.episode == episode.unwrap_or(first))
                .collect();
            if chosen.is_empty() {
                bail!(
                    "{} has no states of episode {} on {topic}",
                    from.display(),
                    episode.unwrap_or(first)
                );
            }
            let mut frames = Vec::new();
            if gif.is_some() || png_dir.is_some() {
                for s in &chosen {
                    frames.push((s.episode, s.step, render::frame(s, &config, cell_px)?));
                }
            }
            if let Some(path) = &gif {
                let images: Vec<_> = frames.iter().map(|(_, _, img)| img.clone()).collect();
                let file = std::fs::File::create(path)
                    .with_context(|| format!("creating {}", path.display()))?;
                render::write_gif(&images, fps, std::io::BufWriter::new(file))
                    .with_context(|| format!("writing {}", path.display()))?;
                println!("{}: {} frames", path.display(), images.len());
            }
            if let Some(dir) = &png_dir {
                let n = render::write_png_dir(&frames, dir)?;
                println!("{}: {n} PNG frames", dir.display());
            }
            if let Some(path) = &heatmap {
                let counts =
                    render::visitation(&chosen, config.n_agents(), config.rows, config.cols);
                let img = render::heatmap(&counts, &config, cell_px);
                let file = std::fs::File::create(path)
                    .with_context(|| format!("creating {}", path.display()))?;
                img.write_png(std::io::BufWriter::new(file))
                    .with_context(|| format!("writing {}", path.display()))?;
                let visits: Vec<u32> = counts.iter().map(|c| c.iter().sum()).collect();
                println!(
                    "{}: visitation heatmaps of {} robots over {} states",
                    path.display(),
                    counts.len(),
                    visits.first().copied().unwrap_or(0)
                );
            }
            Ok(())
        }
    }
}

/// Raises the nice value of this process by `nice` before any thread is started (threads
/// inherit it; on Linux the nice value is per thread).
fn lower_priority(nice: i32) -> anyhow::Result<()> {
    if !(0..=19).contains(&nice) {
        bail!("--nice {nice} must be in 0..=19");
    }
    if nice == 0 {
        return Ok(());
    }
    // SAFETY: setpriority only reads its integer arguments; who = 0 is the calling thread.
    let rc = unsafe { nix::libc::setpriority(nix::libc::PRIO_PROCESS, 0, nice) };
    if rc != 0 {
        log::warn!(
            "cannot set nice {nice}: {}; recording at normal priority",
            std::io::Error::last_os_error()
        );
    }
    Ok(())
}

fn load_env_config(path: Option<&std::path::Path>) -> anyhow::Result<TrashGridConfig> {
    let Some(path) = path else {
        return Ok(TrashGridConfig::default());
    };
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let config: TrashGridConfig = serde_yaml::from_str(&text)
        .with_context(|| format!("{} is not a TrashGridConfig", path.display()))?;
    config
        .validate()
        .with_context(|| format!("env config {}", path.display()))?;
    Ok(config)
}

/// The `GridState`s recorded on `topic`, in file order; undecodable samples are skipped with
/// a warning.
fn states(file: &std::path::Path, topic: &str) -> anyhow::Result<Vec<GridState>> {
    let bytes = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
    let (messages, _) =
        read_messages(&bytes).with_context(|| format!("reading {}", file.display()))?;
    let mut out = Vec::new();
    for m in messages.iter().filter(|m| m.topic == topic) {
        match decode::<GridState>(&m.data) {
            Ok(s) => out.push(s),
            Err(e) => log::warn!("skipping a sample on {topic}: {e}"),
        }
    }
    Ok(out)
}

/// What `info` reports.
#[derive(Debug, serde::Serialize)]
pub struct BagInfo {
    pub messages: usize,
    pub duration_s: f64,
    pub truncated: bool,
    pub topics: Vec<TopicCount>,
    /// Episodes with recorded `/sim/episode_stats`, with their steps.
    pub episodes: Vec<EpisodeSummary>,
}

#[derive(Debug, serde::Serialize)]
pub struct TopicCount {
    pub topic: String,
    pub schema: String,
    pub count: usize,
}

#[derive(Debug, serde::Serialize)]
pub struct EpisodeSummary {
    pub episode: u32,
    pub steps: u32,
    pub team_return: f32,
    pub trash_delivered: u32,
}

fn info(file: &std::path::Path) -> anyhow::Result<BagInfo> {
    let bytes = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
    let (messages, truncated) =
        read_messages(&bytes).with_context(|| format!("reading {}", file.display()))?;
    let mut topics: BTreeMap<String, TopicCount> = BTreeMap::new();
    let mut episodes = Vec::new();
    for m in &messages {
        topics
            .entry(m.topic.clone())
            .or_insert_with(|| TopicCount {
                topic: m.topic.clone(),
                schema: m.schema_name.clone(),
                count: 0,
            })
            .count += 1;
        if m.schema_name == "gmah_msgs/msg/EpisodeStats" {
            if let Ok(s) = decode::<EpisodeStats>(&m.data) {
                episodes.push(EpisodeSummary {
                    episode: s.episode,
                    steps: s.steps,
                    team_return: s.team_return,
                    trash_delivered: s.trash_delivered,
                });
            }
        }
    }
    let times = messages.iter().map(|m| m.log_time_ns);
    let span = match (times.clone().min(), times.max()) {
        (Some(a), Some(b)) => (b - a) as f64 / 1e9,
        _ => 0.0,
    };
    Ok(BagInfo {
        messages: messages.len(),
        duration_s: span,
        truncated,
        topics: topics.into_values().collect(),
        episodes,
    })
}
