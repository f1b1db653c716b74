//! `gmah-env trash layout|replay|render|scripted`: print a seed's layout, replay an action file
//! as JSON Lines, draw an episode's state as ASCII and PNG, and run the scripted reference team.
//! All use the default configuration.
//!
//! Action files are JSON `[[a0,a1,a2], ...]`, one joint action per step. A replay stops after
//! the step that terminates or truncates the episode or after the last given step. Later actions
//! are ignored, as SPEC §2.1 rule 10 says, but never silently: stderr says how many steps were
//! left unused and at which step the episode ended (stdout keeps its JSON Lines format); an action outside 0..=5 or a step with the wrong number of actions (before
//! the end) is refused with a message, and then nothing is printed. Observations and states
//! are printed as JSON integers (they are raw integers, SPEC §2.1 rule 7), rewards as the
//! shortest decimal that reads back as the same f32. `render` applies the actions the same way
//! and draws the state reached.

use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use gmah_env::trash_grid::{
    global_reward, render, ScriptedTeam, TrashGrid, TrashGridConfig, TrashLayout, N_ACTIONS,
};
use gmah_env::{Action, ParallelEnv, StepInfo};
use serde::Serialize;

#[derive(Subcommand)]
pub enum TrashCommand {
    /// Print the layout JSON that a seed generates.
    Layout {
        /// Layout seed.
        #[arg(long)]
        seed: u64,
    },
    /// Replay an action file; prints JSON Lines (t = 0 first, then one line per step).
    Replay {
        #[command(flatten)]
        start: Start,
        /// JSON file `[[a0,a1,a2], ...]`.
        #[arg(long)]
        actions: PathBuf,
    },
    /// Draw the grid (after the actions, if given) as ASCII on stdout and optionally as PNG.
    Render {
        #[command(flatten)]
        start: Start,
        /// JSON file `[[a0,a1,a2], ...]` to apply before drawing.
        #[arg(long)]
        actions: Option<PathBuf>,
        /// Also write a PNG picture here.
        #[arg(long)]
        png: Option<PathBuf>,
    },
    /// Run the scripted reference team on seeded episodes; prints a JSON summary.
    Scripted {
        /// Number of episodes (seeds `seed`, `seed + 1`, ...).
        #[arg(long, default_value_t = 100)]
        episodes: u64,
        /// First seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Write the first episode's actions here (an action file for `replay`/`render`).
        #[arg(long)]
        actions_out: Option<PathBuf>,
    },
}

/// Where the episode starts: a seed's layout or a layout file.
#[derive(Args)]
#[group(required = true, multiple = false)]
pub struct Start {
    /// Generate the layout from this seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Read the layout JSON from this file.
    #[arg(long)]
    layout: Option<PathBuf>,
}

pub fn run(command: TrashCommand) -> Result<()> {
    let config = TrashGridConfig::default();
    match command {
        TrashCommand::Layout { seed } => {
            let layout = TrashLayout::generate(seed, &config).context("generating the layout")?;
            println!("{}", layout.to_json());
        }
        TrashCommand::Replay { start, actions } => {
            let mut env = start_env(&config, &start)?;
            let actions = read_actions(&actions)?;
            let mut out = String::new();
            push_line(&mut out, &first_line(&env))?;
            let ignored = replay(&mut env, &actions, |env, result| {
                push_line(&mut out, &step_line(env, result))
            })?;
            print!("{out}");
            report_ignored(&actions.path, ignored, env.step_count());
        }
        TrashCommand::Render {
            start,
            actions,
            png,
        } => {
            let mut env = start_env(&config, &start)?;
            if let Some(path) = actions {
                let actions = read_actions(&path)?;
                let ignored = replay(&mut env, &actions, |_, _| Ok(()))?;
                report_ignored(&actions.path, ignored, env.step_count());
            }
            if let Some(path) = &png {
                check_png_path(path)?;
            }
            print!("{}", render::ascii(&env));
            if let Some(path) = png {
                write_png(&env, &path)?;
                eprintln!("wrote {}", path.display());
            }
        }
        TrashCommand::Scripted {
            episodes,
            seed,
            actions_out,
        } => scripted(&config, episodes, seed, actions_out.as_deref())?,
    }
    Ok(())
}

#[derive(Serialize)]
struct ScriptedSummary {
    episodes: u64,
    first_seed: u64,
    full_clear_rate: f64,
    mean_steps: f64,
    mean_team_return: f64,
    mean_collisions: f64,
}

fn scripted(
    config: &TrashGridConfig,
    episodes: u64,
    first_seed: u64,
    actions_out: Option<&Path>,
) -> Result<()> {
    if episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let mut env = TrashGrid::new(config.clone()).context("building the Trash-Grid")?;
    let mut team = ScriptedTeam::new(config);
    let (mut cleared, mut steps, mut ret, mut collisions) = (0u64, 0u64, 0.0f64, 0u64);
    let mut joint = vec![0 as Action; env.n_agents()];
    for k in 0..episodes {
        env.reset_in_place(first_seed.wrapping_add(k));
        team.reset();
        let mut recorded = Vec::new();
        while env.is_running() {
            team.act(&env, &mut joint);
            let result = env.step(&joint).context("stepping the scripted team")?;
            ret += f64::from(global_reward(&result.rewards));
            collisions += result.infos.iter().filter(|i| i.collided).count() as u64;
            if k == 0 {
                recorded.push(joint.clone());
            }
        }
        cleared += u64::from(env.status().terminated);
        steps += u64::from(env.step_count());
        if let (0, Some(path)) = (k, actions_out) {
            fs::write(path, serde_json::to_string(&recorded)?)
                .with_context(|| format!("writing {}", path.display()))?;
        }
    }
    let n = episodes as f64;
    let summary = ScriptedSummary {
        episodes,
        first_seed,
        full_clear_rate: cleared as f64 / n,
        mean_steps: steps as f64 / n,
        mean_team_return: ret / n,
        mean_collisions: collisions as f64 / n,
    };
    println!("{}", serde_json::to_string(&summary)?);
    Ok(())
}

fn start_env(config: &TrashGridConfig, start: &Start) -> Result<TrashGrid> {
    let mut env = TrashGrid::new(config.clone()).context("building the Trash-Grid")?;
    match (&start.seed, &start.layout) {
        (Some(seed), _) => env.reset_in_place(*seed),
        (None, Some(path)) => {
            let text = fs::read_to_string(path)
                .with_context(|| format!("reading the layout file {}", path.display()))?;
            let layout = TrashLayout::from_json(&text, config)
                .with_context(|| format!("layout file {}", path.display()))?;
            env.reset_with_layout(&layout)
                .with_context(|| format!("layout file {}", path.display()))?;
        }
        (None, None) => bail!("give --seed S or --layout FILE"),
    }
    Ok(env)
}

/// An action file: its path (for messages) and its joint actions, not yet range-checked
/// (actions after the episode's end are ignored, so they are checked only when used).
struct ActionFile {
    path: PathBuf,
    steps: Vec<Vec<i64>>,
}

fn read_actions(path: &Path) -> Result<ActionFile> {
    let text = fs::read_to_string(path)
        .with_context(|| format!("reading the actions file {}", path.display()))?;
    let steps: Vec<Vec<i64>> = serde_json::from_str(&text).with_context(|| {
        format!(
            "actions file {}: expected JSON [[a0,a1,...], ...] with integer actions",
            path.display()
        )
    })?;
    Ok(ActionFile {
        path: path.to_owned(),
        steps,
    })
}

impl ActionFile {
    /// Step `k`'s joint action: one action per agent, each in 0..=5.
    fn joint(&self, k: usize, n_agents: usize) -> Result<Vec<Action>> {
        let step = &self.steps[k];
        if step.len() != n_agents {
            bail!(
                "actions file {}: step {} (entry {k}) has {} actions, expected {n_agents} (one per agent)",
                self.path.display(),
                k + 1,
                step.len()
            );
        }
        step.iter()
            .enumerate()
            .map(|(agent, &a)| match Action::try_from(a) {
                Ok(a) if usize::from(a) < N_ACTIONS => Ok(a),
                _ => bail!(
                    "actions file {}: step {} (entry {k}), agent {agent}: action {a} is outside 0..={}",
                    self.path.display(),
                    k + 1,
                    N_ACTIONS - 1
                ),
            })
            .collect()
    }
}

/// The outcome of one replayed step.
struct Stepped {
    rewards: Vec<f32>,
    terminated: bool,
    truncated: bool,
    achieved: Vec<u8>,
}

/// Steps through `actions` until they run out or the episode ends, calling `each` per step;
/// returns how many steps of the file came after the episode's end (ignored, SPEC §2.1 rule 10).
fn replay(
    env: &mut TrashGrid,
    actions: &ActionFile,
    mut each: impl FnMut(&TrashGrid, &Stepped) -> Result<()>,
) -> Result<usize> {
    for k in 0..actions.steps.len() {
        let joint = actions.joint(k, env.n_agents())?;
        let result = env
            .step(&joint)
            .with_context(|| format!("step {} (actions entry {k})", k + 1))?;
        let stepped = Stepped {
            rewards: result.rewards,
            terminated: result.terminated[0],
            truncated: result.truncated[0],
            achieved: result.infos.iter().map(StepInfo::achieved).collect(),
        };
        each(env, &stepped)?;
        if stepped.terminated || stepped.truncated {
            return Ok(actions.steps.len() - k - 1);
        }
    }
    Ok(0)
}

/// Says on stderr that the end of an action file went unused (SPEC §2.1 rule 10 ignores it; a
/// user who meant a longer episode must still hear of it).
pub fn report_ignored(path: &Path, ignored: usize, ended_at: u32) {
    if ignored > 0 {
        eprintln!(
            "note: the episode ended at step {ended_at}; the last {ignored} step(s) of {} were ignored (SPEC §2.1 rule 10)",
            path.display()
        );
    }
}

/// A `--png` destination must be a file: a directory would leave the temporary file behind
/// when the rename fails.
pub fn check_png_path(path: &Path) -> Result<()> {
    if path.is_dir() {
        bail!(
            "--png {} is a directory: give a file name, e.g. {}",
            path.display(),
            path.join("grid.png").display()
        );
    }
    Ok(())
}

/// Observations and states are integers (SPEC §2.1 rule 7) and are printed as such.
fn ints(v: &[f32]) -> Vec<i32> {
    v.iter().map(|&x| x as i32).collect()
}

#[derive(Serialize)]
struct FirstLine {
    t: u32,
    obs: Vec<Vec<i32>>,
    state: Vec<i32>,
}

#[derive(Serialize)]
struct StepLine<'a> {
    t: u32,
    obs: Vec<Vec<i32>>,
    rewards: &'a [f32],
    terminated: bool,
    truncated: bool,
    achieved: &'a [u8],
    state: Vec<i32>,
}

fn first_line(env: &TrashGrid) -> FirstLine {
    FirstLine {
        t: env.step_count(),
        obs: env.observations().iter().map(|o| ints(o)).collect(),
        state: ints(&env.state()),
    }
}

fn step_line<'a>(env: &TrashGrid, s: &'a Stepped) -> StepLine<'a> {
    StepLine {
        t: env.step_count(),
        obs: env.observations().iter().map(|o| ints(o)).collect(),
        rewards: &s.rewards,
        terminated: s.terminated,
        truncated: s.truncated,
        achieved: &s.achieved,
        state: ints(&env.state()),
    }
}

fn push_line(out: &mut String, line: &impl Serialize) -> Result<()> {
    out.push_str(&serde_json::to_string(line).context("encoding a JSON line")?);
    out.push('\n');
    Ok(())
}

/// Writes the PNG next to its destination first, then renames, so a failure leaves no half file.
fn write_png(env: &TrashGrid, path: &Path) -> Result<()> {
    let tmp = path.with_extension("png.tmp");
    let mut bytes = Vec::new();
    render::write_png(env, &mut bytes).context("encoding the PNG")?;
    let written = fs::write(&tmp, bytes)
        .with_context(|| format!("writing {}", tmp.display()))
        .and_then(|()| {
            fs::rename(&tmp, path)
                .with_context(|| format!("moving {} to {}", tmp.display(), path.display()))
        });
    if written.is_err() {
        // Never leave the temporary file behind (a full disk, a destination that appeared as a
        // directory, a read-only folder).
        let _ = fs::remove_file(&tmp);
    }
    written
}
