//! The GMAH features must not depend on the order in which a layout lists its trash: the same
//! grid listed small-first (the seeded order), big-first and interleaved, played with the same
//! actions (Split and pickups of both kinds included), gives every agent the same egocentric
//! features up to the order of equally near trash, the same achieved subgoals and the same
//! achievable subgoals. Also pins that seeded layouts keep the seeded slot kinds, which is
//! what keeps the committed checkpoints' inputs unchanged.

use gmah_env::trash_grid::{TrashGrid, TrashGridConfig, TrashInfo, TrashLayout};
use gmah_env::ParallelEnv;
use gmah_trainer::envs::trash::feasible_goals;
use gmah_trainer::gmah::trash::nets::{egocentric, egocentric_dim, SlotKinds};

const SMALL: [(u8, u8); 5] = [(1, 2), (3, 1), (4, 5), (5, 7), (6, 3)];
const BIG: [(u8, u8); 5] = [(1, 0), (7, 8), (3, 6), (5, 0), (6, 6)];

/// The layout JSON of the grid above with the trash listed in `order` (`true`: next small).
fn layout(order: &[bool; 10]) -> String {
    let (mut s, mut b) = (SMALL.iter(), BIG.iter());
    let trash: Vec<String> = order
        .iter()
        .map(|&small| {
            let (kind, &(r, c)) = if small {
                ("small", s.next().unwrap())
            } else {
                ("big", b.next().unwrap())
            };
            format!("[{r},{c},\"{kind}\"]")
        })
        .collect();
    // All facing south: agent 0 faces the big trash at (1, 0), agent 1 the small at (1, 2).
    format!(
        r#"{{"agents":[[0,0,1],[0,2,1],[0,4,1]],"trash":[{}]}}"#,
        trash.join(",")
    )
}

fn env_with(order: &[bool; 10]) -> TrashGrid {
    let cfg = TrashGridConfig::default();
    let mut env = TrashGrid::new(cfg.clone()).unwrap();
    env.reset_with_layout(&TrashLayout::from_json(&layout(order), &cfg).unwrap())
        .unwrap();
    env
}

const HEAD: usize = 7 + 4 * 2;

/// Agent `agent`'s egocentric features under `kinds`, with the trash blocks sorted, so two
/// layouts that list the same trash in other orders compare equal even where trash is equally
/// near (ties go by slot index). `x + 0.0` folds -0.0 into 0.0.
fn canonical(env: &TrashGrid, agent: usize, kinds: &SlotKinds) -> Vec<u32> {
    let mut obs = vec![0.0; env.observation_dim()];
    env.write_observation(agent, &mut obs);
    let mut f = vec![0.0; egocentric_dim(3, 10, 8)];
    egocentric(&obs, 3, 10, kinds, &mut f);
    let bits = |xs: &[f32]| xs.iter().map(|x| (x + 0.0).to_bits()).collect::<Vec<u32>>();
    let mut blocks: Vec<Vec<u32>> = f[HEAD..HEAD + 50].chunks(5).map(bits).collect();
    blocks.sort();
    let mut out = bits(&f[..HEAD]);
    out.extend(blocks.concat());
    out.extend(bits(&f[HEAD + 50..]));
    out
}

/// The (ahead, right, small, big, split) block of the trash at `(ahead, right)` for `agent`.
fn block_at(env: &TrashGrid, agent: usize, kinds: &SlotKinds, at: (f32, f32)) -> [f32; 5] {
    let mut obs = vec![0.0; env.observation_dim()];
    env.write_observation(agent, &mut obs);
    let mut f = vec![0.0; egocentric_dim(3, 10, 8)];
    egocentric(&obs, 3, 10, kinds, &mut f);
    let b = f[HEAD..HEAD + 50]
        .chunks(5)
        .find(|b| (b[0], b[1]) == at && b[2..].contains(&1.0))
        .unwrap_or_else(|| panic!("no trash at {at:?} for agent {agent}"));
    [b[0], b[1], b[2], b[3], b[4]]
}

#[test]
fn features_do_not_depend_on_the_layout_slot_order() {
    let seeded = [
        true, true, true, true, true, false, false, false, false, false,
    ];
    let big_first = [
        false, false, false, false, false, true, true, true, true, true,
    ];
    let mixed = [
        false, true, false, true, true, false, true, false, false, true,
    ];
    let mut envs: Vec<TrashGrid> = [seeded, big_first, mixed].iter().map(env_with).collect();
    let kinds: Vec<SlotKinds> = envs.iter().map(SlotKinds::from_env).collect();
    assert_eq!(kinds[0], SlotKinds::seeded(10, 5));
    assert_eq!(
        kinds[1].bits(),
        0b00000_11111,
        "big-first: slots 0..5 started big"
    );
    // The kinds read off the first observation agree with the env's, for every agent.
    for (env, k) in envs.iter().zip(&kinds) {
        for (i, obs) in env.observations().iter().enumerate() {
            let from_obs = SlotKinds::from_reset_observation(obs, 3, 10).unwrap();
            assert_eq!(from_obs, *k, "agent {i}");
        }
    }

    // Step 1: agent 0 splits the big trash ahead, agent 1 picks the small one, agent 2 turns.
    // Then a fixed pseudo-random action sequence (the same for every layout).
    let mut actions: Vec<[u8; 3]> = vec![[5, 3, 1], [3, 2, 0]];
    let mut x = 12345u64;
    for _ in 0..60 {
        let mut a = [0u8; 3];
        for v in &mut a {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            *v = ((x >> 33) % 6) as u8;
        }
        actions.push(a);
    }
    let mut rewards = [0.0; 3];
    let mut infos = [[TrashInfo::default(); 3]; 3];
    for (t, a) in actions.iter().enumerate() {
        for (e, env) in envs.iter_mut().enumerate() {
            if env.is_running() {
                env.step_in_place(a, &mut rewards, &mut infos[e]).unwrap();
            }
        }
        if t == 0 {
            // Agent 0 faces the split piece (1 ahead): a split piece in every order, and
            // agent 1 picked a small trash that was never big.
            for (e, env) in envs.iter().enumerate() {
                assert_eq!(
                    block_at(env, 0, &kinds[e], (1.0, 0.0)),
                    [1.0, 0.0, 0.0, 0.0, 1.0],
                    "layout {e}"
                );
                assert_eq!(infos[e][1].achieved & (1 << 1), 1 << 1, "layout {e}");
            }
            // The old rule (slot index >= K1 is a split piece) labels the big-first layout's
            // split piece small: the seeded fallback is wrong there, and this test sees it.
            assert_eq!(
                block_at(&envs[1], 0, &SlotKinds::seeded(10, 5), (1.0, 0.0)),
                [1.0, 0.0, 1.0, 0.0, 0.0]
            );
            assert_ne!(
                canonical(&envs[1], 0, &SlotKinds::seeded(10, 5)),
                canonical(&envs[0], 0, &kinds[0])
            );
        }
        if t == 1 {
            // Agent 0 picked the split piece: PickupBTrash in every order.
            for (e, inf) in infos.iter().enumerate() {
                assert_eq!(inf[0].achieved & (1 << 2), 1 << 2, "layout {e}");
            }
        }
        for e in 1..3 {
            assert_eq!(envs[e].is_running(), envs[0].is_running(), "step {t}");
            for (ag, (got, want)) in infos[e].iter().zip(&infos[0]).enumerate() {
                assert_eq!(
                    canonical(&envs[e], ag, &kinds[e]),
                    canonical(&envs[0], ag, &kinds[0]),
                    "layout {e}, agent {ag}, after step {}",
                    t + 1
                );
                assert_eq!(got.achieved, want.achieved, "step {t}");
                assert_eq!(
                    feasible_goals(&envs[e], ag),
                    feasible_goals(&envs[0], ag),
                    "step {t}"
                );
            }
        }
    }
}

#[test]
fn seeded_layouts_keep_the_seeded_slot_kinds() {
    // What keeps the committed checkpoints' inputs bit-identical: every seeded episode's kinds
    // are the seeded ones (first K1 small), also for other K1 / K2.
    for (n_small, n_big) in [(5u8, 5u8), (2, 7), (6, 1)] {
        let cfg = TrashGridConfig {
            n_small,
            n_big,
            ..TrashGridConfig::default()
        };
        let mut env = TrashGrid::new(cfg.clone()).unwrap();
        let want = SlotKinds::seeded(cfg.n_trash(), usize::from(n_small));
        for seed in 0..20 {
            env.reset_in_place(seed);
            assert_eq!(SlotKinds::from_env(&env), want, "seed {seed}");
            let obs = env.observations();
            assert_eq!(
                SlotKinds::from_reset_observation(&obs[0], 3, cfg.n_trash()).unwrap(),
                want
            );
        }
    }
}
