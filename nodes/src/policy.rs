//! The policies the nodes run, behind small traits so nodes stay thin adapters:
//! - [`RobotPolicy`], the low level `pi_l(a | o, g)` a robot node runs;
//! - [`SubgoalPolicy`], the coordinator's per-robot high level: goal values `Q_i(o_i, g)`, the
//!   chosen subgoal, and the adaptive trigger;
//! - [`GoalMixer`], `Q_tot(s, Q_1..Q_N)`, monotonic in every `Q_i`.
//!
//! `random` is a real, seeded baseline (uniform actions; uniform subgoal values, so a uniform
//! choice; the sum mixer, VDN's). Every random stream is derived from (seed, episode, agent),
//! so each episode is reproducible on its own and the graph's result does not depend on the
//! order in which messages of different robots arrive.
//!
//! [`decide`] is the subgoal schedule (achieved / interval C / adaptive trigger, SPEC 3.2) as the
//! coordinator applies it to a robot's status.

use gmah_msgs::{SubgoalReason, SubgoalStatus};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The low level a robot node runs.
pub trait RobotPolicy: Send {
    /// Called at the first observation of each episode.
    fn begin_episode(&mut self, episode: u32);
    /// The action for observation `obs` under subgoal `subgoal`.
    fn act(&mut self, obs: &[f32], subgoal: u8) -> u8;
}

/// The coordinator's high level for every robot (policy `i` only ever sees robot `i`'s
/// observation).
pub trait SubgoalPolicy: Send {
    /// Called at robot `agent`'s first observation of each episode (robots may be in
    /// different episodes for a moment at an episode boundary).
    fn begin_episode(&mut self, agent: usize, episode: u32);
    /// Writes robot `agent`'s goal values `Q_i(o_i, g)` for every subgoal into `values` and
    /// returns the subgoal the policy would choose now.
    fn evaluate(&mut self, agent: usize, obs: &[f32], values: &mut [f32]) -> u8;
    /// The adaptive trigger (paper Algorithm 1) between two consecutive observations of
    /// robot `agent`; `false` for policies without one.
    fn adaptive_trigger(&mut self, agent: usize, prev_obs: &[f32], obs: &[f32]) -> bool {
        let _ = (agent, prev_obs, obs);
        false
    }
}

/// The goal mixer: `Q_tot` from the global state and the per-robot values of their subgoals.
pub trait GoalMixer: Send {
    fn q_tot(&mut self, state: &[f32], agent_q: &[f32]) -> f32;
}

/// SplitMix64 finaliser, to spread structured seeds.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The random stream of (seed, role, episode, agent).
pub fn episode_rng(seed: u64, role: u64, episode: u32, agent: usize) -> ChaCha8Rng {
    let s = [role, u64::from(episode), agent as u64]
        .iter()
        .fold(mix(seed), |acc, &p| mix(acc ^ mix(p)));
    ChaCha8Rng::seed_from_u64(s)
}

const ROLE_ROBOT: u64 = 1;
const ROLE_HIGH: u64 = 2;

/// Uniformly random actions.
pub struct RandomRobot {
    seed: u64,
    agent: usize,
    n_actions: u8,
    rng: ChaCha8Rng,
}

impl RandomRobot {
    pub fn new(seed: u64, agent: usize, n_actions: u8) -> Self {
        RandomRobot {
            seed,
            agent,
            n_actions,
            rng: episode_rng(seed, ROLE_ROBOT, 0, agent),
        }
    }
}

impl RobotPolicy for RandomRobot {
    fn begin_episode(&mut self, episode: u32) {
        self.rng = episode_rng(self.seed, ROLE_ROBOT, episode, self.agent);
    }
    fn act(&mut self, _obs: &[f32], _subgoal: u8) -> u8 {
        self.rng.gen_range(0..self.n_actions)
    }
}

/// Uniformly random goal values in [0, 1) per robot and step; the choice is their argmax.
pub struct RandomSubgoals {
    seed: u64,
    rngs: Vec<ChaCha8Rng>,
}

impl RandomSubgoals {
    pub fn new(seed: u64, n_agents: usize) -> Self {
        RandomSubgoals {
            seed,
            rngs: (0..n_agents)
                .map(|agent| episode_rng(seed, ROLE_HIGH, 0, agent))
                .collect(),
        }
    }
}

impl SubgoalPolicy for RandomSubgoals {
    fn begin_episode(&mut self, agent: usize, episode: u32) {
        self.rngs[agent] = episode_rng(self.seed, ROLE_HIGH, episode, agent);
    }
    fn evaluate(&mut self, agent: usize, _obs: &[f32], values: &mut [f32]) -> u8 {
        let rng = &mut self.rngs[agent];
        for v in values.iter_mut() {
            *v = rng.gen::<f32>();
        }
        argmax(values)
    }
}

/// VDN's mixer: `Q_tot = sum_i Q_i` (monotonic, state-independent).
pub struct SumMixer;

impl GoalMixer for SumMixer {
    fn q_tot(&mut self, _state: &[f32], agent_q: &[f32]) -> f32 {
        agent_q.iter().sum()
    }
}

/// Index of the largest value (the first on ties), as a subgoal id.
pub fn argmax(values: &[f32]) -> u8 {
    let mut best = 0;
    for (i, v) in values.iter().enumerate() {
        if *v > values[best] {
            best = i;
        }
    }
    best as u8
}

/// The subgoal schedule (SPEC 3.2): what the coordinator commands for a robot's status.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Schedule {
    /// C: a subgoal is replaced after this many steps (16 in the paper).
    pub interval: u32,
    /// Whether the adaptive trigger may replace a subgoal ("GMAH-adapt"; off = "GMAH-no").
    pub adaptive: bool,
}

impl Default for Schedule {
    fn default() -> Self {
        Schedule {
            interval: 16,
            adaptive: false,
        }
    }
}

/// The commanded subgoal and why, from the robot's status, the policy's current choice, and
/// whether the adaptive trigger fired between this and the previous observation.
pub fn decide(
    schedule: &Schedule,
    status: &SubgoalStatus,
    choice: u8,
    triggered: bool,
) -> (u8, SubgoalReason) {
    if status.subgoal == SubgoalStatus::NO_SUBGOAL {
        (choice, SubgoalReason::Initial)
    } else if status.achieved {
        (choice, SubgoalReason::Achieved)
    } else if status.steps_active >= schedule.interval {
        (choice, SubgoalReason::Interval)
    } else if schedule.adaptive && triggered {
        (choice, SubgoalReason::Adaptive)
    } else {
        (status.subgoal, SubgoalReason::Continue)
    }
}

/// Which policy a node runs (the `policy` parameter).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PolicyKind {
    Random,
}

impl std::str::FromStr for PolicyKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "random" => Ok(PolicyKind::Random),
            other => Err(format!("unknown policy `{other}` (known: random)")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn random_robot_is_reproducible_per_episode() {
        let mut a = RandomRobot::new(3, 1, 6);
        let mut b = RandomRobot::new(3, 1, 6);
        a.begin_episode(5);
        let first: Vec<u8> = (0..50).map(|_| a.act(&[], 0)).collect();
        b.begin_episode(4);
        let _: Vec<u8> = (0..7).map(|_| b.act(&[], 0)).collect();
        b.begin_episode(5);
        let again: Vec<u8> = (0..50).map(|_| b.act(&[], 0)).collect();
        assert_eq!(first, again);
        assert!(first.iter().all(|&x| x < 6));
        // Every action shows up in 50 uniform draws (probability of missing one ~ 6 * (5/6)^50).
        for action in 0..6 {
            assert!(first.contains(&action), "action {action} never drawn");
        }
        let mut other_agent = RandomRobot::new(3, 2, 6);
        other_agent.begin_episode(5);
        let theirs: Vec<u8> = (0..50).map(|_| other_agent.act(&[], 0)).collect();
        assert_ne!(first, theirs, "agents draw from separate streams");
    }

    #[test]
    fn random_subgoals_choose_the_argmax() {
        let mut high = RandomSubgoals::new(0, 3);
        high.begin_episode(2, 0);
        let mut values = [0.0; 4];
        for _ in 0..20 {
            let g = high.evaluate(2, &[], &mut values);
            assert!(values.iter().all(|v| (0.0..1.0).contains(v)));
            assert!(values.iter().all(|v| *v <= values[usize::from(g)]));
        }
    }

    #[test]
    fn schedule_reasons_in_priority_order() {
        let schedule = Schedule {
            interval: 4,
            adaptive: true,
        };
        let status = |subgoal, achieved, steps_active| SubgoalStatus {
            subgoal,
            achieved,
            steps_active,
            ..Default::default()
        };
        assert_eq!(
            decide(
                &schedule,
                &status(SubgoalStatus::NO_SUBGOAL, false, 0),
                2,
                false
            ),
            (2, SubgoalReason::Initial)
        );
        assert_eq!(
            decide(&schedule, &status(1, true, 9), 3, true),
            (3, SubgoalReason::Achieved)
        );
        assert_eq!(
            decide(&schedule, &status(1, false, 4), 0, true),
            (0, SubgoalReason::Interval)
        );
        assert_eq!(
            decide(&schedule, &status(1, false, 3), 0, true),
            (0, SubgoalReason::Adaptive)
        );
        assert_eq!(
            decide(&schedule, &status(1, false, 3), 0, false),
            (1, SubgoalReason::Continue)
        );
        let no_adapt = Schedule {
            adaptive: false,
            ..schedule
        };
        assert_eq!(
            decide(&no_adapt, &status(1, false, 3), 0, true),
            (1, SubgoalReason::Continue)
        );
    }

    #[test]
    fn sum_mixer_is_monotonic() {
        let mut mixer = SumMixer;
        let base = mixer.q_tot(&[], &[0.1, 0.2, 0.3]);
        let more = mixer.q_tot(&[], &[0.1, 0.5, 0.3]);
        assert!(more > base);
        assert_eq!(argmax(&[0.2, 0.9, 0.9, 0.1]), 1);
    }
}
