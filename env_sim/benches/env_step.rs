//! Criterion benchmarks of Trash-Grid stepping (SPEC §2.1 figure: >= 2,000,000 env steps/s on
//! one core with all three observations written every step):
//! - `trash/step+obs`: one env step with random actions plus writing all 3 observations
//!   (auto-reset on done, as training does);
//! - `trash/step`: the step alone;
//! - `trash/obs_write`: writing the 3 observations alone (the floor the step is compared to);
//!   both write them with `write_observations`, as `VecEnv` does;
//! - `trash/vec_env_64`: one `VecEnv` step of 64 envs (throughput counted in env steps).
//!
//! Run: `cargo bench -p gmah_env --bench env_step`.

use criterion::{black_box, criterion_group, criterion_main, Criterion, Throughput};
use gmah_env::trash_grid::{TrashGrid, TrashGridConfig, TrashInfo};
use gmah_env::vec_env::{splitmix64, VecEnv};
use gmah_env::ParallelEnv;

/// A fixed table of random joint actions, cycled through (no RNG cost inside the timing).
fn action_table(len: usize, per_step: usize) -> Vec<u8> {
    let mut s = 42u64;
    (0..len * per_step)
        .map(|_| {
            s = splitmix64(s);
            (s % 6) as u8
        })
        .collect()
}

fn benches(c: &mut Criterion) {
    let mut group = c.benchmark_group("trash");
    group.throughput(Throughput::Elements(1));

    let table = action_table(4096, 3);
    let mut env = TrashGrid::new(TrashGridConfig::default()).expect("default config");
    env.reset_in_place(0);
    let mut rewards = [0.0f32; 3];
    let mut infos = [TrashInfo::default(); 3];
    let mut obs = vec![0.0f32; 3 * 58];
    let mut k = 0usize;
    let mut seed = 0u64;
    group.bench_function("step+obs", |b| {
        b.iter(|| {
            let actions = &table[k * 3..k * 3 + 3];
            k = (k + 1) % 4096;
            let status = env
                .step_in_place(actions, &mut rewards, &mut infos)
                .expect("running episode");
            if status.done() {
                seed += 1;
                env.reset_in_place(seed);
            }
            env.write_observations(&mut obs);
            black_box(&obs);
        })
    });
    group.bench_function("step", |b| {
        b.iter(|| {
            let actions = &table[k * 3..k * 3 + 3];
            k = (k + 1) % 4096;
            let status = env
                .step_in_place(actions, &mut rewards, &mut infos)
                .expect("running episode");
            if status.done() {
                seed += 1;
                env.reset_in_place(seed);
            }
            black_box(&rewards);
        })
    });
    group.bench_function("obs_write", |b| {
        b.iter(|| {
            black_box(&env).write_observations(&mut obs);
            black_box(&obs);
        })
    });

    let n = 64;
    let envs = (0..n)
        .map(|_| TrashGrid::new(TrashGridConfig::default()).expect("default config"))
        .collect();
    let mut venv = VecEnv::new(envs, 0).expect("same specs");
    let table = action_table(256, n * 3);
    let mut k = 0usize;
    group.throughput(Throughput::Elements(n as u64));
    group.bench_function("vec_env_64", |b| {
        b.iter(|| {
            venv.step(&table[k * n * 3..(k + 1) * n * 3])
                .expect("valid actions");
            k = (k + 1) % 256;
            black_box(venv.obs());
        })
    });
    group.finish();
}

criterion_group!(env_step, benches);
criterion_main!(env_step);
