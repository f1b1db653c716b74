//! `gmah-train experiment trash`: the summary (per method, mean and 95% interval over seeds) as
//! JSON and Markdown.

#[allow(unused_imports)]
use super::*;

// ---------------------------------------------------------------------------------------------
// Summary.

/// One row of the comparison.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MethodRow {
    pub method: String,
    /// What its networks see: `raw` (the observation / 9, the baselines' own), `features`
    /// (GMAH's low-level features; GMAH itself normalises them by running statistics, the
    /// `-features` baselines scale them by 1/9), `-` for the untrained references.
    pub encoding: String,
    /// Its training budget: `paper` (`--steps`; GMAH's pre-training reported apart) or `equal`
    /// (a baseline given GMAH's whole experience), `-` for the references.
    pub budget: String,
    /// Seeds evaluated (1 evaluation for the untrained references).
    pub n_seeds: usize,
    pub team_return: MeanCi,
    pub trash_delivered: MeanCi,
    pub full_clear_rate: MeanCi,
    pub collisions: MeanCi,
    pub episode_length: MeanCi,
    /// Mean over seeds of the last training window's team return (none for references).
    pub train_final_return: Option<MeanCi>,
    /// Mean over seeds of the joint env steps trained.
    pub env_steps: Option<f64>,
    pub wall_time_s: Option<MeanCi>,
    pub steps_per_s: Option<MeanCi>,
    pub per_seed: Vec<SeedResult>,
}

/// GMAH's pre-training, not counted in its `env_steps`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Pretraining {
    /// Low-level steps per seed (joint env steps).
    pub low_steps: Vec<u64>,
    pub low_wall_time_s: MeanCi,
    pub low_steps_per_s: MeanCi,
    /// Final subgoal success rate of the low level per subgoal (mean over seeds).
    pub low_subgoal_success: Vec<(String, MeanCi)>,
    /// Trigger autoencoder pre-training steps per seed (joint env steps, frozen low level).
    pub trigger_steps: Vec<u64>,
    pub trigger_wall_time_s: MeanCi,
}

/// `summary.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrashSummary {
    pub config: TrashExperimentConfig,
    /// rliable's statistics of the trained rows ([`super::statistics`]); none without one.
    pub statistics: Option<Statistics>,
    pub methods: Vec<MethodRow>,
    pub gmah_pretraining: Option<Pretraining>,
    /// How the heatmaps were counted.
    pub heatmaps: String,
    /// Which episode was rendered.
    pub rendered_episode: Option<String>,
    /// The experiments whose rows were added to this one's ([`super::merge`]), in order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub merged: Vec<MergedPart>,
}

/// One experiment merged into another: its command line and the rows it added.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MergedPart {
    pub command: String,
    pub methods: Vec<String>,
}

pub(super) fn row(method: &str, seeds: Vec<SeedResult>, trained: bool) -> MethodRow {
    let f = |g: &dyn Fn(&SeedResult) -> f64| mean_ci(&seeds.iter().map(g).collect::<Vec<_>>());
    let finals: Vec<f64> = seeds.iter().filter_map(|s| s.train_final_return).collect();
    let (encoding, budget) = match (gmah_row(method), baseline_row(method)) {
        _ if !trained => ("-", "-"),
        (Some(_), _) => ("features", "paper"),
        (None, Some((_, Some(preset)))) if preset["encoding"] == "features" => ("features", ""),
        _ => ("raw", ""),
    };
    MethodRow {
        method: method.into(),
        encoding: encoding.into(),
        budget: budget.into(),
        n_seeds: seeds.len(),
        team_return: f(&|s| s.eval.team_return),
        trash_delivered: f(&|s| s.eval.trash_delivered),
        full_clear_rate: f(&|s| s.eval.full_clear_rate),
        collisions: f(&|s| s.eval.collisions),
        episode_length: f(&|s| s.eval.episode_length),
        train_final_return: (!finals.is_empty()).then(|| mean_ci(&finals)),
        env_steps: trained
            .then(|| seeds.iter().map(|s| s.env_steps as f64).sum::<f64>() / seeds.len() as f64),
        wall_time_s: trained.then(|| f(&|s| s.wall_time_s)),
        steps_per_s: trained.then(|| f(&|s| s.steps_per_s)),
        per_seed: seeds,
    }
}

pub(super) fn pretraining(cfg: &TrashExperimentConfig, out: &Path) -> anyhow::Result<Pretraining> {
    let (mut low_steps, mut low_wall, mut low_sps) = (Vec::new(), Vec::new(), Vec::new());
    let (mut trig_steps, mut trig_wall) = (Vec::new(), Vec::new());
    let mut success: Vec<(String, Vec<f64>)> = Vec::new();
    for seed in 1..=cfg.seeds {
        let dir = seed_dir(out, seed).join(GMAH_DIR);
        let low = meta_of(&dir.join(LOW_DIR))?;
        low_steps.push(low.global_step);
        low_wall.push(low.wall_time_s);
        low_sps.push(low.global_step as f64 / low.wall_time_s.max(1e-9));
        if let Some(goals) = low.extra["subgoal_summary"].as_array() {
            for (i, g) in goals.iter().enumerate() {
                let name = g["subgoal"].as_str().unwrap_or("?").to_string();
                if success.len() <= i {
                    success.push((name, Vec::new()));
                }
                success[i]
                    .1
                    .push(g["success_rate"].as_f64().unwrap_or(f64::NAN));
            }
        }
        let high = meta_of(&dir.join(HIGH_DIR))?;
        let pre = &high.extra["trigger_pretrain"];
        trig_steps.push(pre["frames"].as_u64().unwrap_or(0));
        trig_wall.push(pre["seconds"].as_f64().unwrap_or(0.0));
    }
    Ok(Pretraining {
        low_steps,
        low_wall_time_s: mean_ci(&low_wall),
        low_steps_per_s: mean_ci(&low_sps),
        low_subgoal_success: success.into_iter().map(|(n, v)| (n, mean_ci(&v))).collect(),
        trigger_steps: trig_steps,
        trigger_wall_time_s: mean_ci(&trig_wall),
    })
}

pub(super) fn fmt_ci(m: &MeanCi, digits: usize) -> String {
    if m.mean.is_finite() {
        format!("{:.*} ± {:.*}", digits, m.mean, digits, m.ci95)
    } else {
        "n/a".into()
    }
}

/// `summary.md`.
pub fn summary_md(s: &TrashSummary) -> String {
    let c = &s.config;
    let mut md = format!(
        "# Trash-Grid experiment ({} joint env steps per baseline run, {} seeds, {} evaluation episodes)\n\n\
         | method | encoding | budget | seeds | team return | trash delivered | full clears | collisions | episode length | final training return | steps | wall time (s) | steps/s |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
        c.baseline_steps(),
        c.seeds,
        c.eval_episodes
    );
    let opt = |m: &Option<MeanCi>, d: usize| m.as_ref().map_or("–".into(), |m| fmt_ci(m, d));
    for m in &s.methods {
        md.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            m.method,
            m.encoding,
            m.budget,
            m.n_seeds,
            fmt_ci(&m.team_return, 3),
            fmt_ci(&m.trash_delivered, 2),
            fmt_ci(&m.full_clear_rate, 3),
            fmt_ci(&m.collisions, 2),
            fmt_ci(&m.episode_length, 1),
            opt(&m.train_final_return, 3),
            m.env_steps.map_or("–".into(), |x| format!("{x:.0}")),
            opt(&m.wall_time_s, 1),
            opt(&m.steps_per_s, 0),
        ));
    }
    md.push_str(&format!(
        "\nMean ± 95% interval (Student t) over seeds of each seed's evaluation: {} episodes, \
         layouts seeded `derive({}, [k])` for every method (the `gmah-train eval` defaults). \
         GMAH's steps are its high stage ({}) plus the mixer fine-tuning ({}); `gmah-nomix` is \
         the same pipeline's high stage alone; `gmah-notrigger` and `gmah-noher` are pipelines \
         of their own without the adaptive trigger and without HER. Budget `{}`: every baseline \
         row trained {} joint env steps. `scripted` and `random` are untrained (one \
         evaluation each). Final training return = the last logged window of training episodes \
         (exploration on).\n",
        c.eval_episodes,
        c.eval_seed,
        c.high_steps,
        c.mix_steps,
        serde_json::to_value(c.budget)
            .ok()
            .and_then(|v| v.as_str().map(String::from))
            .unwrap_or_default(),
        c.baseline_steps()
    ));
    if let Some(p) = &s.gmah_pretraining {
        let goals: Vec<String> = p
            .low_subgoal_success
            .iter()
            .map(|(n, m)| format!("{n} {}", fmt_ci(m, 3)))
            .collect();
        md.push_str(&format!(
            "\nGMAH pre-training, not in the steps above, per seed: low level {:?} steps in \
             {} s ({} steps/s; final subgoal success: {}), trigger autoencoder {:?} steps in {} s.\n",
            p.low_steps,
            fmt_ci(&p.low_wall_time_s, 0),
            fmt_ci(&p.low_steps_per_s, 0),
            goals.join(", "),
            p.trigger_steps,
            fmt_ci(&p.trigger_wall_time_s, 1),
        ));
    }
    if let Some(st) = &s.statistics {
        md.push_str(&statistics_md(st));
    }
    md.push_str(&format!("\nHeatmaps: {}.\n", s.heatmaps));
    if let Some(e) = &s.rendered_episode {
        md.push_str(&format!("Rendered episode: {e}.\n"));
    }
    md.push_str(&format!("\nCommand: `{}`\n", c.command));
    for part in &s.merged {
        md.push_str(&format!(
            "\nRows {} added from: `{}`\n",
            part.methods.join(", "),
            part.command
        ));
    }
    md
}

/// The statistics table of `summary.md`.
pub(super) fn statistics_md(st: &Statistics) -> String {
    let iv =
        |e: &crate::rliable::Estimate| format!("{:.3} [{:.3}, {:.3}]", e.point, e.lower, e.upper);
    let mut md = format!(
        "\n## Statistics (rliable)\n\nScores: each seed's evaluation team return, normalised \
         so that the random team ({:.3}) is 0 and the scripted team ({:.3}) is 1. Point \
         estimates with stratified-bootstrap 95% percentile intervals ({} replications); \
         P(GMAH > Y) is the probability that a GMAH seed scores above a seed of Y (ties count \
         half).\n\n| method | seeds | IQM | mean | median | optimality gap | P(GMAH > method) |\n\
         |---|---|---|---|---|---|---|\n",
        st.random_return, st.scripted_return, st.bootstrap.reps
    );
    for m in &st.methods {
        let poi = st
            .probability_of_improvement
            .iter()
            .find(|p| p.y == m.method)
            .map_or("–".into(), |p| iv(&p.probability));
        let a = &m.aggregates;
        md.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} |\n",
            m.method,
            m.scores.len(),
            iv(&a.iqm),
            iv(&a.mean),
            iv(&a.median),
            iv(&a.optimality_gap),
            poi
        ));
    }
    md.push_str(
        "\nPlots: `iqm.png` (IQM and mean with intervals), `profiles.png` (performance \
         profiles with bands), `improvement.png` (P(GMAH > Y) with intervals).\n",
    );
    md
}
