//! Statistics the experiments share: mean and 95% interval over seeds (Student t), reading a
//! metric column of a run's `metrics.csv`, and putting per-seed learning curves on a common grid
//! (step-function or linear interpolation) so they can be averaged point by point.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::harness::logger::read_csv;

/// Mean and 95% confidence half-width (Student t over seeds; 0 for one seed).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeanCi {
    #[serde(deserialize_with = "nan_if_null")]
    pub mean: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub ci95: f64,
}

/// Reads an `f64` that may be `null`, as NaN: serde_json writes a NaN as `null` (JSON has no
/// NaN), so a summary that held one (the mean length of cleared episodes of a team that cleared
/// none) reads back as it was.
pub fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> std::result::Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// Two-sided 97.5% Student t quantiles for 1..=10 degrees of freedom, then the normal value.
pub fn t975(dof: usize) -> f64 {
    const T: [f64; 10] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
    ];
    if dof == 0 {
        0.0
    } else if dof <= 10 {
        T[dof - 1]
    } else {
        1.96
    }
}

/// Mean and 95% CI of the finite values of `xs` (NaN for none).
pub fn mean_ci(xs: &[f64]) -> MeanCi {
    let v: Vec<f64> = xs.iter().copied().filter(|x| x.is_finite()).collect();
    let n = v.len();
    if n == 0 {
        return MeanCi {
            mean: f64::NAN,
            ci95: f64::NAN,
        };
    }
    let mean = v.iter().sum::<f64>() / n as f64;
    if n == 1 {
        return MeanCi { mean, ci95: 0.0 };
    }
    let sd = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt();
    MeanCi {
        mean,
        ci95: t975(n - 1) * sd / (n as f64).sqrt(),
    }
}

/// Value of a step-function curve (last finite logged value at or before `x`).
pub fn sample_curve(steps: &[f64], vals: &[f64], x: f64) -> f64 {
    let mut v = f64::NAN;
    for (s, y) in steps.iter().zip(vals) {
        if *s <= x {
            if y.is_finite() {
                v = *y;
            }
        } else {
            break;
        }
    }
    v
}

/// Linear interpolation of a curve's finite points at `x`; NaN before the first finite point and
/// after the last logged step (a curve is never extrapolated past the end of its run).
pub fn interp_curve(steps: &[f64], vals: &[f64], x: f64) -> f64 {
    match steps.last() {
        Some(&last) if x <= last => {}
        _ => return f64::NAN,
    }
    let mut prev: Option<(f64, f64)> = None;
    for (&s, &y) in steps.iter().zip(vals) {
        if !y.is_finite() {
            continue;
        }
        if s >= x {
            return match prev {
                Some((ps, py)) if s > ps => py + (y - py) * (x - ps) / (s - ps),
                _ if s == x => y,
                _ => f64::NAN,
            };
        }
        prev = Some((s, y));
    }
    // `x` lies after the last finite point but within the run: hold that value.
    prev.map_or(f64::NAN, |(_, y)| y)
}

/// The `global_step` column and the column `name` (NaN where missing) of a metrics CSV.
pub fn column(path: &Path, name: &str) -> Result<(Vec<f64>, Vec<f64>)> {
    let (header, rows) = read_csv(path)?;
    let c = header.iter().position(|h| h == name).unwrap_or(1);
    Ok((
        rows.iter().map(|r| r[0]).collect(),
        rows.iter()
            .map(|r| r.get(c).copied().unwrap_or(f64::NAN))
            .collect(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn confidence_interval_and_curve_sampling() {
        // [1, 2, 3]: mean 2, sd 1, t(2) = 4.303 -> ci = 4.303 / sqrt 3 = 2.48434.
        let m = mean_ci(&[1.0, 2.0, 3.0]);
        assert!((m.mean - 2.0).abs() < 1e-12 && (m.ci95 - 2.484_34).abs() < 1e-4);
        assert_eq!(mean_ci(&[5.0]).ci95, 0.0);
        assert!(mean_ci(&[f64::NAN]).mean.is_nan());
        let (st, v) = (vec![10.0, 20.0], vec![0.1, 0.2]);
        assert!(sample_curve(&st, &v, 5.0).is_nan());
        assert_eq!(sample_curve(&st, &v, 15.0), 0.1);
        assert_eq!(sample_curve(&st, &v, 25.0), 0.2);
    }

    #[test]
    fn linear_interpolation_stays_inside_the_run() {
        let st = [10.0, 20.0, 30.0, 40.0];
        let v = [f64::NAN, 1.0, 3.0, f64::NAN];
        assert!(
            interp_curve(&st, &v, 15.0).is_nan(),
            "before the first finite point"
        );
        assert_eq!(interp_curve(&st, &v, 20.0), 1.0);
        assert_eq!(interp_curve(&st, &v, 25.0), 2.0);
        assert_eq!(interp_curve(&st, &v, 30.0), 3.0);
        assert_eq!(interp_curve(&st, &v, 35.0), 3.0, "held within the run");
        assert!(interp_curve(&st, &v, 41.0).is_nan(), "past the run's end");
        assert!(interp_curve(&[], &[], 1.0).is_nan());
    }
}
