//! Training logs: one CSV row per update in the run folder (CleanRL metric names), and an
//! indicatif progress bar with the recent return and speed (hidden with `--quiet`).

use std::collections::VecDeque;
use std::io::Write;
use std::path::{Path, PathBuf};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::error::{Result, TrainerError};
use crate::pool::Episode;

/// Where training time goes (seconds, summed over a run).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Timing {
    /// Environment stepping (incl. auto-reset and observation writing).
    pub env: f64,
    /// Policy forward passes during rollouts.
    pub forward: f64,
    /// Gradient updates (loss, backward, optimiser).
    pub update: f64,
    /// Everything else (normalisation, GAE, logging, checkpoints).
    pub other: f64,
}

/// CSV columns, in order.
pub const COLUMNS: [&str; 11] = [
    "global_step",
    "charts/episodic_return",
    "charts/episodic_length",
    "charts/success_rate",
    "losses/value_loss",
    "losses/policy_loss",
    "losses/entropy",
    "losses/approx_kl",
    "charts/learning_rate",
    "perf/steps_per_s",
    "charts/episodic_return_min",
];

/// One update's metrics. Episode statistics are over the episodes finished in the last
/// [`EpisodeWindow`] (NaN before the first finishes).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Row {
    pub global_step: u64,
    pub episodic_return: f64,
    pub episodic_length: f64,
    pub success_rate: f64,
    pub value_loss: f64,
    pub policy_loss: f64,
    pub entropy: f64,
    pub approx_kl: f64,
    pub learning_rate: f64,
    pub steps_per_s: f64,
}

/// The loss terms of one update (host floats, for logging).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LossStats {
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
    pub approx_kl: f64,
    pub clip_frac: f64,
}

impl Row {
    /// The row of an update: the window's episode statistics and the update's losses.
    pub fn of_update(
        global_step: u64,
        window: &EpisodeWindow,
        losses: &LossStats,
        learning_rate: f64,
        steps_per_s: f64,
    ) -> Self {
        let (episodic_return, episodic_length, success_rate) = window.stats();
        Row {
            global_step,
            episodic_return,
            episodic_length,
            success_rate,
            value_loss: losses.value_loss,
            policy_loss: losses.policy_loss,
            entropy: losses.entropy,
            approx_kl: losses.approx_kl,
            learning_rate,
            steps_per_s,
        }
    }

    fn values(&self) -> [f64; 10] {
        [
            self.global_step as f64,
            self.episodic_return,
            self.episodic_length,
            self.success_rate,
            self.value_loss,
            self.policy_loss,
            self.entropy,
            self.approx_kl,
            self.learning_rate,
            self.steps_per_s,
        ]
    }
}

/// The last `cap` finished episodes (CleanRL logs each episode; we average a window per update).
///
/// Statistics are NaN until the window is full: the first episodes to finish are the short
/// ones, which for DoorKey are the successes, so a partly filled window overstates the return
/// early in training (it made PPO look like it reached 0.9 in its first update).
#[derive(Debug, Clone)]
pub struct EpisodeWindow {
    cap: usize,
    eps: VecDeque<Episode>,
}

impl EpisodeWindow {
    pub fn new(cap: usize) -> Self {
        EpisodeWindow {
            cap: cap.max(1),
            eps: VecDeque::new(),
        }
    }

    pub fn push(&mut self, e: Episode) {
        if self.eps.len() == self.cap {
            self.eps.pop_front();
        }
        self.eps.push_back(e);
    }

    pub fn extend(&mut self, es: &[Episode]) {
        es.iter().for_each(|&e| self.push(e));
    }

    /// The episodes in the window, oldest first (saved in checkpoints).
    pub fn episodes(&self) -> Vec<Episode> {
        self.eps.iter().copied().collect()
    }

    /// Whether `cap` episodes have been seen.
    pub fn is_full(&self) -> bool {
        self.eps.len() >= self.cap
    }

    /// Lowest return in the window (NaN until full).
    pub fn min_return(&self) -> f64 {
        if !self.is_full() {
            return f64::NAN;
        }
        self.eps
            .iter()
            .map(|e| e.ret as f64)
            .fold(f64::NAN, |m, r| if m.is_nan() || r < m { r } else { m })
    }

    /// (mean return, mean length, success rate), NaN until full.
    pub fn stats(&self) -> (f64, f64, f64) {
        if !self.is_full() {
            return (f64::NAN, f64::NAN, f64::NAN);
        }
        let n = self.eps.len() as f64;
        let r = self.eps.iter().map(|e| e.ret as f64).sum::<f64>() / n;
        let l = self.eps.iter().map(|e| e.len as f64).sum::<f64>() / n;
        let s = self.eps.iter().filter(|e| e.success).count() as f64 / n;
        (r, l, s)
    }
}

/// The CSV file of a run. On resume, rows past the checkpoint's step are dropped (they were
/// written after the last checkpoint and will be produced again).
pub struct CsvLog {
    path: PathBuf,
    file: std::fs::File,
}

impl CsvLog {
    pub fn open(path: &Path, resume_step: Option<u64>) -> Result<Self> {
        let io = |e| TrainerError::io(path, e);
        let mut keep = String::new();
        if let (Some(step), true) = (resume_step, path.is_file()) {
            let text = std::fs::read_to_string(path).map_err(io)?;
            for (i, line) in text.lines().enumerate() {
                let s: Option<f64> = line.split(',').next().and_then(|v| v.parse().ok());
                if i == 0 || s.is_some_and(|s| s <= step as f64) {
                    keep.push_str(line);
                    keep.push('\n');
                }
            }
        }
        if keep.is_empty() {
            keep = COLUMNS.join(",") + "\n";
        }
        // Atomically: a full disk must not truncate the rows already logged.
        crate::harness::checkpoint::write_atomic(path, keep.as_bytes())?;
        let file = std::fs::OpenOptions::new()
            .append(true)
            .open(path)
            .map_err(io)?;
        Ok(CsvLog {
            path: path.to_path_buf(),
            file,
        })
    }

    /// Writes a row; the `charts/episodic_return_min` column is left NaN.
    pub fn write(&mut self, row: &Row) -> Result<()> {
        self.write_with_min(row, f64::NAN)
    }

    /// Writes a row with the window-minimum return (the paper's "min reward" curve).
    pub fn write_with_min(&mut self, row: &Row, min_return: f64) -> Result<()> {
        let mut vals = row.values().to_vec();
        vals.push(min_return);
        let line: Vec<String> = vals
            .iter()
            .enumerate()
            .map(|(i, v)| {
                if i == 0 {
                    format!("{v}")
                } else {
                    format!("{v:.6}")
                }
            })
            .collect();
        writeln!(self.file, "{}", line.join(",")).map_err(|e| TrainerError::io(&self.path, e))
    }
}

/// Reads a metrics CSV back as `(column names, rows)`.
pub fn read_csv(path: &Path) -> Result<(Vec<String>, Vec<Vec<f64>>)> {
    let text = std::fs::read_to_string(path).map_err(|e| TrainerError::io(path, e))?;
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .unwrap_or_default()
        .split(',')
        .map(str::to_string)
        .collect();
    let rows = lines
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            l.split(',')
                .map(|v| v.parse().unwrap_or(f64::NAN))
                .collect()
        })
        .collect();
    Ok((header, rows))
}

/// The terminal progress bar (frames done of the budget, recent return, frames/s).
pub struct Progress {
    bar: ProgressBar,
}

impl Progress {
    pub fn new(total: u64, label: &str, quiet: bool) -> Self {
        let bar = if quiet {
            ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::hidden())
        } else {
            ProgressBar::new(total)
        };
        let style = ProgressStyle::with_template(
            "{prefix} [{elapsed_precise}] {bar:30} {pos}/{len} frames {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar());
        bar.set_style(style);
        bar.set_prefix(label.to_string());
        Progress { bar }
    }

    pub fn update(&self, row: &Row) {
        self.bar.set_position(row.global_step);
        self.bar.set_message(format!(
            "return {:.3} | success {:.2} | {:.0} frames/s",
            row.episodic_return, row.success_rate, row.steps_per_s
        ));
    }

    pub fn finish(&self) {
        self.bar.finish();
    }
}
