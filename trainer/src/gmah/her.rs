//! GMAH's reward bookkeeping, as pure functions so it can be checked on hand-built
//! trajectories: the intrinsic reward (SPEC §3.1; both environments' low levels), HER
//! relabelling of a failed sub-episode with the subgoals it actually achieved (paper "Flexible
//! Update Intervals"), and SMDP aggregation of a high-level segment (SPEC §3.2).

/// The low level's intrinsic reward `1 - beta * t / T_M` for achieving the subgoal at env step
/// `t` (1-based, the step index of the environment) of an episode of horizon `t_max`.
pub fn intrinsic_reward(beta: f32, t: u32, t_max: u32) -> f32 {
    1.0 - beta * t as f32 / t_max.max(1) as f32
}

/// One relabelled copy of a failed sub-episode: steps `0..=end` (segment-local) relabelled with
/// `goal`, which was first achieved at step `end` (reward there, terminal there).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Relabel {
    pub goal: usize,
    pub end: usize,
}

/// HER for a sub-episode that did not achieve `goal`: `achieved[k]` is the subgoal bitmask of
/// its k-th step. Returns one copy per other subgoal achieved in it, cut at that subgoal's first
/// achievement, in subgoal order. A sub-episode that achieved `goal` yields nothing.
pub fn relabel_failed(achieved: &[u8], goal: usize, n_goals: usize) -> Vec<Relabel> {
    if achieved.iter().any(|&b| b & (1 << goal) != 0) {
        return Vec::new();
    }
    (0..n_goals)
        .filter(|&g| g != goal)
        .filter_map(|g| {
            achieved
                .iter()
                .position(|&b| b & (1 << g) != 0)
                .map(|end| Relabel { goal: g, end })
        })
        .collect()
}

/// An SMDP transition's reward and discount: the plain sum of the segment's per-step rewards
/// and `gamma^c` for its `c` steps (SPEC §3.2: `<o_t, g_t, sum of rewards, o_{t+c}>`).
pub fn smdp(rewards: &[f32], gamma: f32) -> (f32, f32) {
    (rewards.iter().sum(), gamma.powi(rewards.len() as i32))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intrinsic_reward_decays_with_time() {
        assert_eq!(intrinsic_reward(0.5, 0, 128), 1.0);
        assert_eq!(intrinsic_reward(0.5, 64, 128), 0.75);
        assert_eq!(intrinsic_reward(0.5, 128, 128), 0.5);
    }

    #[test]
    fn relabels_each_other_subgoal_at_its_first_achievement() {
        // Goal 3 (PutTrash) failed; FindTrash at steps 1 and 4, PickupSTrash at step 2.
        let a = [0, 0b0001, 0b0011, 0, 0b0001];
        assert_eq!(
            relabel_failed(&a, 3, 4),
            vec![Relabel { goal: 0, end: 1 }, Relabel { goal: 1, end: 2 }]
        );
        // Success: no copies.
        assert!(relabel_failed(&a, 1, 4).is_empty());
        assert!(relabel_failed(&[0, 0], 0, 4).is_empty());
    }

    #[test]
    fn smdp_sums_and_discounts_by_length() {
        let (r, d) = smdp(&[-0.01, -0.01, 0.9], 0.99);
        assert!((r - 0.88).abs() < 1e-6);
        assert!((d - 0.970_299).abs() < 1e-6);
        assert_eq!(smdp(&[], 0.9), (0.0, 1.0));
    }
}
