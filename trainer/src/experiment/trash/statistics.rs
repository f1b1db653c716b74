//! `gmah-train experiment trash`: the comparison's statistics in rliable's terms (Agarwal et al.
//! 2021; [`crate::rliable`]), computed from the per-seed evaluations the summary already holds,
//! so they can be recomputed from a committed `summary.json` alone.
//!
//! - **Score**: each seed's evaluation team return, normalised so that the random team is 0 and
//!   the scripted BFS team is 1 (rliable normalises by random and human scores the same way).
//!   One task (Trash-Grid), so the runs are the seeds.
//! - **Per method**: mean, median, interquartile mean and optimality gap (at 1, the scripted
//!   team), each with a stratified-bootstrap 95% percentile interval.
//! - **Probability of improvement** P(GMAH > Y) of `gmah` over every other trained row, with
//!   its interval (GMAH's and Y's seeds resampled independently).
//! - **Performance profiles**: the fraction of runs whose score exceeds tau, over a grid of
//!   tau, with bands.
//!
//! With 5 seeds an IQM keeps the middle 2.5 runs (scipy's `trim_mean(·, 0.25)` weights the
//! partial run), so its interval is wide: that is the point of reporting it.

#[allow(unused_imports)]
use super::*;

use crate::plot::{interval_chart, IntervalRow};
use crate::rliable::{
    aggregates, linspace, performance_profile, probability_of_improvement_ci, Aggregates,
    Bootstrap, Estimate, Scores,
};

/// Points of the performance profiles' threshold grid.
pub const PROFILE_POINTS: usize = 41;

/// The statistics block of `summary.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Statistics {
    /// Team returns that score 0 and 1.
    pub random_return: f64,
    pub scripted_return: f64,
    pub bootstrap: Bootstrap,
    pub methods: Vec<MethodStats>,
    /// P(`gmah` > method), one entry per other trained row (empty without a `gmah` row).
    pub probability_of_improvement: Vec<Improvement>,
    /// The thresholds of every profile.
    pub profile_taus: Vec<f64>,
}

/// One trained row's aggregates and profile.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MethodStats {
    pub method: String,
    /// The normalised score of each seed, in seed order.
    pub scores: Vec<f64>,
    pub aggregates: Aggregates,
    pub profile: Vec<Estimate>,
}

/// P(X > Y) with its interval.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Improvement {
    pub x: String,
    pub y: String,
    pub probability: Estimate,
}

/// The normalised score of a team return.
pub fn normalised(team_return: f64, random: f64, scripted: f64) -> f64 {
    (team_return - random) / (scripted - random)
}

/// The statistics of the trained rows of `rows` (those with per-seed results), scores
/// normalised by `random` and `scripted`.
pub fn statistics(
    rows: &[MethodRow],
    random: f64,
    scripted: f64,
    bs: &Bootstrap,
) -> anyhow::Result<Statistics> {
    let runs: Vec<(String, Vec<f64>)> = rows
        .iter()
        .filter(|r| r.per_seed.iter().all(|s| s.seed.is_some()))
        .map(|r| {
            let v = r.per_seed.iter().map(|s| s.eval.team_return).collect();
            (r.method.clone(), v)
        })
        .collect();
    statistics_of(&runs, random, scripted, bs)
}

/// The statistics of `runs` (a method and the evaluation team return of each of its seeds, in
/// seed order), scores normalised by `random` and `scripted`.
pub fn statistics_of(
    runs: &[(String, Vec<f64>)],
    random: f64,
    scripted: f64,
    bs: &Bootstrap,
) -> anyhow::Result<Statistics> {
    if !(scripted - random).is_finite() || scripted <= random {
        bail!(
            "statistics: the scripted team's return {scripted} must exceed the random team's \
             {random} to normalise scores"
        );
    }
    let mut scores: Vec<(String, Scores, Vec<f64>)> = Vec::new();
    for (method, returns) in runs {
        let v: Vec<f64> = returns
            .iter()
            .map(|&r| normalised(r, random, scripted))
            .collect();
        let s = Scores::from_runs(&v).with_context(|| format!("scores of {method}"))?;
        scores.push((method.clone(), s, v));
    }
    let all = scores.iter().flat_map(|(_, _, v)| v.iter().copied());
    let (lo, hi) = all.fold((0.0f64, 1.0f64), |(a, b), v| (a.min(v), b.max(v)));
    let taus = linspace(lo.min(0.0), hi.max(1.0), PROFILE_POINTS);
    let mut methods = Vec::new();
    for (name, s, v) in &scores {
        methods.push(MethodStats {
            method: name.clone(),
            scores: v.clone(),
            aggregates: aggregates(s, 1.0, bs)?,
            profile: performance_profile(s, &taus, bs)?.fraction,
        });
    }
    let mut improvement = Vec::new();
    if let Some((_, g, _)) = scores.iter().find(|(n, _, _)| n == "gmah") {
        for (name, s, _) in scores.iter().filter(|(n, _, _)| n != "gmah") {
            improvement.push(Improvement {
                x: "gmah".into(),
                y: name.clone(),
                probability: probability_of_improvement_ci(g, s, bs)?,
            });
        }
    }
    Ok(Statistics {
        random_return: random,
        scripted_return: scripted,
        bootstrap: *bs,
        methods,
        probability_of_improvement: improvement,
        profile_taus: taus,
    })
}

/// The statistics of a committed `summary.json`, recomputed from what it records: each trained
/// row's per-seed evaluation team returns and the two reference returns, with the summary's
/// bootstrap settings (`statistics.bootstrap`), its replications replaced by `reps` if given.
///
/// Returns the statistics and whether they equal the summary's `statistics` block (never with
/// other bootstrap settings than the summary's).
pub fn recompute(
    summary: &serde_json::Value,
    reps: Option<usize>,
) -> anyhow::Result<(Statistics, bool)> {
    let recorded = &summary["statistics"];
    if !recorded.is_object() {
        bail!("the summary has no `statistics` block (no trained row with per-seed results)");
    }
    let number = |v: &serde_json::Value, what: &str| {
        v.as_f64()
            .with_context(|| format!("the summary's `{what}` is missing or not a number"))
    };
    let random = number(&recorded["random_return"], "statistics.random_return")?;
    let scripted = number(&recorded["scripted_return"], "statistics.scripted_return")?;
    let own: Bootstrap = serde_json::from_value(recorded["bootstrap"].clone())
        .context("the summary's `statistics.bootstrap` (reps, confidence, seed)")?;
    let bs = Bootstrap {
        reps: reps.unwrap_or(own.reps),
        ..own
    };
    if bs.reps == 0 {
        bail!("--bootstrap-reps must be at least 1");
    }
    let methods = summary["methods"]
        .as_array()
        .context("the summary's `methods` is missing or not a list")?;
    let mut runs = Vec::new();
    for m in methods {
        let name = m["method"]
            .as_str()
            .context("a row of the summary's `methods` has no `method` name")?;
        let seeds = m["per_seed"]
            .as_array()
            .with_context(|| format!("row {name}: `per_seed` is missing or not a list"))?;
        // The trained rows, as in `statistics`: every seed result carries its seed.
        if seeds.is_empty() || seeds.iter().any(|s| s["seed"].is_null()) {
            continue;
        }
        let returns = seeds
            .iter()
            .map(|s| {
                number(
                    &s["eval"]["team_return"],
                    &format!("{name} per_seed eval.team_return"),
                )
            })
            .collect::<anyhow::Result<Vec<f64>>>()?;
        runs.push((name.to_string(), returns));
    }
    let st = statistics_of(&runs, random, scripted, &bs)?;
    let same = bs == own && serde_json::to_value(&st)? == *recorded;
    Ok((st, same))
}

/// `gmah-train experiment trash-statistics`: [`recompute`] the statistics of the summary at
/// `path`, print them, and write `statistics.json` and the plots into `out` if given. With the
/// summary's own bootstrap settings, a difference from its block is an error.
pub fn recompute_statistics(
    path: &Path,
    reps: Option<usize>,
    out: Option<&Path>,
) -> anyhow::Result<()> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let summary: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not JSON", path.display()))?;
    let (st, same) = recompute(&summary, reps).with_context(|| format!("{}", path.display()))?;
    print!("{}", statistics_md(&st));
    if let Some(dir) = out {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        write_json(&dir.join("statistics.json"), &st)?;
        plot_statistics(dir, &st, &method_color)?;
        println!(
            "wrote statistics.json, iqm.png, profiles.png, improvement.png into {}",
            dir.display()
        );
    }
    match (same, reps) {
        (true, _) => println!("identical to the summary's `statistics` block"),
        (false, None) => bail!(
            "the recomputed statistics differ from the `statistics` block of {}",
            path.display()
        ),
        (false, Some(_)) => println!("(other bootstrap settings than the summary's: not compared)"),
    }
    Ok(())
}

/// `iqm.png` (IQM and mean with intervals), `profiles.png` (performance profiles with bands)
/// and, with a `gmah` row, `improvement.png` (P(GMAH > Y) with intervals).
pub fn plot_statistics(
    out: &Path,
    st: &Statistics,
    color: &dyn Fn(&str) -> [u8; 3],
) -> anyhow::Result<()> {
    let est = |label: String, method: &str, e: &Estimate| IntervalRow {
        label: label.to_uppercase(),
        color: color(method),
        point: e.point,
        lower: e.lower,
        upper: e.upper,
    };
    let mut rows = Vec::new();
    for m in &st.methods {
        rows.push(est(
            format!("{} IQM", m.method),
            &m.method,
            &m.aggregates.iqm,
        ));
        rows.push(est(
            format!("{} MEAN", m.method),
            &m.method,
            &m.aggregates.mean,
        ));
    }
    let range = nice_range(
        rows.iter()
            .flat_map(|r| [r.lower, r.upper])
            .chain([0.0, 1.0]),
        (0.0, 1.0),
    );
    interval_chart(
        &out.join("iqm.png"),
        "SCRIPTED-NORMALISED SCORE, 95% STRATIFIED BOOTSTRAP",
        "SCORE (RANDOM 0, SCRIPTED 1)",
        &rows,
        range,
        Some(1.0),
    )?;
    let series: Vec<Series> = st
        .methods
        .iter()
        .map(|m| Series {
            name: m.method.to_uppercase(),
            color: color(&m.method),
            x: st.profile_taus.clone(),
            mean: m.profile.iter().map(|e| e.point).collect(),
            lo: m.profile.iter().map(|e| e.lower).collect(),
            hi: m.profile.iter().map(|e| e.upper).collect(),
        })
        .collect();
    line_chart(
        &out.join("profiles.png"),
        "PERFORMANCE PROFILES (FRACTION OF RUNS WITH SCORE > TAU)",
        "TAU (RANDOM 0, SCRIPTED 1)",
        "FRACTION OF RUNS",
        &series,
        (0.0, 1.0),
        Legend::Right,
    )?;
    if !st.probability_of_improvement.is_empty() {
        let rows: Vec<IntervalRow> = st
            .probability_of_improvement
            .iter()
            .map(|i| est(format!("GMAH > {}", i.y), &i.y, &i.probability))
            .collect();
        interval_chart(
            &out.join("improvement.png"),
            "PROBABILITY OF IMPROVEMENT P(GMAH > Y), 95% BOOTSTRAP",
            "P(GMAH > Y)",
            &rows,
            (0.0, 1.0),
            Some(0.5),
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::trash::eval::{report, TrashReport};

    fn seed_row(method: &str, returns: &[f64]) -> MethodRow {
        let seeds = returns
            .iter()
            .enumerate()
            .map(|(i, &r)| SeedResult {
                seed: Some(i as u64 + 1),
                eval: TrashReport {
                    team_return: r,
                    ..report(method, 0, &[])
                },
                env_steps: 100,
                wall_time_s: 1.0,
                steps_per_s: 100.0,
                train_final_return: None,
            })
            .collect();
        row(method, seeds, true)
    }

    #[test]
    fn scores_are_normalised_and_gmah_is_compared_with_every_other_row() {
        // random -2, scripted 8: returns 8 -> 1, 3 -> 0.5, -2 -> 0.
        let rows = vec![
            seed_row("gmah", &[8.0, 8.0, 3.0]),
            seed_row("mappo", &[3.0, -2.0, -2.0, 3.0]),
            seed_row("qmix", &[-2.0, -2.0]),
        ];
        let bs = Bootstrap {
            reps: 200,
            ..Bootstrap::default()
        };
        let st = statistics(&rows, -2.0, 8.0, &bs).unwrap();
        assert_eq!(st.methods[0].scores, vec![1.0, 1.0, 0.5]);
        assert_eq!(st.methods[1].scores, vec![0.5, 0.0, 0.0, 0.5]);
        // Mean of gmah: 2.5 / 3; optimality gap: mean of max(1 - s, 0) = 0.5 / 3.
        let a = st.methods[0].aggregates;
        assert!((a.mean.point - 2.5 / 3.0).abs() < 1e-12);
        assert!((a.optimality_gap.point - 0.5 / 3.0).abs() < 1e-12);
        assert!(a.iqm.lower <= a.iqm.point && a.iqm.point <= a.iqm.upper);
        // P(gmah > mappo): of the 12 pairs, gmah's 1s beat all 4 (8 wins), its 0.5 beats the
        // two 0s and ties the two 0.5s: (8 + 2 + 1) / 12.
        let p = &st.probability_of_improvement;
        assert_eq!(
            (p.len(), p[0].y.as_str(), p[1].y.as_str()),
            (2, "mappo", "qmix")
        );
        assert!((p[0].probability.point - 11.0 / 12.0).abs() < 1e-12);
        assert_eq!(p[1].probability.point, 1.0);
        // Profiles: at tau = 0 (first threshold) every gmah run scores above it.
        assert_eq!(st.profile_taus[0], 0.0);
        assert_eq!(st.methods[0].profile[0].point, 1.0);
        assert_eq!(st.methods[2].profile[0].point, 0.0);
        let dir = std::env::temp_dir().join(format!("gmah-stats-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        plot_statistics(&dir, &st, &|_| [0, 0, 0]).unwrap();
        for f in ["iqm.png", "profiles.png", "improvement.png"] {
            assert!(dir.join(f).is_file(), "{f}");
        }
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn a_summary_recomputes_to_its_own_statistics_block() {
        let rows = vec![
            seed_row("gmah", &[7.0, 7.5, 6.0, 8.0, 7.2]),
            seed_row("qmix", &[4.0, 5.0, 3.5, 4.2, 6.1]),
        ];
        let bs = Bootstrap {
            reps: 300,
            ..Bootstrap::default()
        };
        let st = statistics(&rows, -2.5, 8.1, &bs).unwrap();
        // What `summary.json` holds, through its text (the committed form).
        let text = serde_json::to_string_pretty(&serde_json::json!({
            "statistics": st,
            "methods": rows,
        }))
        .unwrap();
        let mut summary: serde_json::Value = serde_json::from_str(&text).unwrap();
        let (again, same) = recompute(&summary, None).unwrap();
        assert!(same);
        assert_eq!(again.methods[1].scores, st.methods[1].scores);
        // Other bootstrap settings are never "the same"; an edited return is caught.
        assert!(!recompute(&summary, Some(301)).unwrap().1);
        summary["methods"][1]["per_seed"][0]["eval"]["team_return"] = serde_json::json!(4.5);
        let (edited, same) = recompute(&summary, None).unwrap();
        assert!(!same);
        assert!((edited.methods[1].scores[0] - (4.5 + 2.5) / 10.6).abs() < 1e-12);
        // A summary without the block says so.
        summary["statistics"] = serde_json::Value::Null;
        let e = recompute(&summary, None).unwrap_err();
        assert!(e.to_string().contains("no `statistics` block"), "{e}");
    }

    #[test]
    fn the_committed_comparisons_recompute_to_their_own_statistics() {
        // RESULTS.md's issue-14 tables come from these files: their statistics must follow
        // from their per-seed returns with today's code.
        for (folder, rows) in [("trash_equal", 14), ("trash_equal_total", 11)] {
            let path = Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("results")
                .join(folder)
                .join("summary.json");
            let summary: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
            let (st, same) = recompute(&summary, None).unwrap();
            assert!(
                same,
                "{} no longer recomputes to its statistics block",
                path.display()
            );
            assert_eq!(st.methods.len(), rows, "{folder}");
            assert!(st.methods.iter().all(|m| m.scores.len() == 5), "{folder}");
        }
    }

    #[test]
    fn a_scripted_team_no_better_than_random_is_refused() {
        let rows = vec![seed_row("gmah", &[1.0])];
        let e = statistics(&rows, 1.0, 1.0, &Bootstrap::default()).unwrap_err();
        assert!(e.to_string().contains("must exceed"), "{e}");
    }
}
