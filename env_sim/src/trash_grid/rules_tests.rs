//! One unit test per row of SPEC §2.1's table, per precise rule (1-10) and per subgoal, on
//! small hand-made layouts whose expected numbers are worked out by hand in the comments.

use super::*;
use crate::api::{EnvError, ParallelEnv, StepResult};

use TrashKind::{Big, Small};

/// An environment with exactly these agents `[row, col, dir]` and trash (the config's counts
/// follow the layout), otherwise `base`.
fn grid_cfg(base: TrashGridConfig, agents: &[[u8; 3]], trash: &[(u8, u8, TrashKind)]) -> TrashGrid {
    let n_small = trash.iter().filter(|t| t.2 == Small).count() as u8;
    let config = TrashGridConfig {
        agent_starts: agents.to_vec(),
        n_small,
        n_big: trash.len() as u8 - n_small,
        ..base
    };
    let max_steps = config.max_steps;
    let mut env = TrashGrid::new(config).unwrap();
    let layout = TrashLayout {
        agents: agents
            .iter()
            .map(|&[row, col, dir]| AgentPlacement { row, col, dir })
            .collect(),
        trash: trash
            .iter()
            .map(|&(row, col, kind)| TrashPlacement { row, col, kind })
            .collect(),
        max_steps,
    };
    env.reset_with_layout(&layout).unwrap();
    env
}

fn grid(agents: &[[u8; 3]], trash: &[(u8, u8, TrashKind)]) -> TrashGrid {
    grid_cfg(TrashGridConfig::default(), agents, trash)
}

fn step(env: &mut TrashGrid, actions: &[Action]) -> StepResult<TrashInfo> {
    env.step(actions).unwrap()
}

fn pos(env: &TrashGrid, agent: usize) -> (u8, u8, u8, u8) {
    let a = env.agents()[agent];
    (a.row, a.col, a.dir, a.load)
}

const STEP: f32 = -0.01;
const HIT: f32 = -0.01 + -0.1;

/// The delivery reward exactly as the module docs write it.
fn delivery(load: u8, t: u32, max_steps: u32) -> f32 {
    STEP + (f32::from(load) * 1.0) * (1.0 - 0.5 * t as f32 / max_steps as f32)
}

/// A far-away trash so the episode does not end when the trash under test is delivered.
const FAR: (u8, u8, TrashKind) = (0, 9, Small);

// ---- table rows ----

#[test]
fn table_grid_outside_is_wall_and_walking_into_it_costs_only_the_step() {
    let mut env = grid(&[[0, 0, NORTH], [9, 9, EAST]], &[FAR]);
    let r = step(&mut env, &[FORWARD, FORWARD]);
    assert_eq!(
        (pos(&env, 0), pos(&env, 1)),
        ((0, 0, NORTH, 0), (9, 9, EAST, 0))
    );
    assert_eq!(r.rewards, vec![STEP, STEP]);
    assert!(!r.infos[0].collided && !r.infos[1].collided);
    step(&mut env, &[LEFT, RIGHT]); // west, south
    let r = step(&mut env, &[FORWARD, FORWARD]);
    assert_eq!(
        (pos(&env, 0), pos(&env, 1)),
        ((0, 0, WEST, 0), (9, 9, SOUTH, 0))
    );
    assert_eq!(r.rewards, vec![STEP, STEP]);
    assert_eq!(env.cell(-1, 0), Cell::Wall);
    assert_eq!(env.cell(0, 10), Cell::Wall);
}

#[test]
fn table_agents_start_at_the_spec_cells_facing_south() {
    let mut env = TrashGrid::new(TrashGridConfig::default()).unwrap();
    for seed in [0, 1, 99] {
        env.reset_in_place(seed);
        let starts: Vec<_> = (0..3).map(|i| pos(&env, i)).collect();
        assert_eq!(
            starts,
            vec![(0, 0, SOUTH, 0), (0, 2, SOUTH, 0), (0, 4, SOUTH, 0)]
        );
    }
}

#[test]
fn table_trash_is_five_small_five_big_in_the_spawn_block() {
    let mut env = TrashGrid::new(TrashGridConfig::default()).unwrap();
    for seed in 0..50 {
        env.reset_in_place(seed);
        let state = env.state();
        let count = |code: f32| state[..100].iter().filter(|&&c| c == code).count();
        assert_eq!((count(2.0), count(3.0)), (5, 5), "seed {seed}");
        for (i, &code) in state[..100].iter().enumerate() {
            if code == 2.0 || code == 3.0 {
                let (r, c) = (i / 10, i % 10);
                assert!(
                    (3..=7).contains(&r) && c <= 8,
                    "seed {seed}: trash at ({r},{c})"
                );
            }
        }
    }
}

#[test]
fn table_station_is_rows_8_9_cols_6_9() {
    let env = grid(&[[0, 0, SOUTH]], &[FAR]);
    let station: Vec<(u8, u8)> = (0..10u8)
        .flat_map(|r| (0..10u8).map(move |c| (r, c)))
        .filter(|&(r, c)| env.is_station(r, c))
        .collect();
    assert_eq!(
        station,
        vec![
            (8, 6),
            (8, 7),
            (8, 8),
            (8, 9),
            (9, 6),
            (9, 7),
            (9, 8),
            (9, 9)
        ]
    );
    assert_eq!(env.cell(8, 6), Cell::Station);
    // A layout may not put trash there (the seeded ones never do: see layout.rs).
    let mut env = TrashGrid::new(TrashGridConfig::default()).unwrap();
    let mut layout = env.layout();
    layout.trash[0].row = 9;
    layout.trash[0].col = 6;
    assert!(
        matches!(env.reset_with_layout(&layout), Err(EnvError::InvalidLayout(m)) if m.contains("station"))
    );
}

#[test]
fn table_directions_and_turns() {
    let mut env = grid(&[[5, 5, EAST]], &[FAR]);
    // Right: (d+1)%4 from east: south, west, north, east.
    for expected in [SOUTH, WEST, NORTH, EAST] {
        step(&mut env, &[RIGHT]);
        assert_eq!(env.agents()[0].dir, expected);
    }
    // Left: (d+3)%4 from east: north, west, south, east.
    for expected in [NORTH, WEST, SOUTH, EAST] {
        step(&mut env, &[LEFT]);
        assert_eq!(env.agents()[0].dir, expected);
    }
    // Forward follows the heading: east +col, south +row, west -col, north -row.
    let mut moves = vec![];
    for _ in 0..4 {
        step(&mut env, &[FORWARD]);
        moves.push((env.agents()[0].row, env.agents()[0].col));
        step(&mut env, &[RIGHT]);
    }
    assert_eq!(moves, vec![(5, 6), (6, 6), (6, 5), (5, 5)]);
}

#[test]
fn table_forward_into_agents_or_trash_is_a_collision() {
    // Agent 0 faces agent 1; agent 1 faces small trash; agent 2 faces big trash.
    let mut env = grid(
        &[[5, 1, EAST], [5, 2, SOUTH], [2, 2, NORTH]],
        &[(6, 2, Small), (1, 2, Big), FAR],
    );
    let r = step(&mut env, &[FORWARD, FORWARD, FORWARD]);
    assert_eq!(
        (pos(&env, 0), pos(&env, 1), pos(&env, 2)),
        ((5, 1, EAST, 0), (5, 2, SOUTH, 0), (2, 2, NORTH, 0))
    );
    assert_eq!(r.rewards, vec![HIT, HIT, HIT]);
    assert!(r.infos.iter().all(|i| i.collided));
    // Into a free cell (also a station cell) it moves.
    let mut env = grid(&[[7, 6, SOUTH]], &[FAR]);
    let r = step(&mut env, &[FORWARD]);
    assert_eq!(pos(&env, 0), (8, 6, SOUTH, 0));
    assert_eq!(r.rewards, vec![STEP]);
    assert!(!r.infos[0].collided);
}

#[test]
fn table_pickup_takes_small_trash_ahead_up_to_capacity_3() {
    let mut env = grid(
        &[[5, 5, EAST]],
        &[
            (5, 6, Small),
            (5, 7, Small),
            (5, 8, Small),
            (5, 9, Small),
            (3, 3, Big),
        ],
    );
    for k in 1..=3u8 {
        let r = step(&mut env, &[PICKUP]);
        assert_eq!(env.agents()[0].load, k);
        assert!(r.infos[0].picked_small);
        assert_eq!(r.rewards, vec![STEP]);
        assert_eq!(
            env.trash()[usize::from(k) - 1].state,
            TrashState::Carried { agent: 0 }
        );
        step(&mut env, &[FORWARD]); // into the cell just emptied
    }
    // Load 3: the fourth small trash stays.
    assert_eq!(pos(&env, 0), (5, 8, EAST, 3));
    let r = step(&mut env, &[PICKUP]);
    assert_eq!(env.agents()[0].load, 3);
    assert_eq!(env.cell(5, 9), Cell::Small(3));
    assert_eq!(
        r.infos[0],
        TrashInfo {
            facing_trash: true,
            achieved: 1 << FIND_TRASH,
            ..Default::default()
        }
    );
    assert_eq!(r.rewards, vec![STEP]);
}

#[test]
fn table_pickup_of_big_trash_or_nothing_does_nothing() {
    let mut env = grid(&[[5, 5, EAST]], &[(5, 6, Big), FAR]);
    let r = step(&mut env, &[PICKUP]);
    assert_eq!(env.agents()[0].load, 0);
    assert_eq!(env.cell(5, 6), Cell::Big(0));
    assert_eq!(r.rewards, vec![STEP]);
    step(&mut env, &[LEFT]);
    let r = step(&mut env, &[PICKUP]);
    assert_eq!(r.infos[0], TrashInfo::default());
}

#[test]
fn table_split_turns_big_trash_into_a_small_piece_in_the_same_cell_and_slot() {
    let mut env = grid(&[[5, 5, EAST]], &[FAR, (5, 6, Big)]);
    let r = step(&mut env, &[SPLIT]);
    assert!(r.infos[0].split);
    assert_eq!(r.rewards, vec![STEP]);
    assert_eq!(env.cell(5, 6), Cell::Small(1));
    assert_eq!(env.trash()[1].kind, Small);
    assert!(env.trash()[1].was_big);
    // Slot 1 of the observation: (0, 1, type 1 small).
    assert_eq!(&r.obs[0][4 + 3..4 + 6], &[0.0, 1.0, 1.0]);
    // Splitting a small trash (or a split piece) does nothing.
    let r = step(&mut env, &[SPLIT]);
    assert!(!r.infos[0].split);
    assert_eq!(env.cell(5, 6), Cell::Small(1));
}

#[test]
fn table_putdown_delivers_everything_only_inside_the_station() {
    // Agent 0 picks up (5,6), turns round to face south, walks to (7,6) just above the
    // station and tries there, then steps in and delivers.
    let mut env = grid(&[[6, 6, NORTH]], &[(5, 6, Small)]);
    step(&mut env, &[PICKUP]); // t=1
    step(&mut env, &[RIGHT]); // t=2
    step(&mut env, &[RIGHT]); // t=3
    step(&mut env, &[FORWARD]); // t=4: (7,6), facing the station
    let r = step(&mut env, &[PUTDOWN]); // t=5: not in the station
    assert_eq!(
        (env.agents()[0].load, r.infos[0].delivered, r.rewards[0]),
        (1, 0, STEP)
    );
    step(&mut env, &[FORWARD]); // t=6: (8,6), a station cell
    let r = step(&mut env, &[PUTDOWN]); // t=7
    assert_eq!(env.agents()[0].load, 0);
    assert_eq!(r.infos[0].delivered, 1);
    assert_eq!(r.rewards[0], delivery(1, 7, 128));
    assert_eq!(env.trash()[0].state, TrashState::Delivered);
    assert_eq!(env.delivered_count(), 1);
}

#[test]
fn table_agents_act_in_id_order_and_see_earlier_moves() {
    // Agent 0 leaves (5,5) and agent 1 takes it in the same step.
    let mut env = grid(&[[5, 5, EAST], [5, 4, EAST]], &[FAR]);
    let r = step(&mut env, &[FORWARD, FORWARD]);
    assert_eq!(
        (pos(&env, 0), pos(&env, 1)),
        ((5, 6, EAST, 0), (5, 5, EAST, 0))
    );
    assert_eq!(r.rewards, vec![STEP, STEP]);
    // The other way round agent 0 bumps into agent 1, which has not moved yet.
    let mut env = grid(&[[5, 4, EAST], [5, 5, EAST]], &[FAR]);
    let r = step(&mut env, &[FORWARD, FORWARD]);
    assert_eq!(
        (pos(&env, 0), pos(&env, 1)),
        ((5, 4, EAST, 0), (5, 6, EAST, 0))
    );
    assert_eq!(r.rewards, vec![HIT, STEP]);
    // Agent 0 takes the cell agent 1 wanted.
    let mut env = grid(&[[4, 5, SOUTH], [5, 4, EAST]], &[FAR]);
    let r = step(&mut env, &[FORWARD, FORWARD]);
    assert_eq!(
        (pos(&env, 0), pos(&env, 1)),
        ((5, 5, SOUTH, 0), (5, 4, EAST, 0))
    );
    assert_eq!(r.rewards, vec![STEP, HIT]);
    // Agent 0 picks up the trash agent 1 also faces: agent 1 finds nothing.
    let mut env = grid(&[[4, 5, SOUTH], [5, 4, EAST]], &[(5, 5, Small), FAR]);
    let r = step(&mut env, &[PICKUP, PICKUP]);
    assert_eq!((env.agents()[0].load, env.agents()[1].load), (1, 0));
    assert!(r.infos[0].picked_small && !r.infos[1].picked_small);
}

#[test]
fn table_rewards_step_collision_and_discounted_delivery() {
    // Two agents in the station with a load delivered at t = 3, T = 128: each gets
    // -0.01 + load * 1 * (1 - 0.5 * 3 / 128); a third collides at the same step.
    let mut env = grid(
        &[[8, 7, NORTH], [8, 8, NORTH], [9, 9, WEST]],
        &[(7, 7, Small), (6, 7, Small), (7, 8, Small), FAR],
    );
    step(&mut env, &[PICKUP, PICKUP, LEFT]); // t=1: agents 0 and 1 load 1; agent 2 south
    step(&mut env, &[FORWARD, LEFT, RIGHT]); // t=2: agent 0 to (7,7); agents 1 and 2 west
    let r = step(&mut env, &[PICKUP, PUTDOWN, FORWARD]); // t=3: agent 1 delivers; 2 -> (9,8)
    assert_eq!(env.agents()[0].load, 2);
    assert_eq!(r.rewards[0], STEP);
    assert_eq!(r.rewards[1], delivery(1, 3, 128));
    assert_eq!(r.rewards[1], -0.01 + (1.0 - 0.5 * 3.0 / 128.0));
    assert_eq!(r.rewards[2], STEP);
    let r = step(&mut env, &[RIGHT, PUTDOWN, FORWARD]); // t=4: agent 2 (9,8) west -> (9,7)
    assert_eq!(
        (r.rewards[1], r.infos[1].delivered),
        (STEP, 0),
        "nothing left to deliver"
    );
    assert_eq!(pos(&env, 2), (9, 7, WEST, 0));
    // Agent 1 at (8,8) faces west towards (8,7), which agent 0 left at t=2.
    let r = step(&mut env, &[LEFT, FORWARD, FORWARD]); // t=5: agent 1 -> (8,7); agent 2 -> (9,6)
    assert_eq!(
        (pos(&env, 1), pos(&env, 2)),
        ((8, 7, WEST, 0), (9, 6, WEST, 0))
    );
    assert_eq!(r.rewards, vec![STEP, STEP, STEP]);
    // Agent 2 turns north towards (8,6), agent 1 walks west into (8,6), agent 2 then bumps into it.
    step(&mut env, &[LEFT, LEFT, RIGHT]); // t=6: agent 1 south; agent 2 north
    step(&mut env, &[LEFT, RIGHT, LEFT]); // t=7: agent 1 west; agent 2 west
    step(&mut env, &[LEFT, FORWARD, RIGHT]); // t=8: agent 1 -> (8,6); agent 2 north
    let r = step(&mut env, &[LEFT, LEFT, FORWARD]); // t=9: agent 2 into agent 1
    assert_eq!(r.rewards, vec![STEP, STEP, HIT]);
    assert_eq!(global_reward(&r.rewards), STEP + STEP + HIT);
}

#[test]
fn table_termination_when_all_trash_is_delivered() {
    // One agent in the station facing the only two trash (a small and a big one).
    let mut env = grid(&[[8, 6, NORTH]], &[(7, 6, Small), (9, 5, Big)]);
    step(&mut env, &[PICKUP]);
    let r = step(&mut env, &[PUTDOWN]);
    assert!(!r.terminated[0] && !r.truncated[0], "one trash left");
    step(&mut env, &[LEFT]); // west
    step(&mut env, &[FORWARD]); // (8,5), outside the station
    step(&mut env, &[LEFT]); // south: (9,5) big ahead
    step(&mut env, &[SPLIT]);
    step(&mut env, &[PICKUP]);
    step(&mut env, &[LEFT]); // east
    step(&mut env, &[FORWARD]); // (8,6) station
    let r = step(&mut env, &[PUTDOWN]); // t=10
    assert_eq!(r.infos[0].delivered, 1);
    assert!(r.terminated[0] && !r.truncated[0]);
    assert_eq!(env.trash_left(), 0);
    assert_eq!(env.step(&[LEFT]).unwrap_err(), EnvError::EpisodeOver);
}

#[test]
fn table_truncation_at_t() {
    let base = TrashGridConfig {
        max_steps: 3,
        ..Default::default()
    };
    let mut env = grid_cfg(base, &[[5, 5, EAST]], &[FAR]);
    for t in 1..=3u32 {
        let r = step(&mut env, &[LEFT]);
        assert_eq!((r.terminated[0], r.truncated[0]), (false, t == 3), "t={t}");
        assert_eq!(
            r.rewards,
            vec![STEP],
            "the step penalty is paid at the last step too"
        );
    }
    assert_eq!(env.step(&[LEFT]).unwrap_err(), EnvError::EpisodeOver);
    // Default T is 128.
    let mut env = grid(&[[5, 5, EAST]], &[FAR]);
    for _ in 0..127 {
        assert!(!step(&mut env, &[LEFT]).truncated[0]);
    }
    assert!(step(&mut env, &[LEFT]).truncated[0]);
}

#[test]
fn table_observation_layout() {
    let mut env = grid(
        &[[2, 3, SOUTH], [5, 5, EAST], [9, 9, NORTH]],
        &[
            (3, 3, Small),
            (0, 9, Small),
            (4, 4, Small),
            (6, 0, Small),
            (7, 8, Small),
            (1, 1, Big),
            (3, 7, Big),
            (5, 2, Big),
            (6, 6, Big),
            (2, 9, Big),
        ],
    );
    #[rustfmt::skip]
    let expected: Vec<f32> = vec![
        5.0, 5.0, 0.0, 0.0,                       // self: row, col, load, dir
        -3.0, -2.0, 0.0, 1.0,  4.0, 4.0, 0.0, 3.0, // agents 0 and 2: drow, dcol, load, dir
        -2.0, -2.0, 1.0,  -5.0, 4.0, 1.0,  -1.0, -1.0, 1.0,  1.0, -5.0, 1.0,  2.0, 3.0, 1.0,
        -4.0, -4.0, 2.0,  -2.0, 2.0, 2.0,  0.0, -3.0, 2.0,   1.0, 1.0, 2.0,  -3.0, 4.0, 2.0,
        3.0, 1.0, 3.0, 2.0, 3.0, 3.0, 3.0, 4.0,   // station row 8
        4.0, 1.0, 4.0, 2.0, 4.0, 3.0, 4.0, 4.0,   // station row 9
    ];
    assert_eq!(env.observations()[1], expected);
    assert_eq!(env.observation_dim(), 58);
    // Rules 1 and 2: after agent 0 picks up slot 0, agent 1 sees agent 0's absolute load and
    // slot 0 as (0,0,0); its own dir turned north, agent 2's west.
    step(&mut env, &[PICKUP, LEFT, LEFT]);
    let obs = &env.observations()[1];
    assert_eq!(
        &obs[..12],
        &[5.0, 5.0, 0.0, 3.0, -3.0, -2.0, 1.0, 1.0, 4.0, 4.0, 0.0, 2.0]
    );
    assert_eq!(&obs[12..15], &[0.0, 0.0, 0.0]);
    assert_eq!(&obs[15..], &expected[15..]);
}

#[test]
fn table_global_state_layout() {
    let env = grid(
        &[[2, 3, SOUTH], [5, 5, EAST], [9, 9, NORTH]],
        &[
            (3, 3, Small),
            (0, 9, Small),
            (4, 4, Small),
            (6, 0, Small),
            (7, 8, Small),
            (1, 1, Big),
            (3, 7, Big),
            (5, 2, Big),
            (6, 6, Big),
            (2, 9, Big),
        ],
    );
    let rows = [
        "0000000002",
        "0300000000",
        "0001000003",
        "0002000300",
        "0000200000",
        "0030010000",
        "2000003000",
        "0000000020",
        "0000004444",
        "0000004441",
    ];
    let mut expected: Vec<f32> = rows
        .iter()
        .flat_map(|r| r.chars().map(|c| c.to_digit(10).unwrap() as f32))
        .collect();
    expected.extend([0.0, 1.0, 0.0, 0.0, 0.0, 3.0]);
    assert_eq!(env.state(), expected);
    assert_eq!(env.spec().state_dim, 106);
}

// ---- precise rules ----

#[test]
fn rule_1_relative_is_other_minus_self() {
    let env = grid(&[[1, 8, WEST], [6, 2, NORTH]], &[(4, 4, Big)]);
    let obs = env.observations();
    assert_eq!(&obs[0][4..8], &[5.0, -6.0, 0.0, 3.0]); // agent 1 seen by agent 0
    assert_eq!(&obs[1][4..8], &[-5.0, 6.0, 0.0, 2.0]); // agent 0 seen by agent 1
    assert_eq!(&obs[0][8..11], &[3.0, -4.0, 2.0]);
    assert_eq!(&obs[1][8..11], &[-2.0, 2.0, 2.0]);
    assert_eq!(&obs[0][11..13], &[7.0, -2.0]); // station (8,6) from (1,8)
}

#[test]
fn rule_2_carried_and_delivered_slots_read_zero() {
    let mut env = grid(&[[8, 6, NORTH]], &[(7, 6, Small), FAR]);
    step(&mut env, &[PICKUP]);
    assert_eq!(env.trash()[0].state, TrashState::Carried { agent: 0 });
    assert_eq!(&env.observations()[0][4..7], &[0.0, 0.0, 0.0]);
    step(&mut env, &[PUTDOWN]);
    assert_eq!(env.trash()[0].state, TrashState::Delivered);
    assert_eq!(&env.observations()[0][4..7], &[0.0, 0.0, 0.0]);
    assert_eq!(&env.observations()[0][7..10], &[-8.0, 3.0, 1.0]);
}

#[test]
fn rule_3_find_trash_is_judged_after_the_agents_own_action_every_step() {
    // Agent 0 faces the trash at (5,6); agent 1 at (4,6) faces it too (south) and picks it up
    // after agent 0 acted: agent 0 still counts as facing trash this step, agent 1 does not.
    let mut env = grid(&[[5, 5, EAST], [4, 6, SOUTH]], &[(5, 6, Small), FAR]);
    let r = step(&mut env, &[PUTDOWN, PICKUP]);
    assert!(r.infos[0].facing_trash);
    assert_eq!(r.infos[0].achieved, 1 << FIND_TRASH);
    assert!(!r.infos[1].facing_trash);
    assert_eq!(r.infos[1].achieved, 1 << PICKUP_S_TRASH);
    // Turning away clears it, turning back sets it, and it is set on every step it holds.
    let mut env = grid(&[[5, 5, EAST]], &[(5, 6, Big), FAR]);
    let facing: Vec<bool> = [LEFT, RIGHT, PUTDOWN, PICKUP, FORWARD]
        .iter()
        .map(|&a| step(&mut env, &[a]).infos[0].facing_trash)
        .collect();
    assert_eq!(facing, vec![false, true, true, true, true]);
    // Walking up to trash sets it at the step of the move.
    let mut env = grid(&[[5, 4, EAST]], &[(5, 6, Small), FAR]);
    let r = step(&mut env, &[FORWARD]);
    assert_eq!(r.infos[0].achieved, 1 << FIND_TRASH);
}

#[test]
fn rule_4_t_is_one_based_and_a_last_delivery_at_t_terminates() {
    let base = TrashGridConfig {
        max_steps: 2,
        ..Default::default()
    };
    let mut env = grid_cfg(base, &[[8, 6, NORTH]], &[(7, 6, Small)]);
    let r = step(&mut env, &[PICKUP]);
    assert_eq!(r.rewards, vec![STEP]);
    let r = step(&mut env, &[PUTDOWN]); // t = 2 = T
    assert_eq!(r.rewards[0], delivery(1, 2, 2));
    assert_eq!(r.rewards[0], -0.01 + 0.5);
    assert_eq!((r.terminated[0], r.truncated[0]), (true, false));
}

#[test]
fn rule_5_putdown_collisions_and_no_ops() {
    // Putdown with an empty load inside the station does nothing.
    let mut env = grid(&[[8, 6, EAST], [8, 7, EAST]], &[FAR]);
    let r = step(&mut env, &[PUTDOWN, PUTDOWN]);
    assert_eq!(r.rewards, vec![STEP, STEP]);
    assert_eq!(r.infos, vec![TrashInfo::default(); 2]);
    // Agents block each other inside the station; only the mover pays.
    let r = step(&mut env, &[FORWARD, LEFT]);
    assert_eq!(pos(&env, 0), (8, 6, EAST, 0));
    assert_eq!(r.rewards, vec![HIT, STEP]);
    assert!(r.infos[0].collided && !r.infos[1].collided);
    // Pickup and Split with nothing ahead cost only the step.
    let r = step(&mut env, &[PICKUP, SPLIT]);
    assert_eq!(r.rewards, vec![STEP, STEP]);
}

#[test]
fn rule_6_state_codes_of_split_pieces_and_agents_in_the_station() {
    let mut env = grid(&[[8, 5, EAST], [4, 4, SOUTH]], &[(5, 4, Big), FAR]);
    step(&mut env, &[FORWARD, SPLIT]);
    let state = env.state();
    assert_eq!(state[8 * 10 + 6], 1.0, "agent on a station cell");
    assert_eq!(state[8 * 10 + 5], 0.0);
    assert_eq!(state[5 * 10 + 4], 2.0, "split piece reads small");
    step(&mut env, &[FORWARD, LEFT]);
    assert_eq!(env.state()[8 * 10 + 6], 4.0, "the station cell is restored");
}

#[test]
fn rule_7_observations_are_raw_integers() {
    let mut env = TrashGrid::new(TrashGridConfig::default()).unwrap();
    env.reset_in_place(3);
    let mut rng = 1u64;
    for _ in 0..100 {
        let actions: Vec<u8> = (0..3)
            .map(|_| {
                rng = crate::vec_env::splitmix64(rng);
                (rng % 6) as u8
            })
            .collect();
        let r = step(&mut env, &actions);
        for v in r.obs.iter().flatten().chain(env.state().iter()) {
            assert_eq!(v.fract(), 0.0);
            assert!(v.abs() <= 10.0);
        }
    }
}

#[test]
fn rule_8_action_masks() {
    // Agent 0 faces small trash (load 0), agent 1 faces big trash, agent 2 stands in the station.
    let mut env = grid(
        &[[5, 5, EAST], [4, 6, SOUTH], [8, 6, NORTH]],
        &[(5, 6, Small), (3, 6, Big), (7, 6, Small), FAR],
    );
    let m = |env: &TrashGrid, a: usize| env.action_mask(a);
    assert_eq!(m(&env, 0), vec![true, true, true, true, false, false]);
    assert_eq!(
        m(&env, 1),
        vec![true, true, true, true, false, false],
        "agent 1 faces (5,6) too"
    );
    assert_eq!(
        m(&env, 2),
        vec![true, true, true, true, false, false],
        "load 0: no putdown"
    );
    step(&mut env, &[LEFT, RIGHT, PICKUP]); // agent 1 now faces west: (4,5) empty
    step(&mut env, &[RIGHT, RIGHT, LEFT]); // agent 1 north: (3,6) big
    assert_eq!(m(&env, 1), vec![true, true, true, false, false, true]);
    assert_eq!(
        m(&env, 2),
        vec![true, true, true, false, true, false],
        "in the station with load 1"
    );
    // Full load: no pickup even when facing small trash.
    let mut env = grid(
        &[[5, 5, EAST]],
        &[(5, 6, Small), (5, 7, Small), (5, 8, Small), (5, 9, Small)],
    );
    for _ in 0..3 {
        step(&mut env, &[PICKUP]);
        step(&mut env, &[FORWARD]);
    }
    assert_eq!(m(&env, 0), vec![true, true, true, false, false, false]);
}

#[test]
fn rule_9_explicit_layouts_and_their_max_steps() {
    let mut env = TrashGrid::new(TrashGridConfig::default()).unwrap();
    env.reset_in_place(4);
    let before = (env.observations(), env.state());
    let mut bad = env.layout();
    bad.trash[3] = bad.trash[4];
    let err = env.reset_with_layout(&bad).unwrap_err();
    assert!(
        matches!(&err, EnvError::InvalidLayout(m) if m.contains("trash[4]") && m.contains("overlaps trash[3]")),
        "{err}"
    );
    assert_eq!(
        (env.observations(), env.state()),
        before,
        "a refused layout changes nothing"
    );
    // The layout's max_steps is the episode's T: truncation and the delivery discount.
    let mut layout = env.layout();
    layout.max_steps = 3;
    env.reset_with_layout(&layout).unwrap();
    assert_eq!(env.max_steps(), 3);
    assert_eq!(env.spec().max_steps, 128);
    step(&mut env, &[LEFT; 3]);
    step(&mut env, &[LEFT; 3]);
    assert!(step(&mut env, &[LEFT; 3]).truncated[0]);
    env.reset_in_place(4);
    assert_eq!(env.max_steps(), 128, "seeded resets use the configured T");
    let base = TrashGridConfig {
        max_steps: 100,
        ..Default::default()
    };
    let mut env = grid_cfg(base, &[[8, 6, NORTH]], &[(7, 6, Small), FAR]);
    let mut layout = env.layout();
    layout.max_steps = 4;
    env.reset_with_layout(&layout).unwrap();
    step(&mut env, &[PICKUP]);
    assert_eq!(step(&mut env, &[PUTDOWN]).rewards[0], delivery(1, 2, 4));
}

#[test]
fn rule_10_out_of_range_actions_and_bad_counts_are_refused_without_effect() {
    let mut env = TrashGrid::new(TrashGridConfig::default()).unwrap();
    assert_eq!(
        env.step(&[0, 0, 0]).unwrap_err(),
        EnvError::EpisodeOver,
        "reset first"
    );
    env.reset_in_place(0);
    let before = (env.observations(), env.state(), env.step_count());
    assert_eq!(
        env.step(&[0, 6, 0]).unwrap_err(),
        EnvError::InvalidAction {
            agent: 1,
            action: 6,
            n_actions: 6
        }
    );
    assert_eq!(
        env.step(&[0, 0]).unwrap_err(),
        EnvError::WrongActionCount {
            expected: 3,
            got: 2
        }
    );
    assert_eq!((env.observations(), env.state(), env.step_count()), before);
}

// ---- subgoals ----

#[test]
fn subgoal_pickup_b_trash_for_split_pieces_also_split_by_another_agent() {
    // Agent 0 splits (5,6) and then faces the piece (FindTrash); agent 1, facing the same cell
    // from (4,6), picks the piece up in the same step because it acts after agent 0.
    let mut env = grid(&[[5, 5, EAST], [4, 6, SOUTH]], &[(5, 6, Big), FAR]);
    let r = step(&mut env, &[SPLIT, PICKUP]);
    assert_eq!(
        r.infos[0],
        TrashInfo {
            split: true,
            facing_trash: true,
            achieved: 1 << FIND_TRASH,
            ..Default::default()
        }
    );
    assert_eq!(
        r.infos[1],
        TrashInfo {
            picked_split_piece: true,
            achieved: 1 << PICKUP_B_TRASH,
            ..Default::default()
        }
    );
    // The splitter picking up its own piece a step later.
    let mut env = grid(&[[5, 5, EAST]], &[(5, 6, Big), FAR]);
    step(&mut env, &[SPLIT]);
    let r = step(&mut env, &[PICKUP]);
    assert_eq!(
        r.infos[0],
        TrashInfo {
            picked_split_piece: true,
            achieved: 1 << PICKUP_B_TRASH,
            ..Default::default()
        }
    );
}

#[test]
fn subgoal_pickup_s_trash_put_trash_and_several_bits_at_once() {
    let mut env = grid(&[[8, 6, NORTH]], &[(7, 6, Small), (8, 5, Small), FAR]);
    let r = step(&mut env, &[PICKUP]);
    assert_eq!(
        r.infos[0],
        TrashInfo {
            picked_small: true,
            achieved: 1 << PICKUP_S_TRASH,
            ..Default::default()
        }
    );
    step(&mut env, &[LEFT]); // west: facing (8,5)
                             // Delivering while facing trash: PutTrash and FindTrash in one step.
    let r = step(&mut env, &[PUTDOWN]);
    assert_eq!(
        r.infos[0],
        TrashInfo {
            delivered: 1,
            facing_trash: true,
            achieved: (1 << PUT_TRASH) | (1 << FIND_TRASH),
            ..Default::default()
        }
    );
    assert_eq!(r.infos[0].achieved, 0b1001);
}
