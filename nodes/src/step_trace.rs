//! Where a lockstep step's time goes: each node marks the moments a step passes through it
//! (sample received, decided, published), and `scripts/bench-lockstep` lines the marks of all
//! nodes up per step into hops, processing and publishing times (nodes/README.md, "Lockstep
//! speed").
//!
//! Off unless [`DIR_ENV`] names a folder: then every [`mark`] appends `(event, agent, episode,
//! step, wall-clock ns)` to a per-process buffer (at most [`MAX_MARKS`], so a long run cannot
//! grow it without bound), and [`write_at_exit`] writes it as `<node>-<pid>.jsonl`. Off, a mark
//! costs one relaxed atomic load. The wall clock (not `Instant`) is what lines up marks of
//! different processes; they all run on one machine.

use std::path::Path;
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::Mutex;
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::Context as _;
use gmah_msgs::Stamp;

/// The environment variable naming the folder the nodes write their marks into.
pub const DIR_ENV: &str = "GMAH_STEP_TRACE_DIR";

/// Most marks one process keeps (about 16 MB).
pub const MAX_MARKS: usize = 500_000;

/// The moments a step passes through a node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Event {
    /// sim: the step begins (actions of the previous step in, env stepped).
    SimBegin,
    /// sim: the visualization samples are published.
    SimViz,
    /// sim: state and observations are published.
    SimPublished,
    /// sim: robot `agent`'s action is in.
    SimAction,
    /// robot: its observation came out of the inbox.
    RobotObs,
    /// robot: its status is published.
    RobotStatus,
    /// robot: its command came out of the inbox.
    RobotCommand,
    /// robot: the action is decided.
    RobotDecided,
    /// robot: the action is published.
    RobotAction,
    /// coordinator: robot `agent`'s observation came out of the inbox.
    CoordObs,
    /// coordinator: robot `agent`'s status came out of the inbox.
    CoordStatus,
    /// coordinator: robot `agent`'s command is decided.
    CoordDecided,
    /// coordinator: robot `agent`'s command is published.
    CoordCommand,
}

impl Event {
    fn name(self) -> &'static str {
        match self {
            Event::SimBegin => "sim_begin",
            Event::SimViz => "sim_viz",
            Event::SimPublished => "sim_published",
            Event::SimAction => "sim_action",
            Event::RobotObs => "robot_obs",
            Event::RobotStatus => "robot_status",
            Event::RobotCommand => "robot_command",
            Event::RobotDecided => "robot_decided",
            Event::RobotAction => "robot_action",
            Event::CoordObs => "coord_obs",
            Event::CoordStatus => "coord_status",
            Event::CoordDecided => "coord_decided",
            Event::CoordCommand => "coord_command",
        }
    }
}

/// 0 unknown, 1 off, 2 on.
static STATE: AtomicU8 = AtomicU8::new(0);
/// `(event, agent, episode, step, ns)`.
type Mark = (Event, u8, u32, u32, u64);
static MARKS: Mutex<Vec<Mark>> = Mutex::new(Vec::new());

fn on() -> bool {
    match STATE.load(Ordering::Relaxed) {
        0 => {
            let on = std::env::var_os(DIR_ENV).is_some();
            STATE.store(if on { 2 } else { 1 }, Ordering::Relaxed);
            on
        }
        s => s == 2,
    }
}

/// Marks `event` of robot `agent` (255 for the sim's own events) at step `stamp`, now.
pub fn mark(event: Event, agent: u8, stamp: Stamp) {
    if !on() {
        return;
    }
    let ns = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    let mut marks = MARKS.lock().unwrap_or_else(|e| e.into_inner());
    if marks.len() < MAX_MARKS {
        marks.push((event, agent, stamp.episode, stamp.step, ns));
    }
}

/// Writes this process's marks to `<dir>/<node>-<pid>.jsonl` (nothing when tracing is off).
pub fn write_at_exit(node: &str) -> anyhow::Result<()> {
    let Some(dir) = std::env::var_os(DIR_ENV) else {
        return Ok(());
    };
    let marks = std::mem::take(&mut *MARKS.lock().unwrap_or_else(|e| e.into_inner()));
    let mut text = String::with_capacity(marks.len() * 64);
    for (event, agent, episode, step, ns) in marks {
        text.push_str(&format!(
            "{{\"node\":\"{node}\",\"event\":\"{}\",\"agent\":{agent},\"episode\":{episode},\"step\":{step},\"ns\":{ns}}}\n",
            event.name()
        ));
    }
    let safe: String = node
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    let path = Path::new(&dir).join(format!("{safe}-{}.jsonl", std::process::id()));
    std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))
}
