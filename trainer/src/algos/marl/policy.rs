//! A trained MARL baseline as a team policy: [`MarlAlgo`] names the four, [`TeamPolicy`]
//! loads any of their run folders and acts from the environment's observations, and
//! [`eval_run`] evaluates a folder with the Trash-Grid metrics of [`crate::envs::trash::eval`]
//! (what `gmah-train eval --run` and the experiment use).

use std::path::Path;

use anyhow::{bail, Context};
use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use gmah_env::trash_grid::TrashGrid;
use gmah_env::{Action, ParallelEnv};

use crate::algos::coma::ComaConfig;
use crate::algos::mappo::MappoConfig;
use crate::algos::marl::{Actor, Dims, Encoding, ObsEncoder};
use crate::algos::qmix::{self, QmixConfig, RnnAgent};
use crate::core::rng::{derive, rng_for};
use crate::envs::trash::eval::{play, report, TrashReport};
use crate::harness::checkpoint::{read_json, RunDir, CONFIG_FILE};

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
        // MAPPO, IPPO and COMA act with the same shared actor; only its config key differs.
        let actor_policy = |env: &gmah_env::trash_grid::TrashGridConfig,
                            encoding: Encoding,
                            hidden: &[usize],
                            use_mask: bool,
                            rng: &mut rand_chacha::ChaCha8Rng|
         -> anyhow::Result<TeamPolicy> {
            let dims = Dims::of(&crate::envs::trash::make_env(env)?);
            let encoder = ObsEncoder::new(encoding, env, dims);
            Ok(TeamPolicy::Actor {
                actor: Actor::new(dims, encoder, hidden, &vm, rng)?,
                use_mask,
                greedy,
                rng: rng_for(seed, 99),
            })
        };
        let policy = match algo {
            MarlAlgo::Mappo | MarlAlgo::Ippo => {
                let c: MappoConfig = read_json(&cfg_path)?;
                actor_policy(&c.env, c.encoding, &c.hidden, c.use_action_mask, &mut rng)?
            }
            MarlAlgo::Coma => {
                let c: ComaConfig = read_json(&cfg_path)?;
                actor_policy(
                    &c.env,
                    c.encoding,
                    &c.actor_hidden,
                    c.use_action_mask,
                    &mut rng,
                )?
            }
            MarlAlgo::Qmix => {
                let c: QmixConfig = read_json(&cfg_path)?;
                let dims = Dims::of(&crate::envs::trash::make_env(&c.env)?);
                let enc = ObsEncoder::new(c.encoding, &c.env, dims);
                let agent = RnnAgent::new(dims, enc, c.hidden, &vm, &mut rng)?;
                TeamPolicy::Qmix {
                    agent,
                    dims,
                    use_mask: c.use_action_mask,
                    hidden: None,
                    last: vec![None; dims.n_agents],
                }
            }
        };
        crate::algos::marl::load_model(&dir, &vm)
            .with_context(|| format!("loading {}", run.display()))?;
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
                let w = agent.in_dim();
                let mut x = vec![0.0f32; n * w];
                for a in 0..n {
                    qmix::write_agent_row(
                        &mut x[a * w..(a + 1) * w],
                        *dims,
                        &agent.enc,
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
/// `gmah-train eval` convention of [`crate::envs::trash::eval`]).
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
    let mut env = crate::envs::trash::make_env(&env_cfg)?;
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
