//! DoorKey passes the generic conformance check (determinism, resets, bounds, refusals), with
//! uniformly random actions (mostly truncated episodes) and with a policy that often succeeds.

use gmah_env::conformance::{self, CheckOptions};
use gmah_env::doorkey::{DoorKey, DoorKeyConfig};
use gmah_env::{Action, EnvSpec};

fn spec(max_steps: u32) -> EnvSpec {
    EnvSpec {
        n_agents: 1,
        observation_dim: 148,
        n_actions: 7,
        state_dim: 195,
        n_subgoals: 3,
        max_steps,
    }
}

/// DoorKey's own rules after every reset and step: the carried object is not also on the grid,
/// exactly one door on the wall column, and at most one key and one box in total.
fn invariant(env: &DoorKey) -> Result<(), String> {
    let size = env.size();
    let mut keys = usize::from(matches!(env.carrying(), Some([5, ..])));
    let mut boxes = usize::from(matches!(env.carrying(), Some([7, ..])));
    let mut doors = 0;
    for x in 0..size {
        for y in 0..size {
            match env.cell(x, y)[0] {
                4 => doors += 1,
                5 => keys += 1,
                7 => boxes += 1,
                _ => {}
            }
        }
    }
    let [ax, ay] = env.agent_pos();
    let under = env.cell(ax, ay);
    if under != [1, 0, 0] && under != [4, 4, 0] {
        return Err(format!("the agent stands on {under:?}"));
    }
    if doors != 1 || keys != 1 || boxes > 1 || (boxes == 0 && !env.is_over()) {
        return Err(format!("{doors} doors, {keys} keys, {boxes} boxes"));
    }
    Ok(())
}

#[test]
fn random_actions_pass_the_conformance_check() {
    for max_steps in [256, 64] {
        let options = CheckOptions {
            seeds: (0..12).collect(),
            expected_spec: Some(spec(max_steps)),
            expect_seeds_to_matter: true,
        };
        let config = DoorKeyConfig {
            max_steps,
            ..DoorKeyConfig::default()
        };
        let report = conformance::check_with_invariant(
            || DoorKey::new(config).expect("valid config"),
            conformance::random_actions(max_steps.into()),
            invariant,
            &options,
        )
        .unwrap_or_else(|e| panic!("T = {max_steps}: {e}"));
        assert_eq!(report.episodes, 12);
    }
}

/// Toggles whenever the box is right ahead, otherwise acts at random: many episodes terminate,
/// so the check also covers the success path.
fn toggle_the_box_when_facing_it(seed: u64) -> impl FnMut(&DoorKey, &mut [Action]) {
    let mut random = conformance::random_actions::<DoorKey>(seed);
    move |env: &DoorKey, out: &mut [Action]| {
        let [x, y] = env.front_pos();
        if env.cell(x, y) == [7, 2, 0] {
            out[0] = 5;
        } else {
            random(env, out);
        }
    }
}

#[test]
fn successful_episodes_pass_the_conformance_check() {
    let options = CheckOptions {
        seeds: (100..140).collect(),
        expected_spec: Some(spec(256)),
        expect_seeds_to_matter: true,
    };
    let report = conformance::check_with_invariant(
        || DoorKey::new(DoorKeyConfig::default()).expect("valid config"),
        toggle_the_box_when_facing_it(9),
        invariant,
        &options,
    )
    .unwrap_or_else(|e| panic!("{e}"));
    assert!(
        report.terminated > 0,
        "{report:?}: no episode reached the box"
    );
}
