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

use gmah_env::splitmix64 as mix;

/// The low level a robot node runs.
pub trait RobotPolicy: Send {
    /// Called at the first observation of each episode the robot receives. `first_obs` is that
    /// observation when it is the episode's step-0 (reset) observation, `None` when the robot's
    /// first message of the episode is a later step (it joined late or missed step 0); a
    /// policy that reads the episode's layout from step 0 (GMAH's slot kinds) must then fall
    /// back to an assumption.
    fn begin_episode(&mut self, episode: u32, first_obs: Option<&[f32]>);
    /// The action for observation `obs` under subgoal `subgoal`.
    fn act(&mut self, obs: &[f32], subgoal: u8) -> u8;
}

/// The coordinator's high level for every robot (policy `i` only ever sees robot `i`'s
/// observation). Matches `gmah_trainer`'s determinism contract: goal values are a pure function
/// of the observation; random draws happen only in [`SubgoalPolicy::choose`], which the
/// coordinator calls only when a decision is due.
pub trait SubgoalPolicy: Send {
    /// Called at robot `agent`'s first observation of each episode (robots may be in
    /// different episodes for a moment at an episode boundary); `first_obs` as for
    /// [`RobotPolicy::begin_episode`].
    fn begin_episode(&mut self, agent: usize, episode: u32, first_obs: Option<&[f32]>);
    /// Writes robot `agent`'s goal values `Q_i(o_i, g)` for every subgoal into `values`.
    fn values(&mut self, agent: usize, obs: &[f32], values: &mut [f32]);
    /// The new subgoal for robot `agent` (called only when its schedule says one is due).
    fn choose(&mut self, agent: usize, obs: &[f32], values: &[f32]) -> u8;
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
    fn begin_episode(&mut self, episode: u32, _first_obs: Option<&[f32]>) {
        self.rng = episode_rng(self.seed, ROLE_ROBOT, episode, self.agent);
    }
    fn act(&mut self, _obs: &[f32], _subgoal: u8) -> u8 {
        self.rng.gen_range(0..self.n_actions)
    }
}

/// Uniformly random subgoals, one draw per decision from the robot's own stream. It has no
/// value estimates: its goal values are all 0 (so its `Q_tot` is 0).
pub struct RandomSubgoals {
    seed: u64,
    n_subgoals: u8,
    rngs: Vec<ChaCha8Rng>,
}

impl RandomSubgoals {
    pub fn new(seed: u64, n_agents: usize, n_subgoals: u8) -> Self {
        RandomSubgoals {
            seed,
            n_subgoals,
            rngs: (0..n_agents)
                .map(|agent| episode_rng(seed, ROLE_HIGH, 0, agent))
                .collect(),
        }
    }
}

impl SubgoalPolicy for RandomSubgoals {
    fn begin_episode(&mut self, agent: usize, episode: u32, _first_obs: Option<&[f32]>) {
        self.rngs[agent] = episode_rng(self.seed, ROLE_HIGH, episode, agent);
    }
    fn values(&mut self, _agent: usize, _obs: &[f32], values: &mut [f32]) {
        values.iter_mut().for_each(|v| *v = 0.0);
    }
    fn choose(&mut self, agent: usize, _obs: &[f32], _values: &[f32]) -> u8 {
        self.rngs[agent].gen_range(0..self.n_subgoals)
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

/// The subgoal schedule (SPEC 3.2): C (`max_interval`) and whether the adaptive trigger may
/// replace a subgoal. The trainer's type, so the nodes and the trainer share one rule.
pub use gmah_trainer::gmah::scheduler::SchedulerConfig as Schedule;
use gmah_trainer::gmah::scheduler::{switch_reason, SwitchReason};

/// Whether the robot's status calls for a new subgoal, and why (`None`: the current one goes
/// on): `Initial` without a subgoal, otherwise the trainer's [`switch_reason`] on
/// `status.achieved` (its bit in the last step's mask) and `status.steps_active` (steps taken
/// under it).
pub fn decide(
    schedule: &Schedule,
    status: &SubgoalStatus,
    triggered: bool,
) -> Option<SubgoalReason> {
    if status.subgoal == SubgoalStatus::NO_SUBGOAL {
        return Some(SubgoalReason::Initial);
    }
    switch_reason(schedule, status.achieved, status.steps_active, triggered).map(|r| match r {
        SwitchReason::Initial => SubgoalReason::Initial,
        SwitchReason::Achieved => SubgoalReason::Achieved,
        SwitchReason::Interval => SubgoalReason::Interval,
        SwitchReason::Adaptive => SubgoalReason::Adaptive,
    })
}

/// Which policy a node runs (the `policy` parameter).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PolicyKind {
    Random,
    /// A trained GMAH pipeline folder (the `checkpoint` parameter).
    Gmah,
}

impl std::str::FromStr for PolicyKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "random" => Ok(PolicyKind::Random),
            "gmah" => Ok(PolicyKind::Gmah),
            other => Err(format!("unknown policy `{other}` (known: random, gmah)")),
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
        a.begin_episode(5, None);
        let first: Vec<u8> = (0..50).map(|_| a.act(&[], 0)).collect();
        b.begin_episode(4, None);
        let _: Vec<u8> = (0..7).map(|_| b.act(&[], 0)).collect();
        b.begin_episode(5, None);
        let again: Vec<u8> = (0..50).map(|_| b.act(&[], 0)).collect();
        assert_eq!(first, again);
        assert!(first.iter().all(|&x| x < 6));
        // Every action shows up in 50 uniform draws (probability of missing one ~ 6 * (5/6)^50).
        for action in 0..6 {
            assert!(first.contains(&action), "action {action} never drawn");
        }
        let mut other_agent = RandomRobot::new(3, 2, 6);
        other_agent.begin_episode(5, None);
        let theirs: Vec<u8> = (0..50).map(|_| other_agent.act(&[], 0)).collect();
        assert_ne!(first, theirs, "agents draw from separate streams");
    }

    #[test]
    fn random_subgoals_draw_only_when_asked() {
        let mut a = RandomSubgoals::new(0, 3, 4);
        let mut b = RandomSubgoals::new(0, 3, 4);
        a.begin_episode(2, 0, None);
        b.begin_episode(2, 0, None);
        let mut values = [1.0; 4];
        for _ in 0..5 {
            b.values(2, &[], &mut values); // values draw nothing
        }
        assert_eq!(values, [0.0; 4]);
        let xs: Vec<u8> = (0..40).map(|_| a.choose(2, &[], &values)).collect();
        let ys: Vec<u8> = (0..40).map(|_| b.choose(2, &[], &values)).collect();
        assert_eq!(xs, ys);
        for g in 0..4 {
            assert!(xs.contains(&g), "subgoal {g} never drawn");
        }
    }

    #[test]
    fn schedule_reasons_in_priority_order() {
        let schedule = Schedule {
            max_interval: 4,
            adaptive: true,
        };
        let status = |subgoal, achieved, steps_active| SubgoalStatus {
            subgoal,
            achieved,
            steps_active,
            ..Default::default()
        };
        let none_yet = status(SubgoalStatus::NO_SUBGOAL, false, 0);
        assert_eq!(
            decide(&schedule, &none_yet, false),
            Some(SubgoalReason::Initial)
        );
        assert_eq!(
            decide(&schedule, &status(1, true, 9), true),
            Some(SubgoalReason::Achieved)
        );
        assert_eq!(
            decide(&schedule, &status(1, false, 4), true),
            Some(SubgoalReason::Interval)
        );
        assert_eq!(
            decide(&schedule, &status(1, false, 3), true),
            Some(SubgoalReason::Adaptive)
        );
        assert_eq!(decide(&schedule, &status(1, false, 3), false), None);
        let no_adapt = Schedule {
            adaptive: false,
            ..schedule
        };
        assert_eq!(decide(&no_adapt, &status(1, false, 3), true), None);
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
