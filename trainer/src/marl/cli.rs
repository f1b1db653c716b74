//! The MARL part of the `gmah-train` command line: `gmah-train trash mappo|qmix|coma|ippo
//! [--config FILE] [--steps N] [--seed S] [--quiet] --out DIR`, and `gmah-train eval --run DIR` on
//! such a run folder (the Trash-Grid metrics of [`crate::trash::eval`]).
//!
//! A `--config` file holds some of the algorithm's config fields (JSON); the rest keep the
//! algorithm's defaults (IPPO's defaults are MAPPO's with a local critic and individual rewards).
//! An `--out` folder holding a checkpoint of the same config is resumed, a finished one returns
//! its summary (see [`crate::marl`]).

use std::path::Path;

use anyhow::{bail, Context};
use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use gmah_env::trash_grid::TrashGrid;
use gmah_env::{Action, ParallelEnv};
use serde::{de::DeserializeOwned, Serialize};

use crate::checkpoint::{read_json, RunDir, CONFIG_FILE};
use crate::core::rng::{derive, rng_for};
use crate::marl::coma::ComaConfig;
use crate::marl::mappo::MappoConfig;
use crate::marl::qmix::{self, QmixConfig, RnnAgent};
use crate::marl::{ippo, Actor, Dims, MarlSummary};
use crate::trash::eval::{play, report, TrashReport};

/// The four baselines.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MarlAlgo {
    Mappo,
    Ippo,
    Coma,
    Qmix,
}

impl MarlAlgo {
    pub fn name(self) -> &'static str {
        match self {
            MarlAlgo::Mappo => "mappo",
            MarlAlgo::Ippo => "ippo",
            MarlAlgo::Coma => "coma",
            MarlAlgo::Qmix => "qmix",
        }
    }

    pub fn from_name(s: &str) -> Option<Self> {
        [
            MarlAlgo::Mappo,
            MarlAlgo::Ippo,
            MarlAlgo::Coma,
            MarlAlgo::Qmix,
        ]
        .into_iter()
        .find(|a| a.name() == s)
    }
}

/// `defaults` with the JSON file at `path` deep-merged over them (see
/// [`crate::harness::config`]).
pub fn load_over<C: Serialize + DeserializeOwned>(
    defaults: C,
    path: Option<&Path>,
) -> anyhow::Result<C> {
    Ok(crate::harness::config::load(path, defaults)?)
}

/// Runs `gmah-train trash <algo> ...` and returns its summary.
pub fn train(
    algo: MarlAlgo,
    config: Option<&Path>,
    steps: Option<u64>,
    seed: Option<u64>,
    quiet: bool,
    out: &Path,
) -> anyhow::Result<MarlSummary> {
    anyhow::ensure!(steps != Some(0), "--steps must be at least 1");
    let ctx = || format!("training {} into {}", algo.name(), out.display());
    Ok(match algo {
        MarlAlgo::Mappo | MarlAlgo::Ippo => {
            let defaults = if algo == MarlAlgo::Mappo {
                MappoConfig::default()
            } else {
                ippo::default_config()
            };
            let mut c = load_over(defaults, config)?;
            steps.inspect(|&s| c.total_steps = s);
            seed.inspect(|&s| c.seed = s);
            if algo == MarlAlgo::Mappo {
                crate::marl::mappo::train(&c, out, quiet).with_context(ctx)?
            } else {
                ippo::train(&c, out, quiet).with_context(ctx)?
            }
        }
        MarlAlgo::Coma => {
            let mut c = load_over(ComaConfig::default(), config)?;
            steps.inspect(|&s| c.total_steps = s);
            seed.inspect(|&s| c.seed = s);
            crate::marl::coma::train(&c, out, quiet).with_context(ctx)?
        }
        MarlAlgo::Qmix => {
            let mut c = load_over(QmixConfig::default(), config)?;
            steps.inspect(|&s| c.total_steps = s);
            seed.inspect(|&s| c.seed = s);
            qmix::train(&c, out, quiet).with_context(ctx)?
        }
    })
}

/// `train` and print the summary as JSON (the `gmah-train trash <algo>` command).
pub fn run(
    algo: MarlAlgo,
    config: Option<&Path>,
    steps: Option<u64>,
    seed: Option<u64>,
    quiet: bool,
    out: &Path,
) -> anyhow::Result<()> {
    let s = train(algo, config, steps, seed, quiet, out)?;
    println!("{}", serde_json::to_string_pretty(&s)?);
    Ok(())
}

/// A trained team, acting from the environment's observations.
pub enum TeamPolicy {
    /// MAPPO, IPPO, COMA: the shared actor (sampled, or argmax if greedy).
    Actor {
        actor: Actor,
        use_mask: bool,
        greedy: bool,
        rng: rand_chacha::ChaCha8Rng,
    },
    /// QMIX: greedy over the agents' Q values (EPyMARL's test mode), GRU state carried.
    Qmix {
        agent: RnnAgent,
        dims: Dims,
        use_mask: bool,
        hidden: Option<Tensor>,
        last: Vec<Option<Action>>,
    },
}

impl TeamPolicy {
    /// Loads the policy of a run folder.
    pub fn load(run: &Path, greedy: bool, seed: u64) -> anyhow::Result<(Self, String)> {
        let dir = RunDir::open(run)?;
        let meta = dir.meta()?;
        let Some(algo) = MarlAlgo::from_name(&meta.algorithm) else {
            bail!(
                "{}: `{}` is not a MARL baseline",
                run.display(),
                meta.algorithm
            )
        };
        let cfg_path = dir.file(CONFIG_FILE);
        let vm = VarMap::new();
        let mut rng = rng_for(seed, 0);
        let policy = match algo {
            MarlAlgo::Mappo | MarlAlgo::Ippo => {
                let c: MappoConfig = read_json(&cfg_path)?;
                let dims = Dims::of(&crate::trash::make_env(&c.env)?);
                let actor = Actor::new(dims, &c.hidden, &vm, &mut rng)?;
                TeamPolicy::Actor {
                    actor,
                    use_mask: c.use_action_mask,
                    greedy,
                    rng: rng_for(seed, 99),
                }
            }
            MarlAlgo::Coma => {
                let c: ComaConfig = read_json(&cfg_path)?;
                let dims = Dims::of(&crate::trash::make_env(&c.env)?);
                let actor = Actor::new(dims, &c.actor_hidden, &vm, &mut rng)?;
                TeamPolicy::Actor {
                    actor,
                    use_mask: c.use_action_mask,
                    greedy,
                    rng: rng_for(seed, 99),
                }
            }
            MarlAlgo::Qmix => {
                let c: QmixConfig = read_json(&cfg_path)?;
                let dims = Dims::of(&crate::trash::make_env(&c.env)?);
                let agent = RnnAgent::new(dims, c.hidden, &vm, &mut rng)?;
                TeamPolicy::Qmix {
                    agent,
                    dims,
                    use_mask: c.use_action_mask,
                    hidden: None,
                    last: vec![None; dims.n_agents],
                }
            }
        };
        crate::marl::load_model(&dir, &vm).with_context(|| format!("loading {}", run.display()))?;
        Ok((policy, algo.name().to_string()))
    }

    /// Forgets the recurrent state (call at every episode start).
    pub fn reset(&mut self) {
        if let TeamPolicy::Qmix { hidden, last, .. } = self {
            *hidden = None;
            last.iter_mut().for_each(|l| *l = None);
        }
    }

    /// Writes the joint action for the environment's current step.
    pub fn act(&mut self, env: &TrashGrid, out: &mut [Action]) -> crate::Result<()> {
        let n = env.n_agents();
        let (d, na) = (env.observation_dim(), env.n_actions());
        let mut obs = vec![0.0f32; n * d];
        let mut avail = vec![false; n * na];
        for a in 0..n {
            env.write_observation(a, &mut obs[a * d..(a + 1) * d]);
            env.write_action_mask(a, &mut avail[a * na..(a + 1) * na]);
        }
        match self {
            TeamPolicy::Actor {
                actor,
                use_mask,
                greedy,
                rng,
            } => {
                let mut rows = Vec::new();
                actor.rows(&obs, &mut rows);
                let mut lp = vec![0.0; n];
                actor.act(&rows, &avail, *use_mask, *greedy, rng, out, &mut lp)
            }
            TeamPolicy::Qmix {
                agent,
                dims,
                use_mask,
                hidden,
                last,
            } => {
                let w = qmix::agent_in(*dims);
                let mut x = vec![0.0f32; n * w];
                for a in 0..n {
                    qmix::write_agent_row(
                        &mut x[a * w..(a + 1) * w],
                        *dims,
                        &obs[a * d..(a + 1) * d],
                        last[a],
                        a,
                    );
                }
                let h = match hidden.take() {
                    Some(h) => h,
                    None => agent.zero_hidden(n)?,
                };
                let (q, h) = agent.step(&Tensor::from_vec(x, (n, w), &Device::Cpu)?, &h)?;
                *hidden = Some(h);
                let q = q.flatten_all()?.to_vec1::<f32>()?;
                let all = vec![true; na];
                for a in 0..n {
                    let av = if *use_mask {
                        &avail[a * na..(a + 1) * na]
                    } else {
                        &all[..]
                    };
                    out[a] = qmix::masked_argmax(&q[a * na..(a + 1) * na], av).0 as Action;
                    last[a] = Some(out[a]);
                }
                Ok(())
            }
        }
    }
}

/// Evaluates a MARL run folder on `episodes` episodes seeded `derive(seed, [k])` (the
/// `gmah-train eval` convention of [`crate::trash::eval`]).
pub fn eval_run(
    run: &Path,
    episodes: usize,
    greedy: bool,
    seed: u64,
) -> anyhow::Result<TrashReport> {
    let (mut policy, name) = TeamPolicy::load(run, greedy, seed)?;
    let dir = RunDir::open(run)?;
    let meta = dir.meta()?;
    let env_cfg: gmah_env::trash_grid::TrashGridConfig =
        serde_json::from_value(meta.extra["env_config"].clone())
            .with_context(|| format!("{}: extra.env_config", run.display()))?;
    let mut env = crate::trash::make_env(&env_cfg)?;
    let mut eps = Vec::with_capacity(episodes);
    for k in 0..episodes {
        env.reset_in_place(derive(seed, &[k as u64]));
        policy.reset();
        eps.push(play(&mut env, &mut |e, a| policy.act(e, a))?);
    }
    let mode = match (name.as_str(), greedy) {
        ("qmix", _) => "greedy",
        (_, true) => "greedy",
        _ => "sampled",
    };
    Ok(report(&format!("{name} ({mode})"), seed, &eps))
}

/// `gmah-train eval --run DIR` on a MARL run folder.
pub fn eval(
    run: &Path,
    episodes: usize,
    greedy: bool,
    seed: u64,
    json: bool,
) -> anyhow::Result<()> {
    let rep = eval_run(run, episodes, greedy, seed)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&rep)?);
    } else {
        println!("{}", rep.line());
    }
    Ok(())
}
