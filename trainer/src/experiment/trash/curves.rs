//! `gmah-train experiment trash`: the training curves, read from the runs' `metrics.csv`,
//! interpolated onto one grid and banded over seeds.

#[allow(unused_imports)]
use super::*;

// ---------------------------------------------------------------------------------------------
// Curves.

/// One seed's training curve: joint env steps and the team return logged there.
pub type Curve = (Vec<f64>, Vec<f64>);

/// GMAH's curve: the high stage, then the mix stage shifted by `offset` (the high stage's last
/// step), as one run of high + mix steps.
pub fn stitch(high: &Curve, mix: &Curve, offset: f64) -> Curve {
    let mut c = high.clone();
    c.0.extend(mix.0.iter().map(|s| s + offset));
    c.1.extend(mix.1.iter().copied());
    c
}

/// The common grid: `GRID_POINTS` evenly spaced steps up to `steps`.
pub fn grid(steps: u64) -> Vec<f64> {
    (1..=GRID_POINTS)
        .map(|k| steps as f64 * k as f64 / GRID_POINTS as f64)
        .collect()
}

/// Mean and 95% interval over the seeds' curves at each grid point, and how many seeds have a
/// value there (each curve linearly interpolated, see [`interp_curve`]).
pub fn band(curves: &[Curve], xs: &[f64]) -> Vec<(MeanCi, usize)> {
    xs.iter()
        .map(|&x| {
            let v: Vec<f64> = curves.iter().map(|(s, y)| interp_curve(s, y, x)).collect();
            (mean_ci(&v), v.iter().filter(|y| y.is_finite()).count())
        })
        .collect()
}

/// Last finite value of a curve.
pub(super) fn last_finite(c: &Curve) -> Option<f64> {
    c.1.iter().rev().copied().find(|y| y.is_finite())
}

pub(super) fn read_curve(run: &Path) -> anyhow::Result<Curve> {
    let p = run.join(METRICS_FILE);
    column(&p, "charts/episodic_return").with_context(|| format!("reading {}", p.display()))
}

pub(super) fn meta_of(run: &Path) -> anyhow::Result<Meta> {
    RunDir::open(run)
        .and_then(|d| d.meta())
        .with_context(|| format!("reading the checkpoint of {}", run.display()))
}
