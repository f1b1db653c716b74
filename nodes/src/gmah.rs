//! The GMAH policies of a trained Trash-Grid pipeline folder (`gmah_trainer::trash::deploy`)
//! behind the node traits: [`GmahRobot`] (the frozen low level, one robot), [`GmahSubgoals`]
//! (the high level's goal values, the subgoal choice and the adaptive trigger) and
//! [`GmahMixer`] (the fine-tuned goal mixer). The random streams follow the trainer's
//! determinism contract (`agent_rngs(seed, episode, agent)`: the high stream once per decision,
//! the low stream once per step), so the graph reproduces `TeamEvaluator` exactly.

use std::path::Path;
use std::sync::Arc;

use anyhow::{bail, Context as _};
use gmah_msgs::Limits;
use gmah_trainer::trash::deploy::{agent_rngs, ActMode, Pipeline};
use rand_chacha::ChaCha8Rng;

use crate::policy::{GoalMixer, RobotPolicy, Schedule, SubgoalPolicy};

/// Loads a pipeline folder and checks it fits the graph.
pub fn load_pipeline(path: &Path, limits: &Limits) -> anyhow::Result<Arc<Pipeline>> {
    let pipeline = Pipeline::load(path)
        .with_context(|| format!("loading the GMAH checkpoint {}", path.display()))?;
    let spec = &pipeline.low.nets.spec;
    if spec.n_agents != usize::from(limits.n_agents) || spec.raw_obs_dim != limits.observation_dim {
        bail!(
            "checkpoint {} is for {} agents with {}-value observations; the graph has {} agents with {}",
            path.display(),
            spec.n_agents,
            spec.raw_obs_dim,
            limits.n_agents,
            limits.observation_dim
        );
    }
    Ok(Arc::new(pipeline))
}

/// The schedule a pipeline was trained with (C and adaptive on/off).
pub fn schedule_of(pipeline: &Pipeline) -> Schedule {
    Schedule {
        interval: pipeline.sched.max_interval,
        adaptive: pipeline.sched.adaptive,
    }
}

fn report(what: &str, e: impl std::fmt::Display) {
    log::error!("GMAH {what} failed: {e}");
}

/// One robot's low level.
pub struct GmahRobot {
    pipeline: Arc<Pipeline>,
    mode: ActMode,
    agent: usize,
    rng: ChaCha8Rng,
}

impl GmahRobot {
    pub fn new(pipeline: Arc<Pipeline>, seed: u64, agent: usize) -> Self {
        let mode = pipeline.default_mode(seed);
        GmahRobot {
            rng: agent_rngs(mode.seed, 0, agent).1,
            pipeline,
            mode,
            agent,
        }
    }
}

impl RobotPolicy for GmahRobot {
    fn begin_episode(&mut self, episode: u32) {
        self.rng = agent_rngs(self.mode.seed, u64::from(episode), self.agent).1;
    }
    fn act(&mut self, obs: &[f32], subgoal: u8) -> u8 {
        let low = &self.pipeline.low;
        let g = usize::from(subgoal);
        let action = if self.mode.low_sampled {
            low.sample(self.agent, obs, g, &mut self.rng)
        } else {
            low.act(self.agent, obs, g)
        };
        action.unwrap_or_else(|e| {
            report("low level", e);
            0
        })
    }
}

/// The high level for every robot, with the adaptive trigger when the pipeline has one.
pub struct GmahSubgoals {
    pipeline: Arc<Pipeline>,
    mode: ActMode,
    rngs: Vec<ChaCha8Rng>,
}

impl GmahSubgoals {
    pub fn new(pipeline: Arc<Pipeline>, seed: u64) -> Self {
        let mode = pipeline.default_mode(seed);
        let n = pipeline.low.nets.spec.n_agents;
        GmahSubgoals {
            rngs: (0..n).map(|i| agent_rngs(mode.seed, 0, i).0).collect(),
            pipeline,
            mode,
        }
    }
}

impl SubgoalPolicy for GmahSubgoals {
    fn begin_episode(&mut self, agent: usize, episode: u32) {
        self.rngs[agent] = agent_rngs(self.mode.seed, u64::from(episode), agent).0;
    }
    fn values(&mut self, agent: usize, obs: &[f32], values: &mut [f32]) {
        match self.pipeline.high.goal_values(agent, obs) {
            Ok(q) => values.copy_from_slice(&q[..values.len()]),
            Err(e) => {
                report("goal values", e);
                values.iter_mut().for_each(|v| *v = 0.0);
            }
        }
    }
    fn choose(&mut self, agent: usize, obs: &[f32], values: &[f32]) -> u8 {
        let chosen = if self.mode.high_sampled {
            self.pipeline.high.sample(agent, obs, &mut self.rngs[agent])
        } else {
            Ok(gmah_trainer::core::dist::argmax_row(values))
        };
        chosen.map(|g| g as u8).unwrap_or_else(|e| {
            report("subgoal choice", e);
            0
        })
    }
    fn adaptive_trigger(&mut self, agent: usize, prev_obs: &[f32], obs: &[f32]) -> bool {
        let p = &self.pipeline;
        let Some(trigger) = &p.trigger else {
            return false;
        };
        let verdict = (|| -> gmah_trainer::Result<bool> {
            let phi_t = trigger.features(&p.low, prev_obs)?;
            let phi_next = trigger.features(&p.low, obs)?;
            let q_t = p.high.goal_values(agent, prev_obs)?;
            let q_next = p.high.goal_values(agent, obs)?;
            Ok(trigger.fires(&phi_t, &phi_next, &q_t, &q_next))
        })();
        verdict.unwrap_or_else(|e| {
            report("adaptive trigger", e);
            false
        })
    }
}

/// The fine-tuned goal mixer (falls back to the sum of the values for a pipeline without one).
pub struct GmahMixer {
    pipeline: Arc<Pipeline>,
}

impl GmahMixer {
    pub fn new(pipeline: Arc<Pipeline>) -> Self {
        GmahMixer { pipeline }
    }
}

impl GoalMixer for GmahMixer {
    fn q_tot(&mut self, state: &[f32], agent_q: &[f32]) -> f32 {
        match &self.pipeline.mixer {
            Some(mixer) => mixer.q_tot(state, agent_q).unwrap_or_else(|e| {
                report("goal mixer", e);
                0.0
            }),
            None => agent_q.iter().sum(),
        }
    }
}
