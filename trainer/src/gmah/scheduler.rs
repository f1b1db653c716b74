//! When does an agent get a new subgoal? The decision GMAH makes after every step (paper
//! "Flexible Update Intervals" and Algorithm 1), kept free of networks and environments so the
//! DoorKey trainer, the Trash-Grid trainer and the ROS coordinator node all use the same rule.
//!
//! Priority when several hold at once: `Achieved` (the current subgoal's bit is set), then
//! `Interval` (the subgoal has been active for `max_interval` steps), then `Adaptive` (the
//! caller's adaptive trigger fired, and adaptation is on). `Initial` is the first assignment of
//! an episode. The reasons match `gmah_msgs`' `SubgoalCommand.reason` (initial / achieved /
//! interval / adaptive).

use serde::{Deserialize, Serialize};

/// Why a subgoal was (re)assigned.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SwitchReason {
    Initial,
    Achieved,
    Interval,
    Adaptive,
}

impl SwitchReason {
    /// The lower-case name used in messages and logs.
    pub fn as_str(&self) -> &'static str {
        match self {
            SwitchReason::Initial => "initial",
            SwitchReason::Achieved => "achieved",
            SwitchReason::Interval => "interval",
            SwitchReason::Adaptive => "adaptive",
        }
    }
}

/// Scheduling parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SchedulerConfig {
    /// Maximum steps a subgoal stays active (the paper's C; SPEC §3.2 default 16).
    pub max_interval: u32,
    /// Whether the adaptive trigger may switch subgoals (GMAH-adapt vs GMAH-no).
    pub adaptive: bool,
}

impl Default for SchedulerConfig {
    fn default() -> Self {
        SchedulerConfig {
            max_interval: 16,
            adaptive: true,
        }
    }
}

/// One agent's subgoal bookkeeping.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct SubgoalScheduler {
    /// The active subgoal (`None`: needs an initial assignment).
    pub goal: Option<usize>,
    /// Steps taken under the active subgoal.
    pub steps_active: u32,
}

impl SubgoalScheduler {
    pub fn new() -> Self {
        Self::default()
    }

    /// Forget the subgoal (a new episode starts); the next [`Self::pending`] is `Initial`.
    pub fn reset(&mut self) {
        self.goal = None;
        self.steps_active = 0;
    }

    /// `Some(Initial)` if no subgoal is active.
    pub fn pending(&self) -> Option<SwitchReason> {
        self.goal.is_none().then_some(SwitchReason::Initial)
    }

    /// Make `goal` the active subgoal.
    pub fn assign(&mut self, goal: usize) {
        self.goal = Some(goal);
        self.steps_active = 0;
    }

    /// Records one step taken under the active subgoal (`achieved`: the step's subgoal bitmask,
    /// `adaptive_fired`: the adaptive trigger's verdict for this step) and says whether the
    /// subgoal must be replaced, and why. The caller then samples a subgoal and calls
    /// [`Self::assign`].
    pub fn after_step(
        &mut self,
        cfg: &SchedulerConfig,
        achieved: u8,
        adaptive_fired: bool,
    ) -> Option<SwitchReason> {
        let goal = self.goal?;
        self.steps_active += 1;
        let hit = goal < 8 && achieved & (1 << goal) != 0;
        switch_reason(cfg, hit, self.steps_active, adaptive_fired)
    }
}

/// The switching rule itself, on a snapshot of an active subgoal: whether the last step
/// achieved it, how many steps it has been active (that step included), and the adaptive
/// trigger's verdict. [`SubgoalScheduler::after_step`] and the ROS coordinator (which sees a
/// robot's `SubgoalStatus`, not a scheduler) both decide with it.
pub fn switch_reason(
    cfg: &SchedulerConfig,
    achieved: bool,
    steps_active: u32,
    adaptive_fired: bool,
) -> Option<SwitchReason> {
    if achieved {
        Some(SwitchReason::Achieved)
    } else if steps_active >= cfg.max_interval {
        Some(SwitchReason::Interval)
    } else if cfg.adaptive && adaptive_fired {
        Some(SwitchReason::Adaptive)
    } else {
        None
    }
}

/// The adaptive trigger's two thresholds (paper Algorithm 1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdaptiveThresholds {
    /// Stage 1 fires when `cos(phi(s_t), phi(s_{t+1})) < eps1`.
    pub eps1: f32,
    /// Stage 2 fires when `KL(pi_h(o_t) || pi_h(o_{t+1})) > eps2`.
    pub eps2: f32,
}

impl Default for AdaptiveThresholds {
    /// eps1 = 0.5, eps2 = 0.3: the best of a small sweep on DoorKey T = 256 (see the
    /// `gmah::trigger` docs for the table; the differences were within noise).
    fn default() -> Self {
        AdaptiveThresholds {
            eps1: 0.5,
            eps2: 0.3,
        }
    }
}

/// Cosine similarity of two feature vectors (1 if either is zero: no evidence of change).
pub fn cosine(a: &[f32], b: &[f32]) -> f32 {
    let dot: f32 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    let na: f32 = a.iter().map(|x| x * x).sum::<f32>().sqrt();
    let nb: f32 = b.iter().map(|x| x * x).sum::<f32>().sqrt();
    if na < 1e-12 || nb < 1e-12 {
        1.0
    } else {
        dot / (na * nb)
    }
}

/// The two-stage test of Algorithm 1. `kl` is only evaluated when stage 1 fires (it needs two
/// high-level forward passes). Returns whether the subgoal should be resampled.
pub fn adaptive_fires(
    th: &AdaptiveThresholds,
    phi_t: &[f32],
    phi_next: &[f32],
    kl: impl FnOnce() -> f32,
) -> bool {
    cosine(phi_t, phi_next) < th.eps1 && kl() > th.eps2
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reasons_and_priority() {
        let cfg = SchedulerConfig {
            max_interval: 3,
            adaptive: true,
        };
        let mut s = SubgoalScheduler::new();
        assert_eq!(s.pending(), Some(SwitchReason::Initial));
        assert_eq!(s.after_step(&cfg, 0xff, true), None); // nothing active yet
        s.assign(1);
        assert_eq!(s.pending(), None);
        assert_eq!(s.after_step(&cfg, 0b001, false), None); // another subgoal's bit
        assert_eq!(
            s.after_step(&cfg, 0b010, true),
            Some(SwitchReason::Achieved)
        );
        s.assign(0);
        assert_eq!(s.after_step(&cfg, 0, true), Some(SwitchReason::Adaptive));
        s.assign(0);
        s.after_step(&cfg, 0, false);
        s.after_step(&cfg, 0, false);
        assert_eq!(s.after_step(&cfg, 0, true), Some(SwitchReason::Interval));
        let no = SchedulerConfig {
            adaptive: false,
            ..cfg
        };
        s.assign(2);
        assert_eq!(s.after_step(&no, 0, true), None);
        s.reset();
        assert_eq!(s.pending(), Some(SwitchReason::Initial));
    }

    #[test]
    fn two_stage_trigger() {
        let th = AdaptiveThresholds {
            eps1: 0.5,
            eps2: 0.1,
        };
        // Same direction: stage 2 is never evaluated.
        assert!(!adaptive_fires(&th, &[1.0, 0.0], &[2.0, 0.0], || panic!(
            "no KL needed"
        )));
        // Orthogonal (cos 0 < 0.5), KL above and below eps2.
        assert!(adaptive_fires(&th, &[1.0, 0.0], &[0.0, 1.0], || 0.2));
        assert!(!adaptive_fires(&th, &[1.0, 0.0], &[0.0, 1.0], || 0.05));
        assert!((cosine(&[1.0, 1.0], &[1.0, 0.0]) - std::f32::consts::FRAC_1_SQRT_2).abs() < 1e-6);
    }
}
