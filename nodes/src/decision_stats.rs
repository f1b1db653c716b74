//! How long the robots' and the coordinator's per-step decisions take, for the `gmah-launch
//! --json` summary (`robot_decision_us_median`, `robot_decision_us_p99`,
//! `coordinator_decision_us_median`, `coordinator_decision_us_p99`).
//!
//! Each node keeps a [`Histogram`] of its decision times for its whole life (bounded memory,
//! however long the run) and, when [`DIR_ENV`] names a folder, writes it there as JSON when it
//! exits cleanly ([`write_at_exit`]). `gmah-launch` creates that folder, reads every file after
//! all nodes have ended ([`read_dir`]) and merges them, so the figures are over all robots and
//! steps. A node killed without a chance to exit (SIGKILL) leaves no file; its decisions are
//! missing from the figures, which the summary shows through `robot_decision_count`.
//!
//! What is timed (the same work as `nodes/benches/decision.rs`):
//! - robot: `RobotCore::act` (features, low-level forward, action mask, sampling), once per
//!   step;
//! - coordinator: every `CoordinatorCore` call a step's samples cause (each robot's observation
//!   and status: goal values, trigger, feasibility mask, choice; the state; the mixer), summed
//!   per step stamp ([`StepTimer`]).

use std::path::Path;
use std::time::Duration;

use anyhow::Context as _;
use gmah_msgs::Stamp;
use serde::{Deserialize, Serialize};

/// The environment variable naming the folder the nodes write their decision times into.
pub const DIR_ENV: &str = "GMAH_DECISION_STATS_DIR";

/// Lower edge of the first bucket, in µs.
const LO_US: f64 = 0.01;
/// Bucket width ratio: quantiles are exact to half of 1%.
const RATIO: f64 = 1.01;
/// Buckets from 0.01 µs to past 100 s.
const BUCKETS: usize = 2320;

/// Durations in log-spaced buckets (1% wide), from 0.01 µs to 100 s (shorter ones count in the
/// first bucket, longer ones in the last).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Histogram {
    counts: Vec<u64>,
}

impl Default for Histogram {
    fn default() -> Self {
        Histogram {
            counts: vec![0; BUCKETS],
        }
    }
}

fn bucket_of(us: f64) -> usize {
    if us.is_nan() || us <= LO_US {
        return 0;
    }
    (((us / LO_US).ln() / RATIO.ln()) as usize).min(BUCKETS - 1)
}

/// The middle (geometric) of bucket `k`, in µs.
fn middle_of(k: usize) -> f64 {
    LO_US * RATIO.powf(k as f64 + 0.5)
}

impl Histogram {
    pub fn record(&mut self, d: Duration) {
        self.record_us(d.as_secs_f64() * 1e6);
    }

    pub fn record_us(&mut self, us: f64) {
        self.counts[bucket_of(us)] += 1;
    }

    pub fn count(&self) -> u64 {
        self.counts.iter().sum()
    }

    pub fn merge(&mut self, other: &Histogram) {
        for (a, b) in self.counts.iter_mut().zip(&other.counts) {
            *a += b;
        }
    }

    /// The `q` quantile (0..=1) in µs (the middle of its bucket), `None` when empty. Same rank
    /// rule as `node::median_p99`: the `ceil(q n)`-th smallest value.
    pub fn quantile(&self, q: f64) -> Option<f64> {
        let n = self.count();
        if n == 0 {
            return None;
        }
        let rank = ((q * n as f64).ceil() as u64).clamp(1, n);
        let mut seen = 0;
        for (k, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                return Some(middle_of(k));
            }
        }
        None
    }
}

/// A node's file: its role and the non-empty buckets.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct File {
    role: String,
    node: String,
    /// `(bucket, count)` for every non-empty bucket.
    buckets: Vec<(usize, u64)>,
}

impl File {
    /// The file of `node` (a `role` node) holding `h`.
    fn of(role: &str, node: &str, h: &Histogram) -> Self {
        File {
            role: role.into(),
            node: node.into(),
            buckets: h
                .counts
                .iter()
                .enumerate()
                .filter(|(_, &c)| c > 0)
                .map(|(k, &c)| (k, c))
                .collect(),
        }
    }
}

/// Robot or coordinator.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Robot,
    Coordinator,
}

impl Role {
    fn as_str(self) -> &'static str {
        match self {
            Role::Robot => "robot",
            Role::Coordinator => "coordinator",
        }
    }
}

/// Writes `h` into the folder named by [`DIR_ENV`] (nothing when it is not set), as
/// `<role>-<pid>.json`, through a temporary file so a reader never sees half of one.
pub fn write_at_exit(role: Role, node: &str, h: &Histogram) -> anyhow::Result<()> {
    let Some(dir) = std::env::var_os(DIR_ENV) else {
        return Ok(());
    };
    let dir = Path::new(&dir);
    let file = File::of(role.as_str(), node, h);
    let name = format!("{}-{}", role.as_str(), std::process::id());
    let tmp = dir.join(format!(".{name}.tmp"));
    let path = dir.join(format!("{name}.json"));
    let text = serde_json::to_string(&file)?;
    std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &path).with_context(|| format!("renaming to {}", path.display()))?;
    Ok(())
}

/// Every node's file in `dir`, merged per role: `(robots, coordinators)`. A file that cannot be
/// read is an error naming it.
pub fn read_dir(dir: &Path) -> anyhow::Result<(Histogram, Histogram)> {
    let (mut robots, mut coordinators) = (Histogram::default(), Histogram::default());
    let entries = std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))?;
    for entry in entries {
        let path = entry?.path();
        if path.extension().is_none_or(|e| e != "json") {
            continue;
        }
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {}", path.display()))?;
        let file: File = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a decision-stats file", path.display()))?;
        let into = match file.role.as_str() {
            "robot" => &mut robots,
            "coordinator" => &mut coordinators,
            other => anyhow::bail!("{}: unknown role `{other}`", path.display()),
        };
        for (k, c) in file.buckets {
            if k >= BUCKETS {
                anyhow::bail!("{}: bucket {k} out of range 0..{BUCKETS}", path.display());
            }
            into.counts[k] += c;
        }
    }
    Ok((robots, coordinators))
}

/// The summary's fields from the merged histograms (`null` where nothing was measured).
pub fn summary_fields(
    robots: &Histogram,
    coordinators: &Histogram,
) -> serde_json::Map<String, serde_json::Value> {
    let mut m = serde_json::Map::new();
    let q = |h: &Histogram, q: f64| serde_json::json!(h.quantile(q));
    m.insert("robot_decision_us_median".into(), q(robots, 0.5));
    m.insert("robot_decision_us_p99".into(), q(robots, 0.99));
    m.insert("robot_decision_count".into(), robots.count().into());
    m.insert(
        "coordinator_decision_us_median".into(),
        q(coordinators, 0.5),
    );
    m.insert("coordinator_decision_us_p99".into(), q(coordinators, 0.99));
    m.insert(
        "coordinator_decision_count".into(),
        coordinators.count().into(),
    );
    m
}

/// Sums the time of every call that belongs to one step stamp and records the sum when a
/// later stamp begins (or at [`StepTimer::flush`]), for steps in which something was decided
/// (an episode's terminal observation, which needs no decision, is not a decision step).
///
/// Each step is recorded once. A message of a step already recorded can still come in after the
/// next step's (a robot whose status was delayed acts on its subgoal timeout, SPEC 4.2, the sim
/// steps, and the status arrives late): its time is not recorded again, so the count stays one
/// per step.
#[derive(Debug, Default)]
pub struct StepTimer {
    current: Option<(Stamp, Duration, bool)>,
    /// The last steps recorded, newest last.
    recorded: std::collections::VecDeque<Stamp>,
    pub histogram: Histogram,
}

/// How many recorded steps [`StepTimer`] remembers (late messages come at most a step or two
/// late; the lockstep moves on only after every robot acted).
const RECENT_STEPS: usize = 16;

impl StepTimer {
    /// Adds `d` to step `stamp`'s total; `decided`: the call decided something.
    pub fn add(&mut self, stamp: Stamp, d: Duration, decided: bool) {
        match &mut self.current {
            Some((s, total, any)) if *s == stamp => {
                *total += d;
                *any |= decided;
            }
            _ if self.recorded.contains(&stamp) => {} // a late message of a recorded step
            _ => {
                self.flush();
                self.current = Some((stamp, d, decided));
            }
        }
    }

    /// Records the running step's total.
    pub fn flush(&mut self) {
        if let Some((stamp, total, true)) = self.current.take() {
            self.histogram.record(total);
            if self.recorded.len() == RECENT_STEPS {
                self.recorded.pop_front();
            }
            self.recorded.push_back(stamp);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_are_within_a_bucket() {
        let mut h = Histogram::default();
        assert_eq!(h.quantile(0.5), None);
        for us in 1..=1000 {
            h.record_us(us as f64);
        }
        let median = h.quantile(0.5).unwrap();
        let p99 = h.quantile(0.99).unwrap();
        assert!((median / 500.0 - 1.0).abs() < 0.01, "{median}");
        assert!((p99 / 990.0 - 1.0).abs() < 0.01, "{p99}");
        // Out of range values land in the end buckets, never panic.
        h.record_us(f64::NAN);
        h.record_us(-3.0);
        h.record_us(1e30);
        assert_eq!(h.count(), 1003);
    }

    #[test]
    fn files_round_trip_and_merge_per_role() {
        let dir = std::env::temp_dir().join(format!("gmah-decisions-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut h = Histogram::default();
        h.record_us(5.0);
        h.record_us(7.0);
        let file = |role: &str, name: &str, h: &Histogram| {
            let f = File::of(role, name, h);
            std::fs::write(
                dir.join(format!("{name}.json")),
                serde_json::to_string(&f).unwrap(),
            )
            .unwrap();
        };
        file("robot", "a", &h);
        file("robot", "b", &h);
        file("coordinator", "c", &h);
        let (r, c) = read_dir(&dir).unwrap();
        assert_eq!((r.count(), c.count()), (4, 2));
        let fields = summary_fields(&r, &c);
        assert!(fields["robot_decision_us_median"].as_f64().unwrap() > 4.9);
        std::fs::write(dir.join("bad.json"), "{").unwrap();
        let err = read_dir(&dir).unwrap_err();
        assert!(format!("{err:#}").contains("bad.json"), "{err:#}");
        std::fs::remove_dir_all(&dir).unwrap();
        let empty = summary_fields(&Histogram::default(), &Histogram::default());
        assert!(empty["coordinator_decision_us_median"].is_null());
    }

    #[test]
    fn step_timer_sums_per_stamp() {
        let mut t = StepTimer::default();
        t.add(Stamp::new(0, 0), Duration::from_micros(3), false);
        t.add(Stamp::new(0, 0), Duration::from_micros(4), true);
        t.add(Stamp::new(0, 1), Duration::from_micros(10), true);
        // A terminal observation: nothing decided, not recorded.
        t.add(Stamp::new(0, 2), Duration::from_micros(1), false);
        t.flush();
        assert_eq!(t.histogram.count(), 2);
        let m = t.histogram.quantile(0.0).unwrap();
        assert!((m / 7.0 - 1.0).abs() < 0.01, "{m}");
    }

    /// A late message of a step already recorded (after the next step began) is not a second
    /// record of that step, and the next step's total goes on.
    #[test]
    fn step_timer_records_each_step_once() {
        let mut t = StepTimer::default();
        t.add(Stamp::new(0, 5), Duration::from_micros(4), true);
        t.add(Stamp::new(0, 6), Duration::from_micros(2), false); // step 6 begins: 5 recorded
        t.add(Stamp::new(0, 5), Duration::from_micros(9), true); // late status of step 5
        t.add(Stamp::new(0, 6), Duration::from_micros(3), true);
        t.flush();
        assert_eq!(t.histogram.count(), 2);
        let max = t.histogram.quantile(1.0).unwrap();
        assert!((max / 5.0 - 1.0).abs() < 0.02, "step 6 = 2 + 3 us: {max}");
    }
}
