//! The vectorised path allocates nothing per step: a counting global allocator (per thread, so
//! other tests cannot disturb the count) watches `VecEnv::step` over many auto-resets, the
//! single-env in-place methods, and the scripted team's `act`.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use gmah_env::trash_grid::{TrashGrid, TrashGridConfig, TrashInfo};
use gmah_env::vec_env::{splitmix64, VecEnv};
use gmah_env::ParallelEnv;

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(Cell::get)
}

#[test]
fn vec_env_step_does_not_allocate() {
    let envs: Vec<TrashGrid> = (0..16)
        .map(|_| {
            TrashGrid::new(TrashGridConfig {
                max_steps: 20,
                ..Default::default()
            })
            .unwrap()
        })
        .collect();
    let mut venv = VecEnv::new(envs, 9)
        .unwrap()
        .with_state()
        .with_action_masks();
    let mut actions = vec![0u8; 16 * 3];
    let mut rng = 5u64;
    // Sanity check that the counter works at all.
    let before = allocations();
    let v = std::hint::black_box(vec![1u8; 10]);
    drop(v);
    assert!(
        allocations() > before,
        "the counting allocator does not count"
    );

    let before = allocations();
    for _ in 0..500 {
        for a in actions.iter_mut() {
            rng = splitmix64(rng);
            *a = (rng % 6) as u8;
        }
        venv.step(&actions).unwrap();
    }
    assert_eq!(allocations() - before, 0, "VecEnv::step allocated");
    assert!(
        venv.episodes_finished() >= 16 * 24,
        "auto-resets happened inside the measured loop"
    );
}

/// The largest configuration (16 agents on 16 x 16, issue 16) too.
#[test]
fn vec_env_step_does_not_allocate_at_the_largest_size() {
    let config = TrashGridConfig {
        rows: 16,
        cols: 16,
        agent_starts: (0..16).map(|i| [0, i, 1]).collect(),
        n_small: 12,
        n_big: 12,
        spawn_rows: [3, 12],
        spawn_cols: [0, 15],
        station_rows: [14, 15],
        station_cols: [12, 15],
        max_steps: 20,
        ..Default::default()
    };
    let envs: Vec<TrashGrid> = (0..4)
        .map(|_| TrashGrid::new(config.clone()).unwrap())
        .collect();
    let mut venv = VecEnv::new(envs, 9)
        .unwrap()
        .with_state()
        .with_action_masks();
    let mut actions = vec![0u8; 4 * 16];
    let mut rng = 5u64;
    let before = allocations();
    for _ in 0..200 {
        for a in actions.iter_mut() {
            rng = splitmix64(rng);
            *a = (rng % 6) as u8;
        }
        venv.step(&actions).unwrap();
    }
    assert_eq!(allocations() - before, 0, "VecEnv::step allocated");
    assert!(venv.episodes_finished() >= 4 * 9);
}

#[test]
fn in_place_env_methods_do_not_allocate() {
    let mut env = TrashGrid::new(TrashGridConfig::default()).unwrap();
    let mut obs = vec![0.0f32; 58];
    let mut state = vec![0.0f32; 106];
    let mut mask = vec![false; 6];
    let mut rewards = [0.0f32; 3];
    let mut infos = [TrashInfo::default(); 3];
    let before = allocations();
    let mut rng = 1u64;
    for seed in 0..50 {
        env.reset_in_place(seed);
        while env.is_running() {
            let mut actions = [0u8; 3];
            for a in &mut actions {
                rng = splitmix64(rng);
                *a = (rng % 6) as u8;
            }
            env.step_in_place(&actions, &mut rewards, &mut infos)
                .unwrap();
            for agent in 0..3 {
                env.write_observation(agent, &mut obs);
                env.write_action_mask(agent, &mut mask);
            }
            env.write_state(&mut state);
        }
    }
    assert_eq!(allocations() - before, 0);
}

#[test]
fn scripted_team_act_does_not_allocate() {
    use gmah_env::trash_grid::ScriptedTeam;
    let config = TrashGridConfig::default();
    let mut env = TrashGrid::new(config.clone()).unwrap();
    let mut team = ScriptedTeam::new(&config);
    let mut actions = [0u8; 3];
    let mut rewards = [0.0f32; 3];
    let mut infos = [TrashInfo::default(); 3];
    let before = allocations();
    for seed in 0..10 {
        env.reset_in_place(seed);
        team.reset();
        while env.is_running() {
            team.act(&env, &mut actions);
            env.step_in_place(&actions, &mut rewards, &mut infos)
                .unwrap();
        }
    }
    assert_eq!(allocations() - before, 0);
}
