//! Trash-Grid passes the generic conformance check (determinism, resets, bounds, refusals) with
//! its own invariants (trash conservation, one thing per cell, loads, observations = state),
//! under uniformly random actions and under mask-aware random actions, for the default
//! configuration and for a short horizon and a non-default size.

mod trash_common;

use gmah_env::conformance::{self, CheckOptions};
use gmah_env::trash_grid::{TrashGrid, TrashGridConfig};
use gmah_env::{EnvSpec, ParallelEnv};

fn spec(max_steps: u32) -> EnvSpec {
    EnvSpec {
        n_agents: 3,
        observation_dim: 58,
        n_actions: 6,
        state_dim: 106,
        n_subgoals: 4,
        max_steps,
    }
}

#[test]
fn default_trash_grid_conforms_under_random_actions() {
    let options = CheckOptions {
        seeds: (0..12).collect(),
        expected_spec: Some(spec(128)),
        ..Default::default()
    };
    let report = conformance::check_with_invariant(
        || TrashGrid::new(TrashGridConfig::default()).unwrap(),
        conformance::random_actions(1),
        trash_common::invariant,
        &options,
    )
    .unwrap();
    assert_eq!(report.episodes, 12);
    assert_eq!(report.truncated + report.terminated, 12);
}

#[test]
fn default_trash_grid_conforms_under_masked_random_actions() {
    let options = CheckOptions {
        seeds: (100..108).collect(),
        expected_spec: Some(spec(128)),
        ..Default::default()
    };
    let report = conformance::check_with_invariant(
        || TrashGrid::new(TrashGridConfig::default()).unwrap(),
        conformance::masked_random_actions(2),
        trash_common::invariant,
        &options,
    )
    .unwrap();
    assert_eq!(report.episodes, 8);
}

#[test]
fn short_horizon_conforms() {
    let config = TrashGridConfig {
        max_steps: 7,
        ..Default::default()
    };
    let options = CheckOptions {
        seeds: vec![5, 6, 7],
        expected_spec: Some(spec(7)),
        ..Default::default()
    };
    let report = conformance::check(
        || TrashGrid::new(config.clone()).unwrap(),
        conformance::random_actions(3),
        &options,
    )
    .unwrap();
    assert_eq!(report.steps, 21, "every episode is truncated at T = 7");
}

#[test]
fn other_sizes_conform_with_matching_dimensions() {
    // 12 x 12, 4 agents, 3 + 4 trash, a 3 x 3 station: obs 4*4 + 7*3 + 9*2 = 55, state 144 + 8.
    let config = TrashGridConfig {
        rows: 12,
        cols: 12,
        agent_starts: vec![[0, 0, 1], [0, 3, 1], [0, 6, 1], [0, 9, 2]],
        n_small: 3,
        n_big: 4,
        spawn_rows: [3, 8],
        spawn_cols: [0, 8],
        station_rows: [9, 11],
        station_cols: [9, 11],
        ..Default::default()
    };
    let expected = EnvSpec {
        n_agents: 4,
        observation_dim: 55,
        n_actions: 6,
        state_dim: 152,
        n_subgoals: 4,
        max_steps: 128,
    };
    let options = CheckOptions {
        seeds: vec![1, 2],
        expected_spec: Some(expected),
        ..Default::default()
    };
    conformance::check(
        || TrashGrid::new(config.clone()).unwrap(),
        conformance::masked_random_actions(4),
        &options,
    )
    .unwrap();
}

#[test]
fn trash_grid_conforms_under_the_scripted_team() {
    // Episodes that end by termination (all trash delivered), not only by truncation.
    use gmah_env::trash_grid::ScriptedTeam;
    let config = TrashGridConfig::default();
    let mut team = ScriptedTeam::new(&config);
    let options = CheckOptions {
        seeds: (20..26).collect(),
        expected_spec: Some(spec(128)),
        ..Default::default()
    };
    let report = conformance::check_with_invariant(
        || TrashGrid::new(TrashGridConfig::default()).unwrap(),
        move |env: &TrashGrid, out: &mut [u8]| {
            if env.step_count() == 0 {
                team.reset();
            }
            team.act(env, out);
        },
        trash_common::invariant,
        &options,
    )
    .unwrap();
    assert_eq!(report.terminated, 6, "{report:?}");
}
