//! Inference API for a trained Trash-Grid GMAH pipeline folder, for the ROS nodes and for
//! evaluation: [`LowLevelPolicy`] (robot node), [`HighLevelPolicy`], [`Trigger`] and
//! [`GoalMixer`] (coordinator node), and [`TeamEvaluator`], the in-process team that composes
//! exactly these pieces with the shared [`SubgoalScheduler`].
//!
//! Every call is batch-1 on the host, so a node that feeds the same observations in the same
//! order gets bit-identical outputs. The per-step calls (low-level logits, goal values, the
//! trigger's features, `Q_tot`) run on host copies of the weights made at load
//! ([`fast_mlp`]: no candle op per step); the candle forwards stay as the reference
//! (`*_candle`), and the two agree to float rounding (tested below).
//!
//! ## Determinism contract
//! An episode is fully determined by the layout seed, the pipeline folder, and the [`ActMode`]:
//! - `Greedy`: every choice is an argmax (high level over its goal values, low level over its
//!   logits; ties go to the lowest index). No random numbers are drawn.
//! - `Sampled { seed }`: agent i of episode k draws from two ChaCha8 streams,
//!   high `rng_for(seed, derive(k, [i, 0]))` and low `rng_for(seed, derive(k, [i, 1]))`
//!   ([`agent_rngs`]); the high stream is drawn once per subgoal decision (only when a decision
//!   is due), the low stream once per step, in step order. Nothing else consumes them.
//! - The low level may be greedy while the high level samples, or the reverse
//!   ([`ActMode::high_sampled`] / [`ActMode::low_sampled`]); the pipeline's default
//!   ([`Pipeline::default_mode`]) is the one its figures are measured with.
//!
//! Per step t the order is: (1) each agent whose scheduler has no subgoal gets one from the
//! high level on `o_t` (reason `initial` at the episode start, else the reason recorded at the
//! end of the previous step); (2) each agent acts `LowLevelPolicy::act(agent, o_t, g)`; (3) the
//! env steps (agents in id order); (4) per agent, `SubgoalScheduler::after_step` with the
//! step's achieved bitmask and the trigger's verdict on `(o_t, o_{t+1})`; a reported switch
//! clears the subgoal so (1) decides again at t + 1.
//!
//! ## Slot kinds
//! Every network input depends on the episode's [`SlotKinds`] (which trash slots started big,
//! so a type-1 reading is told apart as small trash or a split piece). [`TeamEvaluator`] reads
//! them from its environment; a node builds them from the episode's first (step-0) observation
//! with [`Pipeline::kinds_from_first_observation`], or, when it never saw that observation,
//! falls back to [`Pipeline::seeded_kinds`] (exact for seeded layouts only).

use std::path::{Path, PathBuf};

use gmah_env::trash_grid::{TrashGridConfig, N_SUBGOALS};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::core::dist::{argmax_row, sample_row};
use crate::core::rng::{derive, rng_for};
use crate::error::{Result, TrainerError};
use crate::gmah::scheduler::SchedulerConfig;
pub use crate::gmah::trash::mix::GoalMixer;
use crate::gmah::trash::nets::AgentNets;
pub use crate::gmah::trash::nets::SlotKinds;
use crate::gmah::trash::{HIGH_DIR, LOW_DIR, MIX_DIR};
use crate::harness::checkpoint::{RunDir, META_FILE};

use crate::gmah::trash::fast_mlp::{HostMixer, HostMlp, MAX_WIDTH};

mod evaluator;
pub use evaluator::*;

mod policies;
pub use policies::*;

/// The pipeline folder `path` belongs to (the folder itself or its parent, for a stage folder).
pub fn find_pipeline(path: &Path) -> Option<PathBuf> {
    let cands = [path.to_path_buf(), path.parent()?.to_path_buf()];
    cands
        .into_iter()
        .find(|p| p.join(LOW_DIR).join(META_FILE).is_file())
}

/// How a deployed team chooses (see the determinism contract).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ActMode {
    pub high_sampled: bool,
    pub low_sampled: bool,
    /// Seed of the per-agent streams (unused when nothing is sampled).
    pub seed: u64,
}

impl ActMode {
    pub fn greedy() -> Self {
        ActMode {
            high_sampled: false,
            low_sampled: false,
            seed: 0,
        }
    }
}

/// The (high, low) streams of agent `agent` in episode `episode`.
pub fn agent_rngs(seed: u64, episode: u64, agent: usize) -> (ChaCha8Rng, ChaCha8Rng) {
    (
        rng_for(seed, derive(episode, &[agent as u64, 0])),
        rng_for(seed, derive(episode, &[agent as u64, 1])),
    )
}

/// A loaded pipeline: everything a team needs.
pub struct Pipeline {
    pub path: PathBuf,
    pub env: TrashGridConfig,
    pub low: LowLevelPolicy,
    pub high: HighLevelPolicy,
    pub trigger: Option<Trigger>,
    /// Present when the pipeline was fine-tuned (the high level is then the fine-tuned one).
    pub mixer: Option<GoalMixer>,
    pub sched: SchedulerConfig,
    /// Whether the low level was trained to be run greedily by the high level.
    pub low_greedy: bool,
    /// Whether the high level chooses among the feasible subgoals only (its training config's
    /// `mask`; see [`Pipeline::feasible`]).
    pub mask: bool,
    /// Which stage's high level is loaded: `high` or `mix`.
    pub stage: &'static str,
    /// Host copies of the trigger's encoder and of the mixer (see [`fast_mlp`]).
    trigger_host: Option<HostMlp>,
    mixer_host: Option<HostMixer>,
}

impl Pipeline {
    /// Loads `path` (a pipeline folder, or one of its stage folders). The `mix/` stage is used
    /// when it has finished, unless `path` names the `high/` folder itself.
    pub fn load(path: &Path) -> Result<Self> {
        let root = find_pipeline(path).ok_or_else(|| TrainerError::BadRun {
            path: path.to_path_buf(),
            msg: format!("not a Trash-Grid GMAH pipeline folder (no {LOW_DIR}/{META_FILE})"),
        })?;
        let (low, low_meta) = crate::gmah::trash::low::load(&RunDir::open(&root.join(LOW_DIR))?)?;
        let env: TrashGridConfig = serde_json::from_value(low_meta.extra["env_config"].clone())
            .map_err(|e| TrainerError::BadRun {
                path: root.join(LOW_DIR).join(META_FILE),
                msg: format!("extra.env_config: {e}"),
            })?;
        let capacity = env.capacity;
        let hl = crate::gmah::trash::high::load(&RunDir::open(&root.join(HIGH_DIR))?)?;
        let want_high = path.file_name().is_some_and(|n| n == HIGH_DIR);
        let mix_dir = root.join(MIX_DIR);
        let (high, mixer, stage) = if !want_high && mix_dir.join(META_FILE).is_file() {
            let (h, m, meta) = crate::gmah::trash::mix::load(&RunDir::open(&mix_dir)?)?;
            if !meta.finished {
                return Err(TrainerError::BadRun {
                    path: mix_dir,
                    msg: "the mix stage has not finished (evaluate `<dir>/high` for the high \
                          level alone)"
                        .into(),
                });
            }
            (h, Some(m), "mix")
        } else {
            (hl.nets, None, "high")
        };
        let trigger = if hl.cfg.scheduler.adaptive {
            hl.trigger.map(|ae| Trigger {
                ae,
                thresholds: hl.cfg.trigger.thresholds,
            })
        } else {
            None
        };
        let check_actions = |nets: &AgentNets, what: &str| {
            if nets.spec.n_actions > MAX_ACTIONS || nets.spec.n_actions == 0 {
                return Err(TrainerError::BadRun {
                    path: root.clone(),
                    msg: format!(
                        "the {what} level has {} outputs (at most {MAX_ACTIONS})",
                        nets.spec.n_actions
                    ),
                });
            }
            Ok(())
        };
        check_actions(&low, "low")?;
        check_actions(&high, "high")?;
        if high.spec.n_actions < N_SUBGOALS {
            return Err(TrainerError::BadRun {
                path: root.clone(),
                msg: format!(
                    "the high level has {} outputs, {N_SUBGOALS} subgoals need as many",
                    high.spec.n_actions
                ),
            });
        }
        let trigger_host = match &trigger {
            Some(t) => Some(HostMlp::from_varmap(&t.ae.varmap, "trigger.encoder")?),
            None => None,
        };
        let mixer_host = mixer.as_ref().map(HostMixer::from_mixer).transpose()?;
        Ok(Pipeline {
            path: root,
            env,
            low: LowLevelPolicy {
                host: host_actors(&low)?,
                nets: low,
                temperature: hl.cfg.low_temperature,
                capacity,
            },
            high: HighLevelPolicy {
                host: host_actors(&high)?,
                nets: high,
            },
            trigger,
            trigger_host,
            mixer_host,
            mixer,
            sched: hl.cfg.scheduler,
            low_greedy: hl.cfg.low_greedy,
            mask: hl.cfg.mask,
            stage,
        })
    }

    /// The trigger's `phi(o)` ([`Trigger::features`]) on the host copy of its encoder; `None`
    /// without a trained trigger.
    pub fn trigger_features(&self, obs: &[f32], kinds: &SlotKinds) -> Option<Result<Vec<f32>>> {
        let enc = self.trigger_host.as_ref()?;
        Some((|| {
            check_obs(obs, self.low.nets.spec.raw_obs_dim)?;
            let d = self.low.nets.spec.obs_dim;
            if enc.in_dim() != d {
                return Err(TrainerError::Config(format!(
                    "the trigger reads {} features, the low level makes {d}",
                    enc.in_dim()
                )));
            }
            let mut f = [0.0f32; MAX_WIDTH];
            self.low.nets.normalized_features(obs, kinds, &mut f[..d]);
            let mut phi = vec![0.0; enc.out_dim()];
            enc.forward(&f[..d], &mut phi);
            Ok(phi)
        })())
    }

    /// [`Pipeline::trigger_features`] where a trigger is known to be there.
    fn phi(&self, obs: &[f32], kinds: &SlotKinds) -> Result<Vec<f32>> {
        self.trigger_features(obs, kinds).unwrap_or_else(|| {
            Err(TrainerError::Config(
                "the pipeline has no trained trigger".into(),
            ))
        })
    }

    /// `Q_tot` of the fine-tuned mixer ([`GoalMixer::q_tot`]) on the host copy of its
    /// weights; `None` for a pipeline without a mixer.
    pub fn q_tot(&self, state: &[f32], qs: &[f32]) -> Option<Result<f32>> {
        Some(self.mixer_host.as_ref()?.q_tot(state, qs))
    }

    /// The slot kinds of the episode whose first (step-0) observation is `first_obs` (any
    /// agent's; they all agree). Errors when it is not a reset observation of this pipeline's
    /// environment.
    pub fn kinds_from_first_observation(&self, first_obs: &[f32]) -> Result<SlotKinds> {
        check_obs(first_obs, self.low.nets.spec.raw_obs_dim)?;
        self.low.nets.kinds_from_first_observation(first_obs)
    }

    /// The fallback slot kinds for an episode whose first observation is unknown: those of a
    /// seeded layout (the first K1 slots small). Wrong for explicit layouts that list big trash
    /// before small (see [`SlotKinds`]).
    pub fn seeded_kinds(&self) -> SlotKinds {
        self.low.nets.seeded_kinds()
    }

    /// The subgoals agent `agent` may be given on its raw observation `obs` (bit g: subgoal g):
    /// all four when the pipeline does not mask, else [`crate::envs::trash::feasible_from_observation`].
    pub fn feasible(&self, obs: &[f32], kinds: &SlotKinds) -> u8 {
        if !self.mask {
            return 0b1111;
        }
        let s = &self.low.nets.spec;
        crate::envs::trash::feasible_from_observation(
            obs,
            s.env_agents,
            s.env_trash,
            kinds,
            self.env.capacity,
        )
    }

    /// The subgoal for agent `agent` from its goal values `q` on `obs`: the argmax, or a draw
    /// from `softmax(q)` with `rng`, over the feasible subgoals ([`Pipeline::feasible`]). The
    /// one rule the in-process team and the coordinator node both choose by.
    pub fn choose_subgoal(
        &self,
        obs: &[f32],
        kinds: &SlotKinds,
        q: &[f32],
        rng: Option<&mut ChaCha8Rng>,
    ) -> usize {
        let l = crate::envs::trash::masked(q, self.feasible(obs, kinds));
        match rng {
            Some(rng) => {
                let mut s = [0.0; N_SUBGOALS];
                sample_row(&l, &mut s, rng).0
            }
            None => argmax_row(&l),
        }
    }

    /// Changes one deployment setting, `key=value`, without retraining (`gmah-train eval
    /// --set`, for the evaluation sweeps of RECIPE.md): `low_temperature=F` (> 0),
    /// `mask=true|false`, `adaptive=true|false` (true needs a trained trigger), `eps1=F`,
    /// `eps2=F`, `max_interval=N` (>= 1).
    pub fn set(&mut self, key_value: &str) -> Result<()> {
        let bad = |msg: String| TrainerError::Config(format!("--set {key_value}: {msg}"));
        let (key, value) = key_value
            .split_once('=')
            .ok_or_else(|| bad("expected KEY=VALUE".into()))?;
        let float = || -> Result<f32> {
            value
                .parse::<f32>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| bad(format!("`{value}` is not a number")))
        };
        let flag = || -> Result<bool> {
            value
                .parse::<bool>()
                .map_err(|_| bad(format!("`{value}` is not true or false")))
        };
        match key {
            "low_temperature" => {
                let t = float()?;
                if t <= 0.0 {
                    return Err(bad("the temperature must be positive".into()));
                }
                self.low.temperature = t;
            }
            "mask" => self.mask = flag()?,
            "adaptive" => {
                let on = flag()?;
                if on && self.trigger.is_none() {
                    return Err(bad("this pipeline has no trained trigger".into()));
                }
                self.sched.adaptive = on;
            }
            "eps1" | "eps2" => {
                let v = float()?;
                let tr = self
                    .trigger
                    .as_mut()
                    .ok_or_else(|| bad("this pipeline has no trained trigger".into()))?;
                if key == "eps1" {
                    tr.thresholds.eps1 = v;
                } else {
                    tr.thresholds.eps2 = v;
                }
            }
            "max_interval" => {
                self.sched.max_interval = value
                    .parse::<u32>()
                    .ok()
                    .filter(|&c| c >= 1)
                    .ok_or_else(|| bad(format!("`{value}` is not a whole number >= 1")))?;
            }
            other => {
                return Err(bad(format!(
                    "unknown setting `{other}` (low_temperature, mask, adaptive, eps1, eps2,                      max_interval)"
                )))
            }
        }
        Ok(())
    }

    /// The mode the pipeline's figures are measured with: greedy high level (it acts on its
    /// goal values), the low level as it was during high-level training.
    pub fn default_mode(&self, seed: u64) -> ActMode {
        ActMode {
            high_sampled: false,
            low_sampled: !self.low_greedy,
            seed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::dist::sample_tempered;
    use gmah_env::trash_grid::TrashGrid;
    use gmah_env::ParallelEnv;

    fn committed() -> Pipeline {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../checkpoints/gmah_trash");
        Pipeline::load(&path).expect("checkpoints/gmah_trash loads")
    }

    fn close(a: f32, b: f32) -> bool {
        (a - b).abs() <= 1e-4 * (1.0 + a.abs().max(b.abs()))
    }

    /// The host forwards ([`fast_mlp`]) against candle's on the observations of played
    /// episodes: every low-level logit (all agents, all subgoals), goal value, trigger feature
    /// and `Q_tot` agrees to float rounding, and so does every greedy and sampled choice.
    #[test]
    fn host_forwards_match_candle() {
        let p = committed();
        assert!(p.trigger_host.is_some() && p.mixer_host.is_some());
        let team = TeamEvaluator::new(&p, p.default_mode(3));
        let mut env = TrashGrid::new(p.env.clone()).unwrap();
        let (mut checked, mut worst) = (0usize, 0.0f32);
        for episode in 0..4u64 {
            env.reset_in_place(derive(11, &[episode]));
            let kinds = SlotKinds::from_env(&env);
            let mut trace = Vec::new();
            let mut replay = TrashGrid::new(p.env.clone()).unwrap();
            replay.reset_in_place(derive(11, &[episode]));
            team.run_episode(&mut env, episode, Some(&mut trace))
                .unwrap();
            let n = replay.n_agents();
            let (mut rewards, mut infos) = (vec![0.0; n], vec![Default::default(); n]);
            for step in &trace {
                let obs = replay.observations();
                for (i, o) in obs.iter().enumerate() {
                    for g in 0..N_SUBGOALS {
                        let host = p.low.logits(i, o, &kinds, g).unwrap();
                        let reference = p.low.logits_candle(i, o, &kinds, g).unwrap();
                        assert_eq!(host.len(), reference.len());
                        for (a, b) in host.iter().zip(&reference) {
                            assert!(close(*a, *b), "low logits {host:?} vs {reference:?}");
                            worst = worst.max((a - b).abs().min(1.0));
                        }
                        assert_eq!(argmax_row(&host), argmax_row(&reference));
                        let (mut r1, mut r2) =
                            (agent_rngs(5, episode, i).1, agent_rngs(5, episode, i).1);
                        let mut s = vec![0.0; host.len()];
                        let mut t = s.clone();
                        let sampled = p.low.sample(i, o, &kinds, g, &mut r1).unwrap();
                        let tempered = |l: &[f32], s: &mut [f32], r: &mut ChaCha8Rng| {
                            sample_tempered(l, p.low.temperature, s, r).0
                        };
                        assert_eq!(usize::from(sampled), tempered(&reference, &mut t, &mut r2));
                        let mut r3 = agent_rngs(5, episode, i).1;
                        assert_eq!(
                            sampled,
                            p.low.sample_candle(i, o, &kinds, g, &mut r3).unwrap()
                        );
                        assert_eq!(
                            p.low.act(i, o, &kinds, g).unwrap(),
                            p.low.act_candle(i, o, &kinds, g).unwrap()
                        );
                        assert_eq!(
                            usize::from(sampled),
                            tempered(&host, &mut s, &mut agent_rngs(5, episode, i).1)
                        );
                    }
                    let q = p.high.goal_values(i, o, &kinds).unwrap();
                    let qc = p.high.goal_values_candle(i, o, &kinds).unwrap();
                    assert!(
                        q.iter().zip(&qc).all(|(a, b)| close(*a, *b)),
                        "{q:?} vs {qc:?}"
                    );
                    assert_eq!(argmax_row(&q), argmax_row(&qc));
                    let tr = p.trigger.as_ref().unwrap();
                    let phi = p.trigger_features(o, &kinds).unwrap().unwrap();
                    let phic = tr.features(&p.low, o, &kinds).unwrap();
                    assert_eq!(phi.len(), phic.len());
                    assert!(
                        phi.iter().zip(&phic).all(|(a, b)| close(*a, *b)),
                        "{phi:?} vs {phic:?}"
                    );
                    checked += 1;
                }
                let qs: Vec<f32> = (0..n)
                    .map(|i| p.high.goal_values(i, &obs[i], &kinds).unwrap()[step.goals[i]])
                    .collect();
                let state = replay.state();
                let host = p.q_tot(&state, &qs).unwrap().unwrap();
                let reference = p.mixer.as_ref().unwrap().q_tot(&state, &qs).unwrap();
                assert!(close(host, reference), "q_tot {host} vs {reference}");
                assert_eq!(
                    step.q_tot,
                    Some(host),
                    "the team's trace uses the host mixer"
                );
                replay
                    .step_in_place(&step.actions, &mut rewards, &mut infos)
                    .unwrap();
            }
        }
        assert!(checked > 100, "only {checked} observations compared");
        eprintln!("compared {checked} observations; largest logit difference {worst:e}");
    }

    #[test]
    fn bad_inputs_are_errors_on_the_host_path() {
        let p = committed();
        let kinds = p.seeded_kinds();
        let short = vec![0.0; 3];
        assert!(p.low.logits(0, &short, &kinds, 0).is_err());
        assert!(p.low.act(7, &vec![0.0; 58], &kinds, 0).is_err());
        assert!(p.low.act(0, &vec![0.0; 58], &kinds, 9).is_err());
        assert!(p.high.goal_values(0, &short, &kinds).is_err());
        assert!(p.trigger_features(&short, &kinds).unwrap().is_err());
        assert!(p.q_tot(&[0.0; 3], &[0.0; 3]).unwrap().is_err());
    }
}
