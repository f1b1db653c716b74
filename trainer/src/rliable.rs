//! The statistics a deep-RL reviewer expects, with the definitions of `rliable` (Agarwal et al.
//! 2021, "Deep Reinforcement Learning at the Edge of the Statistical Precipice", NeurIPS;
//! `google-research/rliable`, `rliable/metrics.py` and `rliable/library.py`, version 1.2.0):
//! aggregate scores (mean, median, interquartile mean, optimality gap), stratified-bootstrap
//! percentile confidence intervals, the probability of improvement and performance profiles.
//!
//! Scores are rliable's `num_runs x num_tasks` matrix ([`Scores`]); our experiments have one task
//! (Trash-Grid), so the runs are the seeds. The definitions, as rliable computes them:
//!
//! - [`mean`]: `aggregate_mean`, the mean over tasks of the per-task mean over runs.
//! - [`median`]: `aggregate_median`, the median over tasks of the per-task mean over runs. With one
//!   task this is the mean of the runs, not their median; rliable does the same.
//! - [`iqm`]: `aggregate_iqm`, `scipy.stats.trim_mean(scores, 0.25, axis=None)`: all
//!   `runs x tasks` scores flattened, sorted, `floor(n / 4)` cut from each end, the rest averaged
//!   (so with fewer than 4 scores nothing is cut).
//! - [`optimality_gap`]: `aggregate_optimality_gap`, `gamma - mean(min(scores, gamma))`.
//! - [`probability_of_improvement`]: P(X > Y) per task as the Mann-Whitney U statistic of X over Y
//!   divided by `n_x * n_y` (a tie counts 1/2), averaged over tasks; X and Y may have different
//!   numbers of runs.
//! - [`score_distribution`]: the run-score distribution of `create_performance_profile` (its
//!   default, `use_score_distribution=True`): for each threshold `tau`, the fraction of all
//!   `runs x tasks` scores strictly greater than `tau`.
//! - Intervals ([`interval_estimates`], [`interval_estimates_pair`]): `get_interval_estimates` with
//!   `method='percentile'`, `task_bootstrap=False`. Each replication resamples, for every task
//!   independently, `num_runs` runs with replacement (rliable's `StratifiedBootstrap`; for two
//!   score sets, each set independently, `StratifiedIndependentBootstrap`), recomputes the
//!   statistic, and the interval is the `(1 - c) / 2` and `(1 + c) / 2` percentiles of the
//!   replications with numpy's default linear interpolation (`arch`'s `conf_int`).
//!
//! The bootstrap draws from one seeded ChaCha8 stream (`core::rng::rng_for`), so an interval is a
//! pure function of (scores, statistic, [`Bootstrap`]). rliable draws from numpy's global RNG, so
//! its intervals agree with ours only up to Monte-Carlo error; `scripts/check_rliable.py` compares
//! the two.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::core::rng::rng_for;
use crate::error::{Result, TrainerError};

/// Bootstrap replications by default: rliable's `create_performance_profile` default, cheap
/// enough for every call. rliable's `get_interval_estimates` defaults to 50,000, which its README
/// examples use for the aggregates and the probability of improvement; pass that for final
/// tables.
pub const DEFAULT_REPS: usize = 2000;

/// The RNG stream id of the bootstrap (any fixed value; it keeps the bootstrap's draws apart from
/// a run's other streams when a caller reuses a run seed).
const BOOTSTRAP_STREAM: u64 = 0x0b00_7571_ab1e;

fn bad(msg: impl Into<String>) -> TrainerError {
    TrainerError::Stats(msg.into())
}

/// Scores of one method: `num_runs x num_tasks`, rliable's layout (`scores[run][task]`), every
/// value finite.
#[derive(Debug, Clone, PartialEq)]
pub struct Scores {
    runs: usize,
    tasks: usize,
    /// Row-major: `data[run * tasks + task]`.
    data: Vec<f64>,
}

impl Scores {
    /// Scores from rows, one per run, each with one score per task.
    pub fn new(rows: &[Vec<f64>]) -> Result<Self> {
        let tasks = match rows.first() {
            None => return Err(bad("scores: no runs (need at least one)")),
            Some(r) if r.is_empty() => return Err(bad("scores: run 0 has no tasks")),
            Some(r) => r.len(),
        };
        let mut data = Vec::with_capacity(rows.len() * tasks);
        for (i, row) in rows.iter().enumerate() {
            if row.len() != tasks {
                return Err(bad(format!(
                    "scores: run {i} has {} task scores, run 0 has {tasks} (the matrix must be \
                     num_runs x num_tasks)",
                    row.len()
                )));
            }
            if let Some((t, v)) = row.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(bad(format!(
                    "scores: run {i}, task {t} is {v} (not finite)"
                )));
            }
            data.extend_from_slice(row);
        }
        Ok(Scores {
            runs: rows.len(),
            tasks,
            data,
        })
    }

    /// Scores of one task: one score per run (per seed).
    pub fn from_runs(runs: &[f64]) -> Result<Self> {
        let rows: Vec<Vec<f64>> = runs.iter().map(|&v| vec![v]).collect();
        Scores::new(&rows)
    }

    /// Number of runs.
    pub fn runs(&self) -> usize {
        self.runs
    }

    /// Number of tasks.
    pub fn tasks(&self) -> usize {
        self.tasks
    }

    /// Score of `run` on `task` (`None` outside the matrix).
    pub fn get(&self, run: usize, task: usize) -> Option<f64> {
        (run < self.runs && task < self.tasks).then(|| self.at(run, task))
    }

    /// Score of `run` on `task`, both in range (callers loop over `runs` and `tasks`).
    fn at(&self, run: usize, task: usize) -> f64 {
        self.data[run * self.tasks + task]
    }

    /// All scores, run-major.
    pub fn flat(&self) -> &[f64] {
        &self.data
    }

    /// The per-task means over runs.
    fn task_means(&self) -> Vec<f64> {
        (0..self.tasks)
            .map(|t| (0..self.runs).map(|r| self.at(r, t)).sum::<f64>() / self.runs as f64)
            .collect()
    }

    /// Writes into `out` (same shape) a stratified resample: for each task independently,
    /// `runs` runs drawn with replacement (rliable's `StratifiedBootstrap.update_indices`, which
    /// draws a `num_runs x num_tasks` index matrix).
    fn resample_into(&self, out: &mut Scores, rng: &mut ChaCha8Rng) {
        for r in 0..self.runs {
            for t in 0..self.tasks {
                let src = rng.gen_range(0..self.runs);
                out.data[r * self.tasks + t] = self.data[src * self.tasks + t];
            }
        }
    }
}

/// Mean over tasks of the per-task mean score (rliable `aggregate_mean`).
pub fn mean(s: &Scores) -> f64 {
    let m = s.task_means();
    m.iter().sum::<f64>() / m.len() as f64
}

/// Median over tasks of the per-task mean score (rliable `aggregate_median`; with one task, the
/// mean of the runs).
pub fn median(s: &Scores) -> f64 {
    let mut m = s.task_means();
    m.sort_by(f64::total_cmp);
    let n = m.len();
    if n % 2 == 1 {
        m[n / 2]
    } else {
        0.5 * (m[n / 2 - 1] + m[n / 2])
    }
}

/// Interquartile mean of all `runs x tasks` scores (rliable `aggregate_iqm`: scipy's
/// `trim_mean(·, 0.25)`, cutting `floor(n / 4)` scores from each end).
pub fn iqm(s: &Scores) -> f64 {
    let mut v = s.data.clone();
    v.sort_by(f64::total_cmp);
    let cut = v.len() / 4;
    let kept = &v[cut..v.len() - cut];
    kept.iter().sum::<f64>() / kept.len() as f64
}

/// Optimality gap at threshold `gamma`: how far the scores, clipped at `gamma`, fall short of it
/// on average (rliable `aggregate_optimality_gap`; lower is better).
pub fn optimality_gap(s: &Scores, gamma: f64) -> f64 {
    gamma - s.data.iter().map(|&v| v.min(gamma)).sum::<f64>() / s.data.len() as f64
}

/// P(X > Y): per task, the Mann-Whitney U statistic of X's runs over Y's (pairs where X is
/// greater, ties counting 1/2) divided by `n_x * n_y`, averaged over tasks (rliable
/// `probability_of_improvement`). Fails if X and Y have different numbers of tasks.
pub fn probability_of_improvement(x: &Scores, y: &Scores) -> Result<f64> {
    if x.tasks != y.tasks {
        return Err(bad(format!(
            "probability of improvement: X has {} tasks, Y has {} (they must be the same tasks)",
            x.tasks, y.tasks
        )));
    }
    Ok(poi_unchecked(x, y))
}

fn poi_unchecked(x: &Scores, y: &Scores) -> f64 {
    let mut total = 0.0;
    for t in 0..x.tasks {
        let mut u = 0.0;
        for i in 0..x.runs {
            let a = x.at(i, t);
            for j in 0..y.runs {
                let b = y.at(j, t);
                u += if a > b {
                    1.0
                } else if a == b {
                    0.5
                } else {
                    0.0
                };
            }
        }
        total += u / (x.runs * y.runs) as f64;
    }
    total / x.tasks as f64
}

/// Run-score distribution: for each `tau`, the fraction of all `runs x tasks` scores strictly
/// above it (rliable `score_distributions`, the default performance profile). Thresholds are
/// checked by [`performance_profile`]; here a NaN threshold gives 0.
pub fn score_distribution(s: &Scores, taus: &[f64]) -> Vec<f64> {
    let n = s.data.len() as f64;
    taus.iter()
        .map(|&tau| s.data.iter().filter(|&&v| v > tau).count() as f64 / n)
        .collect()
}

/// How the bootstrap is run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Bootstrap {
    /// Number of bootstrap replications ([`DEFAULT_REPS`] = 2000, rliable's profile default;
    /// rliable's `get_interval_estimates` default is 50,000).
    pub reps: usize,
    /// Coverage of the interval (0.95, rliable's `confidence_interval_size` default).
    pub confidence: f64,
    /// Seed of the bootstrap's ChaCha8 stream (same seed, same intervals).
    pub seed: u64,
}

impl Default for Bootstrap {
    fn default() -> Self {
        Bootstrap {
            reps: DEFAULT_REPS,
            confidence: 0.95,
            seed: 0,
        }
    }
}

impl Bootstrap {
    fn check(&self) -> Result<()> {
        if self.reps == 0 {
            return Err(bad("bootstrap: reps is 0 (need at least one replication)"));
        }
        if !(self.confidence > 0.0 && self.confidence < 1.0) {
            return Err(bad(format!(
                "bootstrap: confidence {} is not in (0, 1)",
                self.confidence
            )));
        }
        Ok(())
    }
}

/// A point estimate and its bootstrap confidence interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    pub point: f64,
    pub lower: f64,
    pub upper: f64,
}

/// Percentile `q` in [0, 1] of sorted values, with numpy's default (linear) interpolation.
fn percentile_sorted(sorted: &[f64], q: f64) -> f64 {
    let h = q * (sorted.len() - 1) as f64;
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
}

/// Point estimates and percentile intervals from the replications (`reps[k][i]` is replication
/// `k` of output `i`).
fn percentile_intervals(point: Vec<f64>, reps: &[Vec<f64>], confidence: f64) -> Vec<Estimate> {
    let alpha = (1.0 - confidence) / 2.0;
    let mut column = Vec::with_capacity(reps.len());
    point
        .into_iter()
        .enumerate()
        .map(|(i, p)| {
            column.clear();
            column.extend(reps.iter().map(|r| r[i]));
            column.sort_by(f64::total_cmp);
            Estimate {
                point: p,
                lower: percentile_sorted(&column, alpha),
                upper: percentile_sorted(&column, 1.0 - alpha),
            }
        })
        .collect()
}

/// Runs `reps` replications of `one` (which draws a resample and returns the statistic's vector)
/// and checks that every replication has the point estimate's length.
fn replicate(
    point_len: usize,
    bs: &Bootstrap,
    mut one: impl FnMut(&mut ChaCha8Rng) -> Vec<f64>,
) -> Result<Vec<Vec<f64>>> {
    let mut rng = rng_for(bs.seed, BOOTSTRAP_STREAM);
    let mut reps = Vec::with_capacity(bs.reps);
    for k in 0..bs.reps {
        let v = one(&mut rng);
        if v.len() != point_len {
            return Err(bad(format!(
                "bootstrap: the statistic returned {} values on replication {k}, {point_len} on \
                 the data",
                v.len()
            )));
        }
        reps.push(v);
    }
    Ok(reps)
}

/// Stratified-bootstrap percentile intervals of a vector-valued statistic of one score set
/// (rliable `get_interval_estimates` on an array).
pub fn interval_estimates<F>(s: &Scores, stat: F, bs: &Bootstrap) -> Result<Vec<Estimate>>
where
    F: Fn(&Scores) -> Vec<f64>,
{
    bs.check()?;
    let point = stat(s);
    if point.is_empty() {
        return Err(bad("bootstrap: the statistic returned no values"));
    }
    let mut buf = s.clone();
    let reps = replicate(point.len(), bs, |rng| {
        s.resample_into(&mut buf, rng);
        stat(&buf)
    })?;
    Ok(percentile_intervals(point, &reps, bs.confidence))
}

/// Stratified-bootstrap percentile intervals of a statistic of two score sets, each resampled
/// independently (rliable `get_interval_estimates` on a tuple, `StratifiedIndependentBootstrap`).
pub fn interval_estimates_pair<F>(
    x: &Scores,
    y: &Scores,
    stat: F,
    bs: &Bootstrap,
) -> Result<Vec<Estimate>>
where
    F: Fn(&Scores, &Scores) -> Vec<f64>,
{
    bs.check()?;
    let point = stat(x, y);
    if point.is_empty() {
        return Err(bad("bootstrap: the statistic returned no values"));
    }
    let (mut bx, mut by) = (x.clone(), y.clone());
    let reps = replicate(point.len(), bs, |rng| {
        x.resample_into(&mut bx, rng);
        y.resample_into(&mut by, rng);
        stat(&bx, &by)
    })?;
    Ok(percentile_intervals(point, &reps, bs.confidence))
}

/// The four aggregate scores of one method, each with its interval (computed on the same
/// resamples, as rliable's examples do with one function returning all four).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Aggregates {
    pub mean: Estimate,
    pub median: Estimate,
    pub iqm: Estimate,
    /// Optimality gap at `gamma`.
    pub optimality_gap: Estimate,
    pub gamma: f64,
}

/// Mean, median, IQM and optimality gap at `gamma`, with stratified-bootstrap intervals.
pub fn aggregates(s: &Scores, gamma: f64, bs: &Bootstrap) -> Result<Aggregates> {
    if !gamma.is_finite() {
        return Err(bad(format!("optimality gap: gamma {gamma} is not finite")));
    }
    let e = interval_estimates(
        s,
        |s| vec![mean(s), median(s), iqm(s), optimality_gap(s, gamma)],
        bs,
    )?;
    Ok(Aggregates {
        mean: e[0],
        median: e[1],
        iqm: e[2],
        optimality_gap: e[3],
        gamma,
    })
}

/// P(X > Y) with its stratified-bootstrap interval (X and Y resampled independently).
pub fn probability_of_improvement_ci(x: &Scores, y: &Scores, bs: &Bootstrap) -> Result<Estimate> {
    probability_of_improvement(x, y)?;
    let e = interval_estimates_pair(x, y, |a, b| vec![poi_unchecked(a, b)], bs)?;
    Ok(e[0])
}

/// A performance profile: the run-score distribution at each threshold, with bootstrap bands.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Profile {
    pub taus: Vec<f64>,
    /// `fraction[i]`: the fraction of scores above `taus[i]`, with its interval.
    pub fraction: Vec<Estimate>,
}

/// rliable `create_performance_profile` (run-score distributions, percentile bands).
pub fn performance_profile(s: &Scores, taus: &[f64], bs: &Bootstrap) -> Result<Profile> {
    if taus.is_empty() {
        return Err(bad("performance profile: no thresholds"));
    }
    if let Some((i, t)) = taus.iter().enumerate().find(|(_, t)| t.is_nan()) {
        return Err(bad(format!("performance profile: threshold {i} is {t}")));
    }
    let fraction = interval_estimates(s, |s| score_distribution(s, taus), bs)?;
    Ok(Profile {
        taus: taus.to_vec(),
        fraction,
    })
}

/// `n` evenly spaced thresholds from `lo` to `hi` inclusive (numpy `linspace`, as rliable's
/// examples build `tau_list`).
pub fn linspace(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    match n {
        0 => Vec::new(),
        1 => vec![lo],
        _ => {
            let step = (hi - lo) / (n - 1) as f64;
            (0..n)
                .map(|i| if i == n - 1 { hi } else { lo + step * i as f64 })
                .collect()
        }
    }
}

#[cfg(test)]
mod tests;
