//! Evaluating a Trash-Grid pipeline folder as `gmah-train eval --run` does: the deployment
//! options of the command line ([`DeployOpts`]: `--set`, `--trace`, `--trash`, `--layout`)
//! applied to a loaded [`crate::gmah::trash::deploy::Pipeline`], then the in-process team
//! evaluator on seeded layouts.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};

use crate::envs::trash::eval::TrashReport;

/// Evaluation options that change how a pipeline is deployed (`gmah-train eval --set`,
/// `--trace`).
#[derive(Debug, Clone, Default)]
pub struct DeployOpts {
    /// `KEY=VALUE` settings, see [`crate::gmah::trash::deploy::Pipeline::set`].
    pub set: Vec<String>,
    /// JSON-lines file for every step of every episode.
    pub trace: Option<PathBuf>,
    /// `K1,K2`: other trash counts.
    pub trash: Option<String>,
    /// An explicit layout file every episode starts from.
    pub layout: Option<PathBuf>,
}

impl DeployOpts {
    pub fn is_empty(&self) -> bool {
        self.set.is_empty() && self.trace.is_none() && self.trash.is_none() && self.layout.is_none()
    }

    /// The environment to evaluate on: `base` with `--trash`'s counts, and `--layout`'s
    /// layout checked against it.
    pub fn env(
        &self,
        base: &gmah_env::trash_grid::TrashGridConfig,
    ) -> anyhow::Result<(
        gmah_env::trash_grid::TrashGridConfig,
        Option<gmah_env::trash_grid::TrashLayout>,
    )> {
        let mut cfg = base.clone();
        if let Some(k) = &self.trash {
            let parsed = k.split_once(',').and_then(|(a, b)| {
                Some((a.trim().parse::<u8>().ok()?, b.trim().parse::<u8>().ok()?))
            });
            let Some((k1, k2)) = parsed else {
                bail!("--trash {k}: expected K1,K2 (two whole numbers, e.g. 3,7)");
            };
            cfg.n_small = k1;
            cfg.n_big = k2;
            gmah_env::trash_grid::TrashGrid::new(cfg.clone())
                .with_context(|| format!("--trash {k}"))?;
        }
        let layout = match &self.layout {
            None => None,
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("reading {}", path.display()))?;
                Some(
                    gmah_env::trash_grid::TrashLayout::from_json(&text, &cfg)
                        .with_context(|| format!("--layout {}", path.display()))?,
                )
            }
        };
        Ok((cfg, layout))
    }
}

/// [`crate::gmah::trash::deploy::TeamEvaluator::evaluate_on`], writing each step to `path` as a
/// JSON line with its episode index (the same episodes and seeds).
fn write_traces(
    ev: &crate::gmah::trash::deploy::TeamEvaluator,
    env_cfg: &gmah_env::trash_grid::TrashGridConfig,
    layout: Option<&gmah_env::trash_grid::TrashLayout>,
    episodes: usize,
    seed: u64,
    path: &Path,
) -> anyhow::Result<Vec<crate::envs::trash::eval::TeamEpisode>> {
    use std::io::Write;
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut out = std::io::BufWriter::new(file);
    let mut env = crate::envs::trash::make_env(env_cfg)?;
    let mut eps = Vec::with_capacity(episodes);
    for k in 0..episodes {
        crate::gmah::trash::deploy::reset_episode(&mut env, layout, seed, k)?;
        let mut trace = Vec::new();
        eps.push(ev.run_episode(&mut env, k as u64, Some(&mut trace))?);
        for st in &trace {
            let mut line = serde_json::to_value(st)?;
            line["episode"] = serde_json::json!(k);
            writeln!(out, "{line}").with_context(|| format!("writing {}", path.display()))?;
        }
    }
    out.flush()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(eps)
}

/// Evaluates the pipeline (or stage) folder `dir` on `episodes` seeded layouts. `greedy` makes
/// every choice an argmax; without it the pipeline's default mode is used (greedy high level,
/// low level as trained; see [`crate::gmah::trash::deploy`]). `DIR/high` evaluates the high
/// level before fine-tuning.
pub fn evaluate_folder(
    dir: &Path,
    episodes: usize,
    greedy: bool,
    seed: u64,
    deploy: &DeployOpts,
) -> anyhow::Result<TrashReport> {
    let mut pipe = crate::gmah::trash::deploy::Pipeline::load(dir)
        .with_context(|| format!("loading {}", dir.display()))?;
    for kv in &deploy.set {
        pipe.set(kv)?;
    }
    let mode = if greedy {
        crate::gmah::trash::deploy::ActMode::greedy()
    } else {
        pipe.default_mode(seed)
    };
    let ev = crate::gmah::trash::deploy::TeamEvaluator::new(&pipe, mode);
    let (env_cfg, layout) = deploy.env(&pipe.env)?;
    let eps = match &deploy.trace {
        None => ev.evaluate_on(&env_cfg, layout.as_ref(), episodes, seed)?,
        Some(path) => write_traces(&ev, &env_cfg, layout.as_ref(), episodes, seed, path)?,
    };
    let label = format!(
        "gmah-{} ({})",
        pipe.stage,
        if greedy { "greedy" } else { "default" }
    );
    Ok(crate::envs::trash::eval::report(&label, seed, &eps))
}
