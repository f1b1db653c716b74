//! Every algorithm by the name its run folders carry in `meta.json` (EPyMARL's `REGISTRY`): the
//! command that trains it, how a folder of it is evaluated, and which folder is which, read
//! from the folder's own `meta.json` instead of guessed from the files it holds.

use std::path::Path;

use anyhow::{bail, Context};

use gmah_env::doorkey::{DoorKey, DoorKeyConfig};

use crate::algos::flat::FlatController;
use crate::algos::ppo;
use crate::core::rng::rng_for;
use crate::envs::doorkey::eval::{evaluate as run_episodes, report, EvalReport};
use crate::gmah::trash::evaluate::DeployOpts;
use crate::harness::checkpoint::{RunDir, META_FILE};

/// How runs of an algorithm are evaluated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Family {
    /// Single-agent DoorKey policies (`gmah_trainer::registry::eval_doorkey`).
    DoorKey,
    /// A stage of the Trash-Grid GMAH pipeline ([`crate::gmah::trash::evaluate`]).
    TrashGmah,
    /// A Trash-Grid MARL baseline ([`crate::algos::marl::policy::eval_run`]).
    Marl,
}

/// One registered algorithm.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Algorithm {
    /// `meta.json` `algorithm`.
    pub name: &'static str,
    /// `meta.json` `env`.
    pub env: &'static str,
    pub family: Family,
    /// The `gmah-train` command that trains it.
    pub train: &'static str,
    /// Whether `gmah-train eval --run` can evaluate a folder of it on its own.
    pub evaluable: bool,
}

const fn alg(
    name: &'static str,
    env: &'static str,
    family: Family,
    train: &'static str,
    evaluable: bool,
) -> Algorithm {
    Algorithm {
        name,
        env,
        family,
        train,
        evaluable,
    }
}

/// The registry.
pub const ALGORITHMS: [Algorithm; 11] = [
    alg("ppo", "doorkey", Family::DoorKey, "doorkey ppo", true),
    alg("a2c", "doorkey", Family::DoorKey, "doorkey a2c", true),
    alg("gmah-low", "doorkey", Family::DoorKey, "doorkey low", false),
    alg(
        "gmah-high",
        "doorkey",
        Family::DoorKey,
        "doorkey high",
        true,
    ),
    alg(
        "gmah-trash-low",
        "trash-grid",
        Family::TrashGmah,
        "trash low",
        false,
    ),
    alg(
        "gmah-trash-high",
        "trash-grid",
        Family::TrashGmah,
        "trash high",
        true,
    ),
    alg(
        "gmah-trash-mix",
        "trash-grid",
        Family::TrashGmah,
        "trash mix",
        true,
    ),
    alg("mappo", "trash-grid", Family::Marl, "trash mappo", true),
    alg("ippo", "trash-grid", Family::Marl, "trash ippo", true),
    alg("coma", "trash-grid", Family::Marl, "trash coma", true),
    alg("qmix", "trash-grid", Family::Marl, "trash qmix", true),
];

/// The algorithm called `name`.
pub fn find(name: &str) -> Option<&'static Algorithm> {
    ALGORITHMS.iter().find(|a| a.name == name)
}

/// What a folder given to `gmah-train eval --run` is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Recognised {
    /// A run folder: its `meta.json` names the algorithm.
    Run(&'static Algorithm),
    /// A Trash-Grid pipeline folder (`low/`, `high/`, `mix/` stage folders, no `meta.json`).
    Pipeline,
}

/// Reads what `path` is from its own `meta.json` (or, for a pipeline folder, from its stage
/// folders'); anything else is an error saying what was expected.
pub fn recognise(path: &Path) -> anyhow::Result<Recognised> {
    if path.join(META_FILE).is_file() {
        let meta = RunDir::open(path)?.meta()?;
        let Some(a) = find(&meta.algorithm) else {
            let known: Vec<&str> = ALGORITHMS.iter().map(|a| a.name).collect();
            bail!(
                "{}: unknown algorithm `{}` (known: {})",
                path.join(META_FILE).display(),
                meta.algorithm,
                known.join(", ")
            );
        };
        return Ok(Recognised::Run(a));
    }
    if crate::gmah::trash::deploy::find_pipeline(path).is_some() {
        return Ok(Recognised::Pipeline);
    }
    bail!(
        "{}: not a run folder (no {META_FILE}) nor a Trash-Grid pipeline folder (no low/, \
         high/ or mix/ stage)",
        path.display()
    )
}

/// A finished evaluation, rendered both ways `gmah-train eval` prints it.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// The report as pretty JSON (`--json`).
    pub json: String,
    /// One human-readable line.
    pub line: String,
}

impl Evaluation {
    /// Renders `report` (its JSON keeps the struct's field order).
    pub fn of<R: serde::Serialize>(report: &R, line: String) -> anyhow::Result<Self> {
        Ok(Evaluation {
            json: serde_json::to_string_pretty(report)?,
            line,
        })
    }
}

/// `gmah-train eval --run path`: evaluates the folder with its algorithm's evaluator.
pub fn evaluate(
    path: &Path,
    episodes: usize,
    greedy: bool,
    seed: u64,
    deploy: &DeployOpts,
) -> anyhow::Result<Evaluation> {
    let recognised = recognise(path)?;
    if let Recognised::Run(_) = recognised {
        check_config(path)?;
    }
    let family = match recognised {
        Recognised::Pipeline => Family::TrashGmah,
        Recognised::Run(a) if !a.evaluable => bail!(
            "{}: a `{}` run is not evaluated on its own (evaluate the folder of the level \
             trained on it)",
            path.display(),
            a.name
        ),
        Recognised::Run(a) => a.family,
    };
    match family {
        _ if !deploy.is_empty() && family != Family::TrashGmah => bail!(
            "{}: --set and --trace apply to Trash-Grid GMAH pipelines only",
            path.display()
        ),
        Family::Marl => {
            let rep = crate::algos::marl::policy::eval_run(path, episodes, greedy, seed)?;
            Evaluation::of(&rep, rep.line())
        }
        Family::TrashGmah => {
            let rep = crate::gmah::trash::evaluate::evaluate_folder(
                path, episodes, greedy, seed, deploy,
            )?;
            Evaluation::of(&rep, rep.line())
        }
        Family::DoorKey => {
            let rep = eval_doorkey(path, episodes, greedy, seed)
                .with_context(|| format!("evaluating {}", path.display()))?;
            let line = format!(
                "{}: {} over {} episodes: mean return {:.4}, median {:.4}, min {:.4}, success {:.1}%, mean length {:.1}",
                rep.run, rep.algorithm, rep.episodes, rep.mean_return, rep.median_return,
                rep.min_return, 100.0 * rep.success_rate, rep.mean_length
            );
            Evaluation::of(&rep, line)
        }
    }
}

/// A run folder's `config.json` must read, and the environment it names (if it names one) must
/// be the one the checkpoint was trained on (`meta.json` `extra.env_config`).
fn check_config(path: &Path) -> anyhow::Result<()> {
    let file = path.join(crate::harness::checkpoint::CONFIG_FILE);
    let cfg: serde_json::Value = crate::harness::checkpoint::read_json(&file)?;
    anyhow::ensure!(cfg.is_object(), "{}: not a JSON object", file.display());
    crate::harness::config::check_sizes(&cfg).with_context(|| file.display().to_string())?;
    let meta = RunDir::open(path)?.meta()?;
    let trained = &meta.extra["env_config"];
    if let Some(env) = cfg.get("env") {
        if !trained.is_null() && !same_json(env, trained) {
            bail!(
                "{}: `env` is {env}, but the checkpoint was trained on {trained}                  ({} `extra.env_config`)",
                file.display(),
                path.join(META_FILE).display()
            );
        }
    }
    Ok(())
}

/// JSON equality with numbers compared at f32 precision (`meta.json` holds f32 fields widened to
/// f64, `config.json` their shortest f32 text).
fn same_json(a: &serde_json::Value, b: &serde_json::Value) -> bool {
    use serde_json::Value as V;
    match (a, b) {
        (V::Number(x), V::Number(y)) => match (x.as_f64(), y.as_f64()) {
            (Some(x), Some(y)) => (x - y).abs() <= 1e-6 * x.abs().max(y.abs()).max(1.0),
            _ => x == y,
        },
        (V::Array(x), V::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(u, v)| same_json(u, v))
        }
        (V::Object(x), V::Object(y)) => {
            x.len() == y.len()
                && x.iter()
                    .all(|(k, u)| y.get(k).is_some_and(|v| same_json(u, v)))
        }
        _ => a == b,
    }
}

/// Evaluates the policy of a DoorKey run folder (PPO, A2C or a GMAH high level).
pub fn eval_doorkey(
    run: &Path,
    episodes: usize,
    greedy: bool,
    seed: u64,
) -> anyhow::Result<EvalReport> {
    let dir = RunDir::open(run)?;
    let meta = dir.meta()?;
    let env_cfg: DoorKeyConfig = serde_json::from_value(meta.extra["env_config"].clone())
        .with_context(|| {
            format!(
                "{}: extra.env_config",
                dir.file(crate::harness::checkpoint::META_FILE).display()
            )
        })?;
    if meta.env != "doorkey" {
        bail!(
            "{}: env `{}` is not supported by eval yet",
            run.display(),
            meta.env
        );
    }
    let mut env = DoorKey::new(env_cfg)?;
    let (rets, lens, succ) = match meta.algorithm.as_str() {
        "ppo" | "a2c" => {
            let (policy, _) = ppo::load_flat_policy(&dir)?;
            let mut ctrl = FlatController::new(&policy, rng_for(seed, 99), greedy);
            run_episodes(&mut env, &mut ctrl, episodes, seed)?
        }
        "gmah-high" => {
            let mut ctrl = crate::gmah::doorkey::high::GmahController::load(&dir, seed, greedy)?;
            run_episodes(&mut env, &mut ctrl, episodes, seed)?
        }
        other => bail!("{}: cannot evaluate algorithm `{other}`", run.display()),
    };
    Ok(report(
        &run.display().to_string(),
        &meta.algorithm,
        greedy,
        &rets,
        &lens,
        &succ,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_unique_and_found() {
        for a in &ALGORITHMS {
            assert_eq!(find(a.name), Some(a));
            assert_eq!(ALGORITHMS.iter().filter(|b| b.name == a.name).count(), 1);
        }
        assert!(find("vdn").is_none());
    }
}
