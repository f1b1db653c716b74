//! `gmah-env doorkey ...`: print a seeded layout, replay an action file as JSON Lines (images
//! indexed `[x][y][channel]` like MiniGrid's `obs["image"]`), render a state as text and PNG.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use gmah_env::doorkey::{
    object_name, render_ascii, render_png, DoorKey, DoorKeyConfig, DoorKeyLayout, Image,
};
use gmah_env::ParallelEnv;
use serde::Serialize;

use crate::trash::{check_png_path, report_ignored};

#[derive(Subcommand)]
pub enum DoorKeyCommand {
    /// Print the layout generated from a seed as JSON (MiniGrid `[x, y]` positions).
    Layout {
        #[arg(long)]
        seed: u64,
        /// Truncation horizon T written into the layout.
        #[arg(long, default_value_t = DoorKeyConfig::default().max_steps)]
        max_steps: u32,
    },
    /// Replay a JSON action file (`[a, ...]`, MiniGrid action indices 0..=6) and print one JSON
    /// line per step, the reset first (t = 0); stops after the step that ends the episode.
    Replay {
        #[command(flatten)]
        start: Start,
        /// JSON array of actions.
        #[arg(long)]
        actions: PathBuf,
    },
    /// Print the grid as MiniGrid's `pprint_grid` text (after the actions, if given) and
    /// optionally write a PNG.
    Render {
        #[command(flatten)]
        start: Start,
        /// JSON array of actions applied before rendering.
        #[arg(long)]
        actions: Option<PathBuf>,
        /// Write a PNG picture here.
        #[arg(long)]
        png: Option<PathBuf>,
        /// Pixels per cell in the PNG.
        #[arg(long, default_value_t = 32)]
        tile: usize,
    },
}

/// Where an episode starts: a layout file or a seed.
#[derive(Args)]
pub struct Start {
    /// Layout JSON file.
    #[arg(long, required_unless_present = "seed", conflicts_with = "seed")]
    layout: Option<PathBuf>,
    /// Seed of a generated layout.
    #[arg(long)]
    seed: Option<u64>,
    /// Truncation horizon T for a seeded layout (a layout file carries its own).
    #[arg(long, default_value_t = DoorKeyConfig::default().max_steps, conflicts_with = "layout")]
    max_steps: u32,
}

pub fn run(cmd: DoorKeyCommand) -> Result<()> {
    match cmd {
        DoorKeyCommand::Layout { seed, max_steps } => {
            let config = DoorKeyConfig {
                max_steps,
                ..DoorKeyConfig::default()
            };
            let layout = DoorKeyLayout::generate(seed, &config).context("generating the layout")?;
            println!("{}", serde_json::to_string(&layout)?);
            Ok(())
        }
        DoorKeyCommand::Replay { start, actions } => {
            let actions_path = actions;
            let actions = read_actions(&actions_path)?;
            let mut env = start_env(&start)?;
            let mut lines = String::new();
            push_line(&mut lines, &env, 0, 0.0, false, false)?;
            let mut used = 0;
            for &a in &actions {
                used += 1;
                let (reward, status, _) = env.step_action(a).context("stepping the environment")?;
                let t = env.step_count();
                push_line(
                    &mut lines,
                    &env,
                    t,
                    reward,
                    status.terminated,
                    status.truncated,
                )?;
                if status.done() {
                    break;
                }
            }
            print!("{lines}");
            report_ignored(&actions_path, actions.len() - used, env.step_count());
            Ok(())
        }
        DoorKeyCommand::Render {
            start,
            actions,
            png,
            tile,
        } => {
            let mut env = start_env(&start)?;
            if let Some(path) = &png {
                check_png_path(path)?;
            }
            if let Some(path) = actions {
                let all = read_actions(&path)?;
                let mut used = 0;
                for &a in &all {
                    if env.is_over() {
                        break;
                    }
                    used += 1;
                    env.step_action(a).context("stepping the environment")?;
                }
                report_ignored(&path, all.len() - used, env.step_count());
            }
            println!("{}", render_ascii(&env));
            if let Some(path) = png {
                let bytes = render_png(&env, tile).context("encoding the PNG")?;
                std::fs::write(&path, bytes)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            Ok(())
        }
    }
}

fn start_env(start: &Start) -> Result<DoorKey> {
    match (&start.layout, start.seed) {
        (Some(path), _) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading layout file {}", path.display()))?;
            let layout: DoorKeyLayout = serde_json::from_str(&text)
                .with_context(|| format!("parsing layout file {}", path.display()))?;
            let config = layout
                .implied_config()
                .with_context(|| format!("layout file {}", path.display()))?;
            let mut env = DoorKey::new(config)?;
            env.reset_with_layout(&layout)
                .with_context(|| format!("layout file {}", path.display()))?;
            Ok(env)
        }
        (None, Some(seed)) => {
            let config = DoorKeyConfig {
                max_steps: start.max_steps,
                ..DoorKeyConfig::default()
            };
            let mut env = DoorKey::new(config).context("--max-steps")?;
            env.reset_in_place(seed);
            Ok(env)
        }
        (None, None) => bail!("give --layout FILE or --seed S"),
    }
}

/// Reads `[a, ...]`, refusing anything outside MiniGrid's 0..=6 with the offending index.
fn read_actions(path: &Path) -> Result<Vec<u8>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading actions file {}", path.display()))?;
    let raw: Vec<i64> = serde_json::from_str(&text).with_context(|| {
        format!(
            "parsing actions file {} (expected a JSON array of integers)",
            path.display()
        )
    })?;
    raw.iter()
        .enumerate()
        .map(|(i, &a)| match u8::try_from(a) {
            Ok(a) if a <= 6 => Ok(a),
            _ => bail!(
                "actions file {}: action {a} at index {i} is outside 0..=6 \
                 (0 left, 1 right, 2 forward, 3 pickup, 4 drop, 5 toggle, 6 done)",
                path.display()
            ),
        })
        .collect()
}

#[derive(Serialize)]
struct Line {
    t: u32,
    image: Image,
    direction: u8,
    reward: f32,
    terminated: bool,
    truncated: bool,
    carrying: Option<&'static str>,
}

fn push_line(
    out: &mut String,
    env: &DoorKey,
    t: u32,
    reward: f32,
    terminated: bool,
    truncated: bool,
) -> Result<()> {
    let line = Line {
        t,
        image: env.image(),
        direction: env.direction(),
        reward,
        terminated,
        truncated,
        carrying: env.carrying().map(object_name),
    };
    out.push_str(&serde_json::to_string(&line)?);
    out.push('\n');
    Ok(())
}
