//! `gmah-train experiment trash`: the evaluation of every trained team on the same layouts, with
//! the visitation counts and the rendered GMAH episode.

#[allow(unused_imports)]
use super::*;

// ---------------------------------------------------------------------------------------------
// Evaluation, with the visitation counts and the rendered episode.

/// Cells each agent occupied, `[agent][row * cols + col]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Visits {
    pub rows: usize,
    pub cols: usize,
    pub counts: Vec<Vec<u64>>,
}

impl Visits {
    pub fn new(cfg: &TrashGridConfig) -> Self {
        let (rows, cols) = (cfg.rows as usize, cfg.cols as usize);
        Visits {
            rows,
            cols,
            counts: vec![vec![0; rows * cols]; cfg.n_agents()],
        }
    }

    /// Counts every agent's current cell.
    pub fn record(&mut self, env: &TrashGrid) {
        for (c, a) in self.counts.iter_mut().zip(env.agents()) {
            c[a.row as usize * self.cols + a.col as usize] += 1;
        }
    }
}

/// Plays one episode with [`play`], counting every state it passes through (s_0..s_T) and,
/// with `frames`, drawing each of them.
pub(super) fn play_observed(
    env: &mut TrashGrid,
    visits: &mut Visits,
    mut frames: Option<&mut Vec<Image>>,
    act: &mut dyn FnMut(&TrashGrid, &mut [Action]) -> crate::Result<()>,
) -> crate::Result<TeamEpisode> {
    let ep = play(env, &mut |e, a| {
        visits.record(e);
        if let Some(f) = frames.as_deref_mut() {
            f.push(render::image(e, CELL_PX));
        }
        act(e, a)
    })?;
    visits.record(env);
    if let Some(f) = frames {
        f.push(render::image(env, CELL_PX));
    }
    Ok(ep)
}

/// One method's evaluation on one seed.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SeedResult {
    /// Training seed (`null` for the untrained references).
    pub seed: Option<u64>,
    pub eval: TrashReport,
    /// Joint env steps trained (GMAH: high + mix, or high for `gmah-nomix`).
    pub env_steps: u64,
    /// Training wall time from the runs' `meta.json` (summed over resumes).
    pub wall_time_s: f64,
    pub steps_per_s: f64,
    /// Last value of the training curve (the final window of training episodes).
    pub train_final_return: Option<f64>,
}

/// Evaluates a GMAH pipeline stage folder (`mix/` or `high/`) like `gmah-train eval --run` (the
/// pipeline's default mode); with `visits`, replays each episode to count cells (and to draw
/// episode 0 into `frames`), checking the replay reproduces the evaluation.
pub(super) fn eval_gmah(
    stage_dir: &Path,
    episodes: usize,
    visits: Option<&mut Visits>,
    mut frames: Option<&mut Vec<Image>>,
) -> anyhow::Result<(TrashReport, Vec<TeamEpisode>)> {
    let pipe =
        Pipeline::load(stage_dir).with_context(|| format!("loading {}", stage_dir.display()))?;
    let want = stage_dir.file_name().and_then(|n| n.to_str()).unwrap_or("");
    if pipe.stage != want {
        bail!(
            "{}: loaded the `{}` stage instead of `{want}`",
            stage_dir.display(),
            pipe.stage
        );
    }
    let ev = TeamEvaluator::new(&pipe, pipe.default_mode(EVAL_SEED));
    let eps = ev.evaluate(episodes, EVAL_SEED)?;
    if let Some(v) = visits {
        let mut env = make_env(&pipe.env)?;
        let mut replay = make_env(&pipe.env)?;
        for (k, want_ep) in eps.iter().enumerate() {
            let layout = derive(EVAL_SEED, &[k as u64]);
            env.reset_in_place(layout);
            let mut trace = Vec::new();
            let ep = ev.run_episode(&mut env, k as u64, Some(&mut trace))?;
            replay.reset_in_place(layout);
            let mut steps = trace.iter();
            let f = if k == 0 { frames.as_deref_mut() } else { None };
            let again = play_observed(&mut replay, v, f, &mut |_, a| {
                let st = steps.next().ok_or_else(|| {
                    TrainerError::Config("the replay outlasted the traced episode".into())
                })?;
                a.copy_from_slice(&st.actions);
                Ok(())
            })?;
            if ep != *want_ep || again != ep {
                bail!(
                    "{}: evaluation episode {k} is not reproducible (evaluated {want_ep:?}, \
                     traced {ep:?}, replayed {again:?})",
                    stage_dir.display()
                );
            }
        }
    }
    let label = format!("gmah-{} (default)", pipe.stage);
    Ok((report(&label, EVAL_SEED, &eps), eps))
}

/// Evaluates a MARL run with [`eval_run`] (sampled actors, greedy QMIX); with `visits`, plays
/// the same episodes again counting cells, and checks they match.
pub(super) fn eval_marl(
    run: &Path,
    episodes: usize,
    visits: Option<&mut Visits>,
) -> anyhow::Result<TrashReport> {
    let rep = eval_run(run, episodes, false, EVAL_SEED)
        .with_context(|| format!("evaluating {}", run.display()))?;
    if let Some(v) = visits {
        let (mut policy, _) = TeamPolicy::load(run, false, EVAL_SEED)?;
        let meta = meta_of(run)?;
        let env_cfg: TrashGridConfig = serde_json::from_value(meta.extra["env_config"].clone())
            .with_context(|| format!("{}: extra.env_config", run.display()))?;
        let mut env = make_env(&env_cfg)?;
        let mut eps = Vec::with_capacity(episodes);
        for k in 0..episodes {
            env.reset_in_place(derive(EVAL_SEED, &[k as u64]));
            policy.reset();
            eps.push(play_observed(&mut env, v, None, &mut |e, a| {
                policy.act(e, a)
            })?);
        }
        let again = report(&rep.policy, EVAL_SEED, &eps);
        let key = |r: &TrashReport| {
            [
                r.team_return,
                r.trash_delivered,
                r.full_clear_rate,
                r.collisions,
                r.episode_length,
            ]
        };
        if key(&again) != key(&rep) {
            bail!(
                "{}: the heatmap pass did not reproduce the evaluation ({} vs {})",
                run.display(),
                again.line(),
                rep.line()
            );
        }
    }
    Ok(rep)
}
