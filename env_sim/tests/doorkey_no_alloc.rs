//! DoorKey allocates nothing per step: a counting global allocator (per thread) watches the
//! in-place methods (reset, step, observation, state, mask) and `VecEnv::step` over auto-resets.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use gmah_env::doorkey::{DoorKey, DoorKeyConfig, DoorKeyInfo};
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
fn in_place_methods_do_not_allocate() {
    let config = DoorKeyConfig {
        max_steps: 64,
        ..DoorKeyConfig::default()
    };
    let mut env = DoorKey::new(config).expect("valid config");
    let mut obs = vec![0.0f32; 148];
    let mut state = vec![0.0f32; 195];
    let mut mask = vec![false; 7];
    let mut rewards = [0.0f32];
    let mut infos = [DoorKeyInfo::default()];
    let before = allocations();
    let v = std::hint::black_box(vec![1u8; 10]);
    drop(v);
    assert!(
        allocations() > before,
        "the counting allocator does not count"
    );

    let before = allocations();
    let mut rng = 3u64;
    let mut steps = 0;
    for seed in 0..50 {
        env.reset_in_place(seed);
        while !env.is_over() {
            rng = splitmix64(rng);
            env.step_in_place(&[(rng % 7) as u8], &mut rewards, &mut infos)
                .expect("valid action");
            env.write_observation(0, &mut obs);
            env.write_action_mask(0, &mut mask);
            env.write_state(&mut state);
            steps += 1;
        }
    }
    assert_eq!(allocations() - before, 0);
    assert!(steps >= 50 * 10);
}

#[test]
fn vec_env_step_does_not_allocate() {
    let config = DoorKeyConfig {
        max_steps: 20,
        ..DoorKeyConfig::default()
    };
    let envs: Vec<DoorKey> = (0..16)
        .map(|_| DoorKey::new(config).expect("valid config"))
        .collect();
    let mut venv = VecEnv::new(envs, 4)
        .expect("same specs")
        .with_state()
        .with_action_masks();
    let mut actions = vec![0u8; 16];
    let mut rng = 5u64;
    let before = allocations();
    for _ in 0..500 {
        for a in actions.iter_mut() {
            rng = splitmix64(rng);
            *a = (rng % 7) as u8;
        }
        venv.step(&actions).expect("valid actions");
    }
    assert_eq!(allocations() - before, 0, "VecEnv::step allocated");
    assert!(
        venv.episodes_finished() >= 16 * 24,
        "auto-resets happened inside the measured loop"
    );
}
