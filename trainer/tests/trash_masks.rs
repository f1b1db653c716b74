//! Feasibility masks of the Trash-Grid high level: the observation-based rule a robot can
//! apply equals the true-state rule on every step of random and scripted episodes, so does the
//! observation-based action mask against the env's own, and masked choices never pick an
//! infeasible subgoal in any decision mode.

use gmah_env::trash_grid::{ScriptedTeam, TrashGrid, TrashGridConfig};
use gmah_env::ParallelEnv;
use gmah_trainer::envs::trash::{
    action_mask_from_observation, feasible_from_observation, feasible_goals, masked, MASKED_LOGIT,
};
use gmah_trainer::gmah::trash::nets::SlotKinds;
use gmah_trainer::gmah::trash::team::{choose, DecisionMode};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Plays `episodes` episodes with `act` and checks both rules on every agent at every step.
fn check_episodes(
    cfg: &TrashGridConfig,
    episodes: u64,
    mut act: impl FnMut(&TrashGrid, &mut ChaCha8Rng) -> Vec<u8>,
) -> usize {
    let mut env = TrashGrid::new(cfg.clone()).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (n, k) = (cfg.n_agents(), usize::from(cfg.n_small + cfg.n_big));
    let mut obs = vec![0.0f32; env.observation_dim()];
    let mut checked = 0;
    let mut seen = 0u8;
    let mut seen_actions = 0u8;
    let mut allowed = [false; 6];
    for ep in 0..episodes {
        env.reset_in_place(ep);
        let kinds = SlotKinds::from_env(&env);
        let (mut rw, mut inf) = (vec![0.0; n], vec![Default::default(); n]);
        while env.is_running() {
            for ag in 0..n {
                env.write_observation(ag, &mut obs);
                let want = feasible_goals(&env, ag);
                let got = feasible_from_observation(&obs, n, k, &kinds, cfg.capacity);
                assert_eq!(
                    got,
                    want,
                    "episode {ep}, step {}, agent {ag}",
                    env.step_count()
                );
                env.write_action_mask(ag, &mut allowed);
                let want_actions =
                    allowed
                        .iter()
                        .enumerate()
                        .fold(0u8, |m, (a, &ok)| if ok { m | (1 << a) } else { m });
                let got_actions = action_mask_from_observation(&obs, n, k, cfg.capacity);
                assert_eq!(
                    got_actions, want_actions,
                    "actions: episode {ep}, agent {ag}"
                );
                seen_actions |= want_actions;
                seen |= want;
                checked += 1;
            }
            let a = act(&env, &mut rng);
            env.step_in_place(&a, &mut rw, &mut inf).unwrap();
        }
    }
    assert_eq!(seen, 0b1111, "every subgoal was feasible somewhere");
    assert_eq!(
        seen_actions, 0b11_1111,
        "every action was allowed somewhere"
    );
    checked
}

#[test]
fn observation_rule_equals_the_true_state_rule() {
    let cfg = TrashGridConfig::default();
    let random = check_episodes(&cfg, 20, |env, rng| {
        (0..env.n_agents()).map(|_| rng.gen_range(0..6)).collect()
    });
    let mut team = ScriptedTeam::new(&cfg);
    let mut last_ep = u32::MAX;
    let scripted = check_episodes(&cfg, 20, |env, _| {
        if env.step_count() < last_ep {
            team.reset();
        }
        last_ep = env.step_count();
        let mut a = vec![0; env.n_agents()];
        team.act(env, &mut a);
        a
    });
    assert!(random > 1000 && scripted > 500, "{random} {scripted}");
}

#[test]
fn masked_choices_never_pick_an_infeasible_subgoal() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    // PutTrash has by far the largest logit, but the agent carries nothing.
    let logits = [0.1f32, -0.3, 0.2, 9.0];
    let feasible = 0b0111;
    for mode in [
        DecisionMode::Sample,
        DecisionMode::Greedy,
        DecisionMode::EpsGreedy(0.5),
        DecisionMode::Uniform,
    ] {
        let mut picked = [0u32; 4];
        for _ in 0..400 {
            let (g, lp) = choose(&logits, feasible, mode, &mut rng);
            picked[g] += 1;
            assert!(lp.is_finite());
        }
        assert_eq!(
            picked[3], 0,
            "{mode:?} picked an infeasible subgoal: {picked:?}"
        );
        if mode != DecisionMode::Greedy {
            assert!(picked[..3].iter().all(|&c| c > 0), "{mode:?}: {picked:?}");
        }
    }
    // Nothing feasible (empty hands, no trash left): the choice is not masked.
    assert_eq!(choose(&logits, 0, DecisionMode::Greedy, &mut rng).0, 3);
    let m = masked(&logits, 0b1000);
    assert_eq!(m[3], 9.0);
    assert_eq!(m[0], 0.1 + MASKED_LOGIT);
}
