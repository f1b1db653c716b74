//! `gmah-train experiment trash-merge`: adds the rows of one experiment folder to another's.
//!
//! Why: the equal-budget comparison is ~18 hours of single-core training (its three QMIX rows
//! alone are 15 runs of 4M steps at 1-2k steps/s), more than one sitting of this machine.
//! It therefore runs in parts, a whole row (every seed) at a time, each part an ordinary
//! `experiment trash` folder with the same settings and only some `--methods`. What a row adds to
//! the comparison is all in its part's `summary.json` (per-seed evaluations and training figures)
//! and `curves.csv` (its band over the seeds), so the part's run folders need not outlive it.
//!
//! The merge checks that both experiments ran with the same settings (budgets, seeds,
//! evaluation episodes and seed, and the same reference returns), refuses a row that is in both
//! (it adds rows; it never replaces one), then rewrites `into`'s `summary.json` (the rows in
//! [`METHODS`] order, the statistics recomputed over every trained row with `into`'s bootstrap
//! settings, the part's command under `merged`), `summary.md`, `curves.csv`, `curves.png` and the
//! statistics plots, and copies the added rows' `<row>_config.json`. Heatmaps, the rendered
//! episode and GMAH's pre-training stay `into`'s.

#[allow(unused_imports)]
use super::*;

use crate::rliable::Bootstrap;

/// Reads an experiment folder's `summary.json`.
fn read_summary(dir: &Path) -> anyhow::Result<TrashSummary> {
    let path = dir.join("summary.json");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text)
        .with_context(|| format!("{} is not an experiment summary", path.display()))
}

/// The settings two parts must share to be one comparison, as (name, value) pairs.
fn shared_settings(c: &TrashExperimentConfig) -> anyhow::Result<Vec<(&'static str, String)>> {
    Ok(vec![
        ("baseline steps", c.baseline_steps().to_string()),
        ("steps", c.steps.to_string()),
        ("seeds", c.seeds.to_string()),
        ("low_steps", c.low_steps.to_string()),
        ("mix_steps", c.mix_steps.to_string()),
        ("eval_episodes", c.eval_episodes.to_string()),
        ("eval_seed", c.eval_seed.to_string()),
        ("budget", serde_json::to_string(&c.budget)?),
    ])
}

/// The evaluation team return of reference row `method` (`scripted`, `random`) if the summary
/// has it, from its statistics block or its row.
fn reference_return(s: &TrashSummary, method: &str) -> Option<f64> {
    let from_stats = s.statistics.as_ref().map(|st| match method {
        "scripted" => st.scripted_return,
        _ => st.random_return,
    });
    from_stats.or_else(|| {
        s.methods
            .iter()
            .find(|m| m.method == method)
            .map(|m| m.team_return.mean)
    })
}

/// `curves.csv` as (method, its lines), in file order; a header other than the experiment's is
/// an error naming the file.
fn read_curves(dir: &Path) -> anyhow::Result<Vec<(String, Vec<String>)>> {
    let path = dir.join("curves.csv");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    if lines.next() != Some(CURVES_HEADER) {
        bail!(
            "{}: the first line is not `{CURVES_HEADER}`",
            path.display()
        );
    }
    let mut out: Vec<(String, Vec<String>)> = Vec::new();
    for line in lines.filter(|l| !l.is_empty()) {
        let method = line.split(',').next().unwrap_or_default().to_string();
        match out.last_mut() {
            Some((m, ls)) if *m == method => ls.push(line.to_string()),
            _ => out.push((method, vec![line.to_string()])),
        }
    }
    Ok(out)
}

/// A method's band from its `curves.csv` lines, as a plot series.
fn curve_series(method: &str, lines: &[String]) -> anyhow::Result<Series> {
    let mut s = Series {
        name: method.to_uppercase(),
        color: method_color(method),
        x: Vec::new(),
        mean: Vec::new(),
        lo: Vec::new(),
        hi: Vec::new(),
    };
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        let num = |i: usize| -> anyhow::Result<f64> {
            f.get(i)
                .and_then(|v| v.parse().ok())
                .with_context(|| format!("curves.csv: bad line `{line}`"))
        };
        s.x.push(num(1)?);
        s.mean.push(num(2)?);
        s.lo.push(num(3)?);
        s.hi.push(num(4)?);
    }
    Ok(s)
}

/// Adds `from`'s trained rows to the experiment in `into` (see the module docs); returns the
/// merged summary, also written to `into`.
pub fn merge(into: &Path, from: &Path) -> anyhow::Result<TrashSummary> {
    let mut base = read_summary(into)?;
    let part = read_summary(from)?;
    for ((name, a), (_, b)) in shared_settings(&base.config)?
        .into_iter()
        .zip(shared_settings(&part.config)?)
    {
        if a != b {
            bail!(
                "{} and {} ran with different settings: {name} {a} against {b}",
                into.display(),
                from.display()
            );
        }
    }
    for r in ["scripted", "random"] {
        if let (Some(a), Some(b)) = (reference_return(&base, r), reference_return(&part, r)) {
            if a != b {
                bail!(
                    "the `{r}` team returns differ: {a} in {} against {b} in {}",
                    into.display(),
                    from.display()
                );
            }
        }
    }
    let added: Vec<MethodRow> = part
        .methods
        .iter()
        .filter(|m| !m.per_seed.is_empty() && m.per_seed.iter().all(|s| s.seed.is_some()))
        .cloned()
        .collect();
    if added.is_empty() {
        bail!("{} has no trained row to add", from.display());
    }
    for m in &added {
        if base.methods.iter().any(|b| b.method == m.method) {
            bail!(
                "row `{}` is in both {} and {}: a merge adds rows, it does not replace them",
                m.method,
                into.display(),
                from.display()
            );
        }
    }
    let names: Vec<String> = added.iter().map(|m| m.method.clone()).collect();
    let order = |m: &str| {
        METHODS
            .iter()
            .position(|x| *x == m)
            .unwrap_or(METHODS.len())
    };

    // Curves: the added rows' bands join the file; the plot is drawn again from it.
    let mut curves = read_curves(into)?;
    let theirs = read_curves(from)?;
    for name in &names {
        let (_, lines) = theirs
            .iter()
            .find(|(m, _)| m == name)
            .with_context(|| format!("{}/curves.csv has no `{name}` curve", from.display()))?;
        curves.push((name.clone(), lines.clone()));
    }
    curves.sort_by_key(|(m, _)| order(m));
    let mut csv = format!("{CURVES_HEADER}\n");
    let mut series = Vec::new();
    for (m, lines) in &curves {
        for l in lines {
            csv.push_str(l);
            csv.push('\n');
        }
        series.push(curve_series(m, lines)?);
    }

    base.methods.extend(added);
    base.methods.sort_by_key(|m| order(&m.method));
    let x_end = base.config.steps.max(base.config.baseline_steps());
    for r in ["scripted", "random"] {
        if let Some(row) = base.methods.iter().find(|m| m.method == r) {
            series.push(reference_series(r, row.team_return.mean, x_end));
        }
    }
    let mut methods: Vec<String> = base.config.methods.clone();
    methods.extend(names.iter().cloned());
    methods.sort_by_key(|m| order(m));
    methods.dedup();
    base.config.methods = methods;
    base.merged.push(MergedPart {
        command: part.config.command.clone(),
        methods: names.clone(),
    });

    let (random, scripted) = match (
        reference_return(&base, "random"),
        reference_return(&base, "scripted"),
    ) {
        (Some(r), Some(s)) => (r, s),
        _ => bail!(
            "{} has neither a statistics block nor the `scripted` and `random` rows",
            into.display()
        ),
    };
    let bs = base.statistics.as_ref().map_or(
        Bootstrap {
            reps: base.config.bootstrap_reps,
            ..Default::default()
        },
        |st| st.bootstrap,
    );
    let st = statistics(&base.methods, random, scripted, &bs)?;
    base.statistics = Some(st);

    // Everything is computed: write.
    for name in &names {
        let cfg = config_path(from, name);
        if cfg.exists() {
            std::fs::copy(&cfg, config_path(into, name))
                .with_context(|| format!("copying {}", cfg.display()))?;
        }
    }
    write_atomic(&into.join("curves.csv"), csv.as_bytes())?;
    curves_chart(
        &into.join("curves.png"),
        &series,
        base.config.seeds,
        TrashGridConfig::default().max_steps,
    )?;
    if let Some(st) = &base.statistics {
        plot_statistics(into, st, &method_color)?;
    }
    write_json(&into.join("experiment.json"), &base.config)?;
    write_json(&into.join("summary.json"), &base)?;
    write_atomic(&into.join("summary.md"), summary_md(&base).as_bytes())?;
    Ok(base)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The committed equal-budget folder split in two (its `coma` row on one side, the rest on
    /// the other) merges back into exactly the committed statistics, rows and curves; merging
    /// the row again, or a part with other settings, is refused.
    #[test]
    fn a_split_experiment_merges_back_into_the_original() {
        let committed = Path::new(env!("CARGO_MANIFEST_DIR")).join("results/trash_equal_total");
        let read = |f: &str| std::fs::read_to_string(committed.join(f)).unwrap();
        let summary: serde_json::Value = serde_json::from_str(&read("summary.json")).unwrap();
        let curves = read("curves.csv");
        let root = std::env::temp_dir().join(format!("gmah-merge-{}", std::process::id()));
        let (into, from) = (root.join("into"), root.join("from"));
        for d in [&into, &from] {
            std::fs::create_dir_all(d).unwrap();
        }
        let is_coma = |m: &serde_json::Value| m["method"] == "coma";
        let split = |keep: &dyn Fn(&serde_json::Value) -> bool, dir: &Path| {
            let mut s = summary.clone();
            let rows: Vec<_> = s["methods"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|m| keep(m))
                .cloned()
                .collect();
            s["methods"] = serde_json::Value::Array(rows);
            std::fs::write(dir.join("summary.json"), s.to_string()).unwrap();
        };
        split(&|m| !is_coma(m), &into);
        // The part: the coma row and the references, no statistics (as a coma-only run has).
        split(
            &|m| is_coma(m) || m["method"] == "scripted" || m["method"] == "random",
            &from,
        );
        let mut part: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(from.join("summary.json")).unwrap())
                .unwrap();
        part["statistics"] = serde_json::Value::Null;
        part["config"]["command"] = "the coma part".into();
        std::fs::write(from.join("summary.json"), part.to_string()).unwrap();
        let lines = |keep: bool| {
            let mut out = format!("{CURVES_HEADER}\n");
            for l in curves.lines().skip(1) {
                if l.starts_with("coma,") == keep {
                    out.push_str(l);
                    out.push('\n');
                }
            }
            out
        };
        std::fs::write(into.join("curves.csv"), lines(false)).unwrap();
        std::fs::write(from.join("curves.csv"), lines(true)).unwrap();

        let merged = merge(&into, &from).unwrap();
        let got = serde_json::to_value(&merged).unwrap();
        assert_eq!(got["statistics"], summary["statistics"]);
        assert_eq!(got["methods"], summary["methods"]);
        // The committed folder's own parts come first, this one last.
        let mut parts: Vec<MergedPart> =
            serde_json::from_value(summary["merged"].clone()).unwrap_or_default();
        parts.push(MergedPart {
            command: "the coma part".into(),
            methods: vec!["coma".into()],
        });
        assert_eq!(merged.merged, parts);
        assert_eq!(
            std::fs::read_to_string(into.join("curves.csv")).unwrap(),
            curves
        );
        for f in [
            "summary.md",
            "curves.png",
            "iqm.png",
            "profiles.png",
            "improvement.png",
        ] {
            assert!(into.join(f).exists(), "{f} was not written");
        }

        let e = merge(&into, &from).unwrap_err().to_string();
        assert!(e.contains("row `coma` is in both"), "{e}");
        part["config"]["eval_episodes"] = 10.into();
        std::fs::write(from.join("summary.json"), part.to_string()).unwrap();
        let e = merge(&into, &from).unwrap_err().to_string();
        assert!(e.contains("eval_episodes 100 against 10"), "{e}");
        std::fs::remove_dir_all(&root).unwrap();
    }
}
