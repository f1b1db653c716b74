//! The observation writers agree bit for bit.

use super::*;
use crate::vec_env::splitmix64;

/// Every observation writer gives the same bits: the per-agent one, the all-agents one,
/// and (where the CPU has AVX) the portable tail against the AVX tail, on tails shorter
/// than one 8-wide block, an exact multiple of it, and with an overlapping last block.
#[test]
fn observation_writers_agree_bit_for_bit() {
    let configs = [
        TrashGridConfig::default(), // tail 46: five blocks and an overlapping one
        TrashGridConfig {
            // tail 3 * 1 + 2 * 1 = 5: shorter than a block
            rows: 4,
            cols: 4,
            agent_starts: vec![[0, 0, 1]],
            n_small: 1,
            n_big: 0,
            spawn_rows: [1, 2],
            spawn_cols: [0, 2],
            station_rows: [3, 3],
            station_cols: [3, 3],
            ..Default::default()
        },
        TrashGridConfig {
            // tail 3 * 4 + 2 * 2 = 16: two whole blocks; 16 agents on 16 x 16
            rows: 16,
            cols: 16,
            agent_starts: (0..16).map(|i| [0, i, 1]).collect(),
            n_small: 2,
            n_big: 2,
            spawn_rows: [3, 12],
            spawn_cols: [0, 15],
            station_rows: [15, 15],
            station_cols: [14, 15],
            ..Default::default()
        },
    ];
    for config in configs {
        let mut env = TrashGrid::new(config).unwrap();
        let spec = env.spec();
        let (n, od) = (spec.n_agents, spec.observation_dim);
        let mut rewards = vec![0.0; n];
        let mut infos = vec![TrashInfo::default(); n];
        let mut actions = vec![0u8; n];
        let mut rng = 3u64;
        for seed in 0..20 {
            env.reset_in_place(seed);
            while env.is_running() {
                for a in &mut actions {
                    rng = splitmix64(rng);
                    *a = (rng % 6) as u8;
                }
                env.step_in_place(&actions, &mut rewards, &mut infos)
                    .unwrap();
                let mut all = vec![f32::NAN; n * od];
                env.write_observations(&mut all);
                for agent in 0..n {
                    let mut one = vec![f32::NAN; od];
                    env.write_observation(agent, &mut one);
                    let mut portable = vec![f32::NAN; od];
                    let (sr, sc) = env.write_head(agent, &mut portable);
                    env.write_tail_portable(sr, sc, &mut portable[4 * n..]);
                    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&one), bits(&all[agent * od..(agent + 1) * od]));
                    assert_eq!(bits(&one), bits(&portable), "agent {agent}");
                    #[cfg(target_arch = "x86_64")]
                    if std::arch::is_x86_feature_detected!("avx") {
                        let mut avx = vec![f32::NAN; od];
                        let (sr, sc) = env.write_head(agent, &mut avx);
                        // SAFETY: the CPU has AVX, checked just above.
                        unsafe { env.write_tail_avx(sr, sc, &mut avx[4 * n..]) };
                        assert_eq!(bits(&avx), bits(&portable), "agent {agent}");
                    }
                }
            }
        }
    }
}
