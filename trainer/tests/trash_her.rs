//! Trash-Grid HER relabelling on a hand-played trajectory, and SMDP aggregation of hand-built
//! team steps (reward sums, gamma^c, bootstrap values, termination, GAE over them).

use gmah_env::trash_grid::{TrashGrid, TrashGridConfig, TrashInfo, TrashLayout};
use gmah_env::{ParallelEnv, Status, StepInfo};
use gmah_trainer::gmah::her::{intrinsic_reward, relabel_failed, smdp, Relabel};
use gmah_trainer::gmah::trash::high::{smdp_rollout, smdp_transitions, HighReward};
use gmah_trainer::gmah::trash::team::StepRecord;

const LAYOUT: &str = r#"{"agents":[[0,0,0],[0,2,1],[0,4,1]],
 "trash":[[1,0,"small"],[5,5,"small"],[5,6,"small"],[5,7,"small"],[5,8,"small"],
          [6,0,"big"],[6,1,"big"],[6,2,"big"],[6,3,"big"],[6,4,"big"]]}"#;

#[test]
fn failed_put_trash_is_relabelled_with_find_and_pickup() {
    let cfg = TrashGridConfig::default();
    let mut env = TrashGrid::new(cfg.clone()).unwrap();
    env.reset_with_layout(&TrashLayout::from_json(LAYOUT, &cfg).unwrap())
        .unwrap();
    // Agent 0 (at (0,0) facing east) under PutTrash: Right (now faces the small trash at (1,0):
    // FindTrash), Pickup (PickupSTrash), Left (faces east again, nothing). The others turn.
    let mut bits = Vec::new();
    let mut rewards = [0.0; 3];
    let mut infos = [TrashInfo::default(); 3];
    for a in [2u8, 3, 1] {
        env.step_in_place(&[a, 1, 1], &mut rewards, &mut infos)
            .unwrap();
        bits.push(infos[0].achieved());
    }
    assert_eq!(bits, vec![0b0001, 0b0010, 0]);
    let copies = relabel_failed(&bits, 3, 4);
    assert_eq!(
        copies,
        vec![Relabel { goal: 0, end: 0 }, Relabel { goal: 1, end: 1 }]
    );
    // Their rewards: achieved at env steps 1 and 2 of T = 128.
    assert_eq!(intrinsic_reward(0.5, 1, 128), 1.0 - 0.5 / 128.0);
    assert_eq!(intrinsic_reward(0.5, 2, 128), 1.0 - 1.0 / 128.0);
    // Under PickupSTrash the same segment succeeded: no copies.
    assert!(relabel_failed(&bits, 1, 4).is_empty());
}

#[allow(clippy::too_many_arguments)]
fn rec(
    decided: [Option<(f32, f32)>; 2],
    goals: [usize; 2],
    rewards: [f32; 2],
    closed: [bool; 2],
    next_values: [f32; 2],
    terminated: bool,
) -> StepRecord {
    StepRecord {
        env: 0,
        rows: vec![1.0, 2.0],
        next_rows: vec![0.0, 0.0],
        state: vec![],
        next_state: vec![],
        goals: goals.to_vec(),
        decided: decided.to_vec(),
        next_values: next_values.to_vec(),
        rewards: rewards.to_vec(),
        achieved: vec![0, 0],
        feasible: vec![0b1111, 0b1111],
        next_feasible: Vec::new(),
        closed: closed.to_vec(),
        status: Status {
            terminated,
            truncated: false,
        },
    }
}

#[test]
fn smdp_transitions_sum_rewards_and_discount_by_duration() {
    // Agent 0: goal 0 decided at t1, closed after t2; goal 3 decided at t3, closed at the end.
    // Agent 1: goal 1 for t1; goal 2 for t2..t3.
    let recs = vec![
        rec(
            [Some((-0.1, 0.5)), Some((-0.2, 0.3))],
            [0, 1],
            [-0.01, -0.11],
            [false, true],
            [0.4, 0.2],
            false,
        ),
        rec(
            [None, Some((-0.3, 0.25))],
            [0, 2],
            [0.9, -0.01],
            [true, false],
            [0.6, 0.1],
            false,
        ),
        rec(
            [Some((-0.5, 0.7)), None],
            [3, 2],
            [-0.01, -0.01],
            [true, true],
            [0.0, 0.0],
            true,
        ),
    ];
    let t = smdp_transitions(&recs, 1, 2, 1, HighReward::Individual, 0.9);
    // Transitions in closing order: a1's first at t1 (0), a0's first at t2 (1), then a0's and
    // a1's second at t3 (2, 3).
    assert_eq!(t.streams, vec![vec![1, 2], vec![0, 3]]);
    let s0 = &t.streams[0];
    let s1 = &t.streams[1];
    let (r, d) = smdp(&[-0.01, 0.9], 0.9);
    assert!((t.rewards[s0[0]] - r).abs() < 1e-6 && (r - 0.89).abs() < 1e-6);
    assert!((t.discounts[s0[0]] - d).abs() < 1e-6 && (d - 0.81).abs() < 1e-6);
    assert_eq!(t.goals[s0[0]], 0);
    assert_eq!(t.next_values[s0[0]], 0.6);
    assert!(!t.terminal[s0[0]]);
    assert_eq!(t.goals[s0[1]], 3);
    assert!((t.rewards[s0[1]] + 0.01).abs() < 1e-6);
    assert!(t.terminal[s0[1]]);
    assert!((t.rewards[s1[0]] + 0.11).abs() < 1e-6 && (t.discounts[s1[0]] - 0.9).abs() < 1e-6);
    assert!((t.rewards[s1[1]] + 0.02).abs() < 1e-6 && (t.discounts[s1[1]] - 0.81).abs() < 1e-6);
    assert_eq!(t.log_probs[s1[1]], -0.3);
    assert_eq!(t.values[s1[1]], 0.25);
    // Team reward: agent 0's first segment sums both agents over t1..t2.
    let tt = smdp_transitions(&recs, 1, 2, 1, HighReward::Team, 0.9);
    let r_team = (-0.01 - 0.11) + (0.9 - 0.01);
    assert!((tt.rewards[tt.streams[0][0]] - r_team).abs() < 1e-6);
    // GAE (lambda 0.95): A(T2) = -0.01 - 0.7 = -0.71;
    // A(T1) = 0.89 + 0.81 * 0.6 - 0.5 + 0.81 * 0.95 * (-0.71) = 0.329655.
    let ro = smdp_rollout(&t, 1, 0.95);
    assert!(
        (ro.advantages[s0[1]] + 0.71).abs() < 1e-5,
        "{:?}",
        ro.advantages
    );
    assert!(
        (ro.advantages[s0[0]] - 0.329_655).abs() < 1e-5,
        "{:?}",
        ro.advantages
    );
    assert!((ro.returns[s0[0]] - (0.329_655 + 0.5)).abs() < 1e-5);
}

#[test]
fn smdp_transitions_carry_the_feasibility_mask_of_each_decision() {
    // Agent 0 decided with PutTrash ruled out, agent 1 with everything feasible.
    let mut r = rec(
        [Some((-0.5, 0.1)), Some((-0.7, 0.2))],
        [1, 2],
        [0.0, 0.0],
        [true, true],
        [0.0, 0.0],
        false,
    );
    r.feasible = vec![0b0111, 0b1111];
    let t = smdp_transitions(&[r.clone()], 1, 2, 1, HighReward::Individual, 0.9);
    let m = gmah_trainer::envs::trash::MASKED_LOGIT;
    assert_eq!(t.bias, vec![0.0, 0.0, 0.0, m, 0.0, 0.0, 0.0, 0.0]);
    assert_eq!(smdp_rollout(&t, 1, 0.95).logit_bias, t.bias);
    // A team that does not mask leaves the bias empty (PPO then adds nothing).
    r.feasible = vec![0b1111, 0b1111];
    let t = smdp_transitions(&[r], 1, 2, 1, HighReward::Individual, 0.9);
    assert!(t.bias.is_empty());
}
