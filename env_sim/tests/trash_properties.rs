//! Property tests of Trash-Grid over random layouts and actions: the simulator matches an
//! independent reference model step for step (observations, rewards, infos, status, state),
//! trash is conserved, no two things share a cell, loads stay in 0..=3, and observations agree
//! with the state (SPEC §2.1).

mod trash_common;

use gmah_env::trash_grid::{
    AgentPlacement, TrashGrid, TrashGridConfig, TrashKind, TrashLayout, TrashPlacement,
};
use gmah_env::vec_env::splitmix64;
use gmah_env::ParallelEnv;
use proptest::prelude::*;
use trash_common::{in_station, invariant, Reference};

/// Any valid default-count layout: 3 agents anywhere (also in the station), 5 small and 5 big
/// trash in any order on distinct cells outside the station, random headings, T in 1..=128.
fn layouts() -> impl Strategy<Value = TrashLayout> {
    (
        Just((0..100u8).collect::<Vec<u8>>()).prop_shuffle(),
        Just(
            vec![TrashKind::Small; 5]
                .into_iter()
                .chain(vec![TrashKind::Big; 5])
                .collect::<Vec<_>>(),
        )
        .prop_shuffle(),
        proptest::collection::vec(0..4u8, 3),
        prop_oneof![Just(128u32), 1..=40u32],
    )
        .prop_map(|(cells, kinds, dirs, max_steps)| {
            let agents: Vec<AgentPlacement> = cells[..3]
                .iter()
                .zip(&dirs)
                .map(|(&cell, &dir)| AgentPlacement {
                    row: cell / 10,
                    col: cell % 10,
                    dir,
                })
                .collect();
            let trash: Vec<TrashPlacement> = cells[3..]
                .iter()
                .filter(|&&cell| !in_station(i32::from(cell / 10), i32::from(cell % 10)))
                .zip(&kinds)
                .map(|(&cell, &kind)| TrashPlacement {
                    row: cell / 10,
                    col: cell % 10,
                    kind,
                })
                .collect();
            TrashLayout {
                agents,
                trash,
                max_steps,
            }
        })
}

/// Plays `actions` on both the simulator and the reference, comparing everything.
fn compare(layout: &TrashLayout, actions: &[Vec<u8>]) -> Result<usize, TestCaseError> {
    compare_on(&TrashGridConfig::default(), layout, actions)
}

/// [`compare`] under any configuration with the default rewards.
fn compare_on(
    config: &TrashGridConfig,
    layout: &TrashLayout,
    actions: &[Vec<u8>],
) -> Result<usize, TestCaseError> {
    let mut env = TrashGrid::new(config.clone()).expect("valid config");
    env.reset_with_layout(layout)
        .map_err(|e| TestCaseError::fail(e.to_string()))?;
    let station = [
        i32::from(config.station_rows[0]),
        i32::from(config.station_rows[1]),
        i32::from(config.station_cols[0]),
        i32::from(config.station_cols[1]),
    ];
    let mut reference = Reference::with_grid(
        layout,
        config.rows.into(),
        config.cols.into(),
        station,
        config.capacity.into(),
    );
    let n = config.n_agents();
    invariant(&env).map_err(TestCaseError::fail)?;
    let mut deliveries = 0;
    for (k, joint) in actions.iter().enumerate() {
        let got = env
            .step(joint)
            .map_err(|e| TestCaseError::fail(e.to_string()))?;
        let (rewards, infos, terminated, truncated) = reference.step(joint);
        let ctx = format!("step {} actions {joint:?}", k + 1);
        prop_assert_eq!(
            got.rewards.iter().map(|r| r.to_bits()).collect::<Vec<_>>(),
            rewards.iter().map(|r| r.to_bits()).collect::<Vec<_>>(),
            "{} rewards {:?} vs {:?}",
            ctx,
            got.rewards,
            rewards
        );
        prop_assert_eq!(&got.infos, &infos, "{}", ctx);
        prop_assert_eq!(
            (got.terminated[0], got.truncated[0]),
            (terminated, truncated),
            "{}",
            ctx
        );
        for i in 0..n {
            prop_assert_eq!(&got.obs[i], &reference.obs(i), "{} agent {}", ctx, i);
        }
        // The all-agents writer (what `VecEnv` uses) writes the same, bit for bit.
        let mut all = vec![f32::NAN; n * env.spec().observation_dim];
        env.write_observations(&mut all);
        let each: Vec<u32> = got.obs.concat().iter().map(|x| x.to_bits()).collect();
        prop_assert_eq!(
            all.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
            each,
            "{}",
            ctx
        );
        prop_assert_eq!(env.state(), reference.state(), "{}", ctx);
        invariant(&env).map_err(|m| TestCaseError::fail(format!("{ctx}: {m}")))?;
        for a in env.agents() {
            prop_assert!(a.load <= config.capacity);
        }
        deliveries += infos
            .iter()
            .map(|i| usize::from(i.delivered))
            .sum::<usize>();
        if terminated || truncated {
            prop_assert!(
                env.step(joint).is_err(),
                "step after the end must be refused"
            );
            break;
        }
    }
    Ok(deliveries)
}

/// The largest Trash-Grid (issue 16): 16 agents on 16 x 16, 12 small and 12 big trash, a
/// 2 x 4 station in the bottom-right corner, capacity 2.
fn big_config() -> TrashGridConfig {
    TrashGridConfig {
        rows: 16,
        cols: 16,
        agent_starts: (0..16).map(|i| [0, i, 1]).collect(),
        n_small: 12,
        n_big: 12,
        spawn_rows: [3, 12],
        spawn_cols: [0, 15],
        station_rows: [14, 15],
        station_cols: [12, 15],
        capacity: 2,
        ..Default::default()
    }
}

/// Any valid layout of [`big_config`]: agents and trash on distinct random cells (trash outside
/// the station), random headings, T in 1..=128.
fn big_layouts() -> impl Strategy<Value = TrashLayout> {
    let station = |cell: u16| cell / 16 >= 14 && cell % 16 >= 12;
    (
        Just((0..256u16).collect::<Vec<u16>>()).prop_shuffle(),
        proptest::collection::vec(0..4u8, 16),
        prop_oneof![Just(128u32), 1..=40u32],
    )
        .prop_map(move |(cells, dirs, max_steps)| {
            let at = |cell: u16| ((cell / 16) as u8, (cell % 16) as u8);
            let agents = cells[..16]
                .iter()
                .zip(&dirs)
                .map(|(&cell, &dir)| AgentPlacement {
                    row: at(cell).0,
                    col: at(cell).1,
                    dir,
                })
                .collect();
            let trash = cells[16..]
                .iter()
                .filter(|&&cell| !station(cell))
                .take(24)
                .enumerate()
                .map(|(i, &cell)| TrashPlacement {
                    row: at(cell).0,
                    col: at(cell).1,
                    kind: if i % 2 == 0 {
                        TrashKind::Small
                    } else {
                        TrashKind::Big
                    },
                })
                .collect();
            TrashLayout {
                agents,
                trash,
                max_steps,
            }
        })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

    #[test]
    fn the_largest_grid_matches_the_reference(
        layout in big_layouts(),
        actions in proptest::collection::vec(proptest::collection::vec(0..6u8, 16), 1..160),
    ) {
        compare_on(&big_config(), &layout, &actions)?;
    }

    #[test]
    fn simulator_matches_the_reference_and_keeps_its_invariants(
        layout in layouts(),
        actions in proptest::collection::vec(proptest::collection::vec(0..6u8, 3), 1..160),
    ) {
        compare(&layout, &actions)?;
    }

    #[test]
    fn seeded_layouts_are_valid_and_keep_the_invariants(seed in any::<u64>()) {
        let config = TrashGridConfig::default();
        let layout = TrashLayout::generate(seed, &config).unwrap();
        prop_assert!(layout.validate(&config).is_ok());
        let mut env = TrashGrid::new(config).expect("default config");
        env.reset_in_place(seed);
        prop_assert_eq!(env.layout(), layout);
        invariant(&env).map_err(TestCaseError::fail)?;
    }
}

/// Random actions rarely deliver, so this run drives agents with a mask-aware policy (Pickup,
/// Split and Putdown whenever they do something, otherwise random moves) and checks that the
/// comparison really covered splits, small and split-piece pickups and deliveries.
#[test]
fn reference_comparison_covers_every_event() {
    let config = TrashGridConfig::default();
    let mut totals = [0usize; 5]; // split, picked small, picked piece, delivered, terminated
    for seed in 0..300u64 {
        let layout = TrashLayout::generate(seed, &config).unwrap();
        let mut env = TrashGrid::new(config.clone()).unwrap();
        env.reset_with_layout(&layout).unwrap();
        let mut reference = Reference::new(&layout);
        let mut rng = splitmix64(seed);
        loop {
            let joint: Vec<u8> = (0..3)
                .map(|i| {
                    let mask = env.action_mask(i);
                    rng = splitmix64(rng);
                    if let Some(a) = [3u8, 4, 5].into_iter().find(|&a| mask[usize::from(a)]) {
                        a
                    } else {
                        // Forward half the time, else a turn: walks cover the grid.
                        [0u8, 0, 1, 2][(rng % 4) as usize]
                    }
                })
                .collect();
            let got = env.step(&joint).unwrap();
            let (rewards, infos, terminated, truncated) = reference.step(&joint);
            assert_eq!(got.rewards, rewards, "seed {seed}");
            assert_eq!(got.infos, infos, "seed {seed}");
            assert_eq!(
                (got.terminated[0], got.truncated[0]),
                (terminated, truncated)
            );
            for i in 0..3 {
                assert_eq!(got.obs[i], reference.obs(i));
            }
            assert_eq!(env.state(), reference.state());
            invariant(&env).unwrap();
            for info in &infos {
                totals[0] += usize::from(info.split);
                totals[1] += usize::from(info.picked_small);
                totals[2] += usize::from(info.picked_split_piece);
                totals[3] += usize::from(info.delivered);
            }
            if terminated || truncated {
                totals[4] += usize::from(terminated);
                break;
            }
        }
    }
    // Terminations (all 10 delivered) need a real policy: see the scripted-team test.
    assert!(
        totals[..4].iter().all(|&n| n > 100),
        "events seen (split, small, piece, delivered, terminated): {totals:?}"
    );
}

/// Whole episodes of the scripted team (which clears the grid) against the reference: covers
/// terminations, full loads and deliveries of 3.
#[test]
fn scripted_episodes_match_the_reference_to_termination() {
    use gmah_env::trash_grid::ScriptedTeam;
    let config = TrashGridConfig::default();
    let mut team = ScriptedTeam::new(&config);
    let (mut terminated_episodes, mut full_deliveries) = (0, 0);
    for seed in 0..40u64 {
        let layout = TrashLayout::generate(seed, &config).unwrap();
        let mut env = TrashGrid::new(config.clone()).unwrap();
        env.reset_with_layout(&layout).unwrap();
        let mut reference = Reference::new(&layout);
        team.reset();
        let mut joint = vec![0u8; 3];
        loop {
            team.act(&env, &mut joint);
            let got = env.step(&joint).unwrap();
            let (rewards, infos, terminated, truncated) = reference.step(&joint);
            assert_eq!(got.rewards, rewards, "seed {seed}");
            assert_eq!(got.infos, infos, "seed {seed}");
            assert_eq!(
                (got.terminated[0], got.truncated[0]),
                (terminated, truncated)
            );
            for i in 0..3 {
                assert_eq!(got.obs[i], reference.obs(i));
            }
            assert_eq!(env.state(), reference.state());
            invariant(&env).unwrap();
            full_deliveries += infos.iter().filter(|i| i.delivered == 3).count();
            if terminated || truncated {
                terminated_episodes += usize::from(terminated);
                break;
            }
        }
    }
    assert!(
        terminated_episodes >= 36,
        "{terminated_episodes} of 40 terminated"
    );
    assert!(full_deliveries > 0);
}
