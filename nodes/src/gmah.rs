//! The GMAH policies of a trained Trash-Grid pipeline folder (`gmah_trainer::gmah::trash::deploy`)
//! behind the node traits: [`GmahRobot`] (the frozen low level, one robot), [`GmahSubgoals`]
//! (the high level's goal values, the subgoal choice and the adaptive trigger) and
//! [`GmahMixer`] (the fine-tuned goal mixer). The random streams follow the trainer's
//! determinism contract (`agent_rngs(seed, episode, agent)`: the high stream once per decision,
//! the low stream once per step), so the graph reproduces `TeamEvaluator` exactly.
//!
//! Slot kinds: the networks tell small trash from split pieces by the episode's
//! [`SlotKinds`] (which slots started big), which both policies read off the step-0
//! observation `begin_episode` gets, afresh every episode. When a node did not see step 0 (it
//! joined the episode late), it falls back to the seeded slot order (small trash first), which
//! is exact for seeded layouts only, and logs a warning.

use std::path::Path;
use std::sync::Arc;

use anyhow::{bail, Context as _};
use gmah_env::trash_grid::N_SUBGOALS;
use gmah_msgs::Limits;
use gmah_trainer::gmah::trash::deploy::{agent_rngs, ActMode, Pipeline, SlotKinds};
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
    pipeline.sched
}

fn report(what: &str, e: impl std::fmt::Display) {
    log::error!("GMAH {what} failed: {e}");
}

/// The slot kinds of an episode from its step-0 observation, or the seeded fallback (logged)
/// when `who` did not see it or it is not a reset observation.
fn episode_kinds(
    pipeline: &Pipeline,
    first_obs: Option<&[f32]>,
    who: &str,
    episode: u32,
) -> SlotKinds {
    match first_obs.map(|o| pipeline.kinds_from_first_observation(o)) {
        Some(Ok(kinds)) => kinds,
        Some(Err(e)) => {
            log::warn!(
                "{who}: episode {episode}: cannot read the slot kinds ({e}); assuming the \
                 seeded slot order (small trash first)"
            );
            pipeline.seeded_kinds()
        }
        None => {
            log::warn!(
                "{who}: joined episode {episode} after its first observation; assuming the \
                 seeded slot order (small trash first)"
            );
            pipeline.seeded_kinds()
        }
    }
}

/// One robot's low level.
pub struct GmahRobot {
    pipeline: Arc<Pipeline>,
    mode: ActMode,
    agent: usize,
    rng: ChaCha8Rng,
    /// The running episode's slot kinds (seeded until the first `begin_episode`).
    kinds: SlotKinds,
}

impl GmahRobot {
    pub fn new(pipeline: Arc<Pipeline>, seed: u64, agent: usize) -> Self {
        let mode = pipeline.default_mode(seed);
        GmahRobot {
            rng: agent_rngs(mode.seed, 0, agent).1,
            kinds: pipeline.seeded_kinds(),
            pipeline,
            mode,
            agent,
        }
    }

    /// The slot kinds the robot uses in the running episode.
    pub fn slot_kinds(&self) -> SlotKinds {
        self.kinds
    }
}

impl RobotPolicy for GmahRobot {
    fn begin_episode(&mut self, episode: u32, first_obs: Option<&[f32]>) {
        self.rng = agent_rngs(self.mode.seed, u64::from(episode), self.agent).1;
        let who = format!("robot {}", self.agent);
        self.kinds = episode_kinds(&self.pipeline, first_obs, &who, episode);
    }
    fn act(&mut self, obs: &[f32], subgoal: u8) -> u8 {
        let low = &self.pipeline.low;
        let g = usize::from(subgoal);
        let action = if self.mode.low_sampled {
            low.sample(self.agent, obs, &self.kinds, g, &mut self.rng)
        } else {
            low.act(self.agent, obs, &self.kinds, g)
        };
        action.unwrap_or_else(|e| {
            report("low level", e);
            0
        })
    }
}

/// What the high level computed on one observation: its goal values and, once the trigger
/// asked, the trigger's features.
#[derive(Debug, Clone)]
struct Computed {
    obs: Vec<f32>,
    q: Option<[f32; N_SUBGOALS]>,
    phi: Option<Vec<f32>>,
}

/// The high level for every robot, with the adaptive trigger when the pipeline has one.
pub struct GmahSubgoals {
    pipeline: Arc<Pipeline>,
    mode: ActMode,
    rngs: Vec<ChaCha8Rng>,
    /// Per robot: the slot kinds of the episode it is in (robots may be in different
    /// episodes for a moment at an episode boundary).
    kinds: Vec<SlotKinds>,
    /// Per robot: the values of its two latest observations. Each step the coordinator asks
    /// for the values of `o_t` and the trigger for `(o_{t-1}, o_t)`, whose goal values and
    /// features were mostly computed already (pure functions of the observation and the
    /// episode's slot kinds, so reusing them changes nothing).
    memo: Vec<[Option<Computed>; 2]>,
}

impl GmahSubgoals {
    pub fn new(pipeline: Arc<Pipeline>, seed: u64) -> Self {
        let mode = pipeline.default_mode(seed);
        let n = pipeline.low.nets.spec.n_agents;
        GmahSubgoals {
            rngs: (0..n).map(|i| agent_rngs(mode.seed, 0, i).0).collect(),
            kinds: vec![pipeline.seeded_kinds(); n],
            memo: vec![[None, None]; n],
            pipeline,
            mode,
        }
    }

    /// The slot kinds used for robot `agent` in its running episode.
    pub fn slot_kinds(&self, agent: usize) -> SlotKinds {
        self.kinds[agent]
    }

    /// Robot `agent`'s memo entry for `obs` (the older entry is replaced on a miss).
    fn entry(&mut self, agent: usize, obs: &[f32]) -> &mut Computed {
        let slots = &mut self.memo[agent];
        let k = match slots
            .iter()
            .position(|c| c.as_ref().is_some_and(|c| c.obs == obs))
        {
            Some(k) => k,
            None => {
                // Slot 1 holds the newer entry: move it down and start afresh in slot 1.
                slots.swap(0, 1);
                slots[1] = Some(Computed {
                    obs: obs.to_vec(),
                    q: None,
                    phi: None,
                });
                1
            }
        };
        slots[k].get_or_insert_with(|| Computed {
            obs: obs.to_vec(),
            q: None,
            phi: None,
        })
    }

    fn goal_values(
        &mut self,
        agent: usize,
        obs: &[f32],
    ) -> gmah_trainer::Result<[f32; N_SUBGOALS]> {
        let p = self.pipeline.clone();
        let kinds = self.kinds[agent];
        let e = self.entry(agent, obs);
        if let Some(q) = e.q {
            return Ok(q);
        }
        let q = p.high.goal_values(agent, obs, &kinds)?;
        e.q = Some(q);
        Ok(q)
    }

    fn features(&mut self, agent: usize, obs: &[f32]) -> gmah_trainer::Result<Vec<f32>> {
        let p = self.pipeline.clone();
        let kinds = self.kinds[agent];
        let e = self.entry(agent, obs);
        if let Some(phi) = &e.phi {
            return Ok(phi.clone());
        }
        let phi = p.trigger_features(obs, &kinds).unwrap_or_else(|| {
            Err(gmah_trainer::TrainerError::Config(
                "the pipeline has no trained trigger".into(),
            ))
        })?;
        e.phi = Some(phi.clone());
        Ok(phi)
    }
}

impl SubgoalPolicy for GmahSubgoals {
    fn begin_episode(&mut self, agent: usize, episode: u32, first_obs: Option<&[f32]>) {
        self.rngs[agent] = agent_rngs(self.mode.seed, u64::from(episode), agent).0;
        let who = format!("coordinator (robot {agent})");
        self.kinds[agent] = episode_kinds(&self.pipeline, first_obs, &who, episode);
        // The values depend on the episode's slot kinds.
        self.memo[agent] = [None, None];
    }
    fn values(&mut self, agent: usize, obs: &[f32], values: &mut [f32]) {
        match self.goal_values(agent, obs) {
            Ok(q) => values.copy_from_slice(&q[..values.len()]),
            Err(e) => {
                report("goal values", e);
                values.iter_mut().for_each(|v| *v = 0.0);
            }
        }
    }
    fn choose(&mut self, agent: usize, obs: &[f32], values: &[f32]) -> u8 {
        let rng = self.mode.high_sampled.then_some(&mut self.rngs[agent]);
        self.pipeline
            .choose_subgoal(obs, &self.kinds[agent], values, rng) as u8
    }
    fn adaptive_trigger(&mut self, agent: usize, prev_obs: &[f32], obs: &[f32]) -> bool {
        let p = self.pipeline.clone();
        let Some(trigger) = &p.trigger else {
            return false;
        };
        let mut verdict = || -> gmah_trainer::Result<bool> {
            let phi_t = self.features(agent, prev_obs)?;
            let phi_next = self.features(agent, obs)?;
            let q_t = self.goal_values(agent, prev_obs)?;
            let q_next = self.goal_values(agent, obs)?;
            Ok(trigger.fires(&phi_t, &phi_next, &q_t, &q_next))
        };
        let verdict = verdict();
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
        match self.pipeline.q_tot(state, agent_q) {
            Some(q) => q.unwrap_or_else(|e| {
                report("goal mixer", e);
                0.0
            }),
            None => agent_q.iter().sum(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gmah_env::trash_grid::{TrashGrid, TrashInfo, TrashKind, TrashLayout, TrashState};
    use gmah_env::ParallelEnv;
    use gmah_trainer::gmah::trash::deploy::TeamEvaluator;

    fn committed() -> Arc<Pipeline> {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../checkpoints/gmah_trash");
        Arc::new(Pipeline::load(&path).expect("checkpoints/gmah_trash loads"))
    }

    /// `env`'s (seeded) starting layout with the trash re-listed big first: the same grid in
    /// an order the seeded rule (first K1 slots small) gets wrong.
    fn big_first(env: &TrashGrid) -> TrashLayout {
        let mut layout = env.layout();
        layout.trash.sort_by_key(|t| t.kind != TrashKind::Big);
        layout
    }

    #[test]
    fn policies_read_the_slot_kinds_from_each_episodes_step_0() {
        let p = committed();
        let seed = 9;
        let mut env = TrashGrid::new(p.env.clone()).unwrap();
        env.reset_in_place(7);
        let layout = big_first(&env);
        env.reset_with_layout(&layout).unwrap();
        let kinds = SlotKinds::from_env(&env);
        assert_ne!(kinds, p.seeded_kinds());
        // The in-process team on the big-first layout (it reads the kinds off the env).
        let team = TeamEvaluator::new(&p, p.default_mode(seed));
        let mut trace = Vec::new();
        team.run_episode(&mut env, 4, Some(&mut trace)).unwrap();

        // The node policies see only observations. Start them in a seeded episode first, so
        // kinds kept from an earlier episode would show.
        let n = env.n_agents();
        let mut robots: Vec<GmahRobot> =
            (0..n).map(|i| GmahRobot::new(p.clone(), seed, i)).collect();
        let mut high = GmahSubgoals::new(p.clone(), seed);
        env.reset_in_place(3);
        let first = env.observations();
        for i in 0..n {
            robots[i].begin_episode(3, Some(&first[i]));
            high.begin_episode(i, 3, Some(&first[i]));
            assert_eq!(robots[i].slot_kinds(), p.seeded_kinds());
        }
        env.reset_with_layout(&layout).unwrap();
        let first = env.observations();
        for i in 0..n {
            robots[i].begin_episode(4, Some(&first[i]));
            high.begin_episode(i, 4, Some(&first[i]));
            assert_eq!(robots[i].slot_kinds(), kinds, "robot {i}");
            assert_eq!(high.slot_kinds(i), kinds, "robot {i}");
        }
        // Replaying the team's subgoals, the robots take the team's actions and the
        // coordinator computes its goal values, also once split pieces lie on the grid, where
        // the seeded kinds would change the low level's input.
        let (mut rewards, mut infos) = (vec![0.0; n], vec![TrashInfo::default(); n]);
        let mut kinds_mattered = false;
        for step in &trace {
            let obs = env.observations();
            let split_on_grid = env
                .trash()
                .iter()
                .any(|s| s.was_big && s.kind == TrashKind::Small && s.state == TrashState::OnGrid);
            for i in 0..n {
                let g = step.goals[i];
                let action = robots[i].act(&obs[i], g as u8);
                assert_eq!(action, step.actions[i], "step {} robot {i}", step.t);
                let mut v = [0.0; 4];
                high.values(i, &obs[i], &mut v);
                assert_eq!(v, p.high.goal_values(i, &obs[i], &kinds).unwrap());
                if split_on_grid {
                    let right = p.low.logits(i, &obs[i], &kinds, g).unwrap();
                    let seeded = p.low.logits(i, &obs[i], &p.seeded_kinds(), g).unwrap();
                    kinds_mattered |= right != seeded;
                }
            }
            env.step_in_place(&step.actions, &mut rewards, &mut infos)
                .unwrap();
        }
        assert!(
            kinds_mattered,
            "no step had a split piece whose label changes the input"
        );

        // Every episode starts afresh: a robot that missed step 0 falls back to the seeded
        // order (not the previous episode's kinds), as does a non-reset observation.
        robots[0].begin_episode(5, None);
        high.begin_episode(0, 5, None);
        assert_eq!(robots[0].slot_kinds(), p.seeded_kinds());
        assert_eq!(high.slot_kinds(0), p.seeded_kinds());
        let mut not_reset = first[1].clone();
        not_reset[4 * n + 2] = 0.0; // slot 0 gone
        robots[1].begin_episode(5, Some(&not_reset));
        assert_eq!(robots[1].slot_kinds(), p.seeded_kinds());
    }

    #[test]
    fn memoised_values_and_trigger_match_fresh_computation() {
        let p = committed();
        let trigger = p
            .trigger
            .as_ref()
            .expect("the committed pipeline has a trigger");
        let mut env = TrashGrid::new(p.env.clone()).unwrap();
        env.reset_in_place(21);
        let kinds = SlotKinds::from_env(&env);
        let team = TeamEvaluator::new(&p, p.default_mode(1));
        let mut trace = Vec::new();
        team.run_episode(&mut env, 0, Some(&mut trace)).unwrap();
        env.reset_in_place(21);
        let n = env.n_agents();
        let mut high = GmahSubgoals::new(p.clone(), 1);
        let first = env.observations();
        for (i, o) in first.iter().enumerate() {
            high.begin_episode(i, 0, Some(o));
        }
        let (mut rewards, mut infos) = (vec![0.0; n], vec![TrashInfo::default(); n]);
        let mut prev = first;
        let mut fired = 0;
        for step in &trace {
            env.step_in_place(&step.actions, &mut rewards, &mut infos)
                .unwrap();
            let obs = env.observations();
            for i in 0..n {
                // The coordinator's order: values of o_t, then the trigger on (o_{t-1}, o_t).
                let mut v = [0.0; 4];
                high.values(i, &obs[i], &mut v);
                assert_eq!(v, p.high.goal_values(i, &obs[i], &kinds).unwrap());
                let got = high.adaptive_trigger(i, &prev[i], &obs[i]);
                let phi = |o: &[f32]| p.trigger_features(o, &kinds).unwrap().unwrap();
                let q = |o: &[f32]| p.high.goal_values(i, o, &kinds).unwrap();
                let want = trigger.fires(&phi(&prev[i]), &phi(&obs[i]), &q(&prev[i]), &q(&obs[i]));
                assert_eq!(got, want, "step {} robot {i}", step.t);
                fired += usize::from(got);
            }
            prev = obs;
        }
        eprintln!("{fired} trigger firings over {} steps", trace.len());
    }
}
