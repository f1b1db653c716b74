//! Unit tests of [`super`]: hand-computed values, numpy's percentile interpolation, the
//! bootstrap's determinism and its intervals, and the errors for bad input.

use super::*;

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-12
}

fn one(v: &[f64]) -> Scores {
    Scores::from_runs(v).unwrap()
}

#[test]
fn aggregates_by_hand() {
    // 8 scores: floor(8/4) = 2 cut from each end, IQM = mean(3, 4, 5, 6) = 4.5.
    let s = one(&[8.0, 1.0, 7.0, 2.0, 6.0, 3.0, 5.0, 4.0]);
    assert!(close(iqm(&s), 4.5));
    assert!(close(mean(&s), 4.5));
    // 5 scores: one cut from each end of [1, 2, 3, 10, 100] -> mean(2, 3, 10) = 5.
    let s = one(&[10.0, 1.0, 100.0, 2.0, 3.0]);
    assert!(close(iqm(&s), 5.0));
    assert!(close(mean(&s), 23.2));
    // One task: rliable's median is the median of task means, i.e. the mean.
    assert!(close(median(&s), 23.2));
    // 3 scores: floor(3/4) = 0, nothing cut.
    assert!(close(iqm(&one(&[0.0, 1.0, 5.0])), 2.0));
    // Tasks are flattened: [[1, 2], [3, 100]] -> cut 1 each end of [1, 2, 3, 100] -> 2.5.
    let m = Scores::new(&[vec![1.0, 2.0], vec![3.0, 100.0]]).unwrap();
    assert_eq!(
        (m.runs(), m.tasks(), m.get(1, 0), m.get(2, 0)),
        (2, 2, Some(3.0), None)
    );
    assert!(close(iqm(&m), 2.5));
    // Task means (2, 51): mean 26.5, median 26.5; three tasks: median of (1, 10, 4) = 4.
    assert!(close(mean(&m), 26.5) && close(median(&m), 26.5));
    let m3 = Scores::new(&[vec![1.0, 10.0, 4.0]]).unwrap();
    assert!(close(median(&m3), 4.0) && close(mean(&m3), 5.0));
    // Optimality gap at 1: min(scores, 1) = (0.5, 1) -> 1 - 0.75.
    assert!(close(optimality_gap(&one(&[0.5, 1.5]), 1.0), 0.25));
}

#[test]
fn probability_of_improvement_by_hand() {
    // X (3, 4) vs Y (1, 2, 3): 3 beats 1 and 2 and ties 3 (2.5), 4 beats all (3) -> 5.5 / 6.
    let (x, y) = (one(&[3.0, 4.0]), one(&[1.0, 2.0, 3.0]));
    assert!(close(
        probability_of_improvement(&x, &y).unwrap(),
        5.5 / 6.0
    ));
    assert!(close(
        probability_of_improvement(&y, &x).unwrap(),
        0.5 / 6.0
    ));
    // Identical sets: 1/2 (rliable special-cases it; the U statistic gives it anyway).
    assert!(close(probability_of_improvement(&x, &x).unwrap(), 0.5));
    // Averaged over tasks: task 0 X always wins (1), task 1 always loses (0) -> 0.5;
    // task 2 of a second pair: X (1, 3) vs Y (2, 2) -> 2 / 4.
    let x2 = Scores::new(&[vec![5.0, 0.0, 1.0], vec![6.0, 1.0, 3.0]]).unwrap();
    let y2 = Scores::new(&[vec![1.0, 7.0, 2.0], vec![2.0, 8.0, 2.0]]).unwrap();
    assert!(close(
        probability_of_improvement(&x2, &y2).unwrap(),
        (1.0 + 0.0 + 0.5) / 3.0
    ));
}

#[test]
fn profile_by_hand() {
    let s = one(&[1.0, 2.0, 3.0, 4.0]);
    // Strictly greater: > 0 all, > 2 half (3, 4), > 2.5 half, > 4 none.
    assert_eq!(
        score_distribution(&s, &[0.0, 2.0, 2.5, 4.0]),
        [1.0, 0.5, 0.5, 0.0]
    );
    let p = performance_profile(&s, &[0.0, 4.0], &Bootstrap::default()).unwrap();
    // Every resample is above 0 and none above 4, so those bands are exact.
    assert_eq!(
        p.fraction[0],
        Estimate {
            point: 1.0,
            lower: 1.0,
            upper: 1.0
        }
    );
    assert_eq!(
        p.fraction[1],
        Estimate {
            point: 0.0,
            lower: 0.0,
            upper: 0.0
        }
    );
    assert_eq!(linspace(0.0, 1.0, 5), [0.0, 0.25, 0.5, 0.75, 1.0]);
}

#[test]
fn percentile_is_numpys_linear_interpolation() {
    // np.percentile([1, 2, 3, 4, 5], [2.5, 97.5]) = [1.1, 4.9].
    let v = [1.0, 2.0, 3.0, 4.0, 5.0];
    assert!(close(percentile_sorted(&v, 0.025), 1.1));
    assert!(close(percentile_sorted(&v, 0.975), 4.9));
    assert_eq!(percentile_sorted(&[7.0], 0.3), 7.0);
}

#[test]
fn two_runs_give_the_full_range() {
    // Runs {0, 1}: a resample's mean is 0 w.p. 1/4, 1/2 w.p. 1/2, 1 w.p. 1/4, so the 2.5%
    // and 97.5% percentiles of 2000 replications are 0 and 1.
    let e =
        interval_estimates(&one(&[0.0, 1.0]), |s| vec![mean(s)], &Bootstrap::default()).unwrap();
    assert_eq!((e[0].point, e[0].lower, e[0].upper), (0.5, 0.0, 1.0));
    // One run: every resample is that run.
    let a = aggregates(&one(&[3.0]), 1.0, &Bootstrap::default()).unwrap();
    assert_eq!((a.iqm.lower, a.iqm.upper), (3.0, 3.0));
}

/// Scores from a fixed generator (uniform on [0, 10)), not the bootstrap's seed.
fn sample(n: usize, seed: u64) -> Vec<f64> {
    let mut rng = rng_for(seed, 99);
    (0..n).map(|_| rng.gen_range(0.0..10.0)).collect()
}

#[test]
fn bootstrap_is_seeded_contains_the_point_and_shrinks_with_runs() {
    let bs = Bootstrap::default();
    let small = one(&sample(5, 1));
    let a = aggregates(&small, 10.0, &bs).unwrap();
    assert_eq!(a, aggregates(&small, 10.0, &bs).unwrap(), "same seed");

    let large = one(&sample(100, 1));
    let b = aggregates(&large, 10.0, &bs).unwrap();
    // With 5 runs a resample's statistic takes few values, so the percentiles may not
    // move with the seed; with 100 they do.
    let other = aggregates(&large, 10.0, &Bootstrap { seed: 1, ..bs }).unwrap();
    assert_ne!(b.iqm, other.iqm, "another seed draws other resamples");
    assert_eq!(b.iqm.point, other.iqm.point);
    for (e, f) in [
        (a.mean, b.mean),
        (a.median, b.median),
        (a.iqm, b.iqm),
        (a.optimality_gap, b.optimality_gap),
    ] {
        assert!(e.lower <= e.point && e.point <= e.upper, "{e:?}");
        assert!(f.lower <= f.point && f.point <= f.upper, "{f:?}");
        assert!(
            f.upper - f.lower < 0.5 * (e.upper - e.lower),
            "{e:?} vs {f:?}"
        );
    }

    let (x, y) = (one(&sample(5, 2)), one(&sample(5, 3)));
    let p = probability_of_improvement_ci(&x, &y, &bs).unwrap();
    assert_eq!(p.point, probability_of_improvement(&x, &y).unwrap());
    assert!(p.lower <= p.point && p.point <= p.upper && p.upper - p.lower > 0.0);
    let (x, y) = (one(&sample(100, 2)), one(&sample(100, 3)));
    let q = probability_of_improvement_ci(&x, &y, &bs).unwrap();
    assert!(q.lower <= q.point && q.point <= q.upper);
    assert!(
        q.upper - q.lower < 0.5 * (p.upper - p.lower),
        "{p:?} vs {q:?}"
    );

    let taus = linspace(0.0, 10.0, 11);
    let pr = performance_profile(&large, &taus, &bs).unwrap();
    assert_eq!(pr, performance_profile(&large, &taus, &bs).unwrap());
    for e in &pr.fraction {
        assert!(e.lower <= e.point && e.point <= e.upper, "{e:?}");
    }
}

#[test]
fn bad_inputs_are_named_errors() {
    let msg = |r: Result<Scores>| r.unwrap_err().to_string();
    assert!(msg(Scores::new(&[])).contains("no runs"));
    assert!(msg(Scores::new(&[vec![]])).contains("no tasks"));
    assert!(msg(Scores::new(&[vec![1.0, 2.0], vec![3.0]])).contains("run 1 has 1"));
    assert!(msg(Scores::from_runs(&[1.0, f64::NAN])).contains("run 1, task 0"));
    assert!(msg(Scores::from_runs(&[f64::INFINITY])).contains("not finite"));
    let (x, y) = (one(&[1.0]), Scores::new(&[vec![1.0, 2.0]]).unwrap());
    let e = probability_of_improvement(&x, &y).unwrap_err().to_string();
    assert!(e.contains("X has 1 tasks, Y has 2"), "{e}");
    assert!(probability_of_improvement_ci(&x, &y, &Bootstrap::default()).is_err());
    let zero = Bootstrap {
        reps: 0,
        ..Bootstrap::default()
    };
    assert!(aggregates(&x, 1.0, &zero)
        .unwrap_err()
        .to_string()
        .contains("reps is 0"));
    let wide = Bootstrap {
        confidence: 1.0,
        ..Bootstrap::default()
    };
    assert!(aggregates(&x, 1.0, &wide).is_err());
    assert!(aggregates(&x, f64::NAN, &Bootstrap::default()).is_err());
    assert!(performance_profile(&x, &[], &Bootstrap::default()).is_err());
    assert!(performance_profile(&x, &[f64::NAN], &Bootstrap::default()).is_err());
    assert!(interval_estimates(&x, |_| vec![], &Bootstrap::default()).is_err());
}
