//! The check must catch broken environments, not only pass good ones.
use super::*;
use crate::api::StepInfo;

#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
struct NoInfo;
impl StepInfo for NoInfo {
    fn achieved(&self) -> u8 {
        0
    }
}

/// A tiny counter env: one agent, observation = [position, seed % 7], ends at position 5 or
/// after 10 steps. `flaw` switches on one bug at a time.
#[derive(Clone, Default)]
struct Counter {
    pos: i32,
    seed: u64,
    steps: u32,
    done: bool,
    flaw: u8,
    leak: i32,
}

impl ParallelEnv for Counter {
    type Info = NoInfo;
    fn spec(&self) -> EnvSpec {
        EnvSpec {
            n_agents: 1,
            observation_dim: 2,
            n_actions: 2,
            state_dim: 1,
            n_subgoals: 1,
            max_steps: 10,
        }
    }
    fn reset_in_place(&mut self, seed: u64) {
        self.seed = seed;
        self.pos = if self.flaw == 1 { self.leak } else { 0 };
        self.steps = 0;
        self.done = false;
    }
    fn step_in_place(
        &mut self,
        actions: &[Action],
        rewards: &mut [f32],
        _: &mut [NoInfo],
    ) -> Result<Status, EnvError> {
        if actions.len() != 1 {
            return Err(EnvError::WrongActionCount {
                expected: 1,
                got: actions.len(),
            });
        }
        if self.done && self.flaw != 2 {
            return Err(EnvError::EpisodeOver);
        }
        if actions[0] >= 2 && self.flaw != 3 {
            return Err(EnvError::InvalidAction {
                agent: 0,
                action: actions[0],
                n_actions: 2,
            });
        }
        self.pos += i32::from(actions[0]);
        self.leak += 1;
        self.steps += 1;
        rewards[0] = if self.flaw == 4 {
            self.leak as f32
        } else {
            self.pos as f32
        };
        let terminated = self.pos >= 5;
        let truncated = !terminated && self.steps >= 10;
        self.done = terminated || truncated;
        Ok(Status {
            terminated,
            truncated,
        })
    }
    fn write_observation(&self, _: usize, out: &mut [f32]) {
        out[0] = self.pos as f32;
        if self.flaw != 5 {
            out[1] = (self.seed % 7) as f32;
        }
    }
    fn write_state(&self, out: &mut [f32]) {
        out[0] = self.pos as f32;
    }
    fn write_action_mask(&self, _: usize, out: &mut [bool]) {
        out.fill(true);
    }
    fn step_count(&self) -> u32 {
        self.steps
    }
}

fn run(flaw: u8) -> Result<ConformanceReport, ConformanceError> {
    let options = CheckOptions {
        seeds: vec![1, 2, 3],
        ..Default::default()
    };
    check(
        move || Counter {
            flaw,
            ..Default::default()
        },
        random_actions(5),
        &options,
    )
}

#[test]
fn a_correct_env_passes() {
    let report = run(0).unwrap();
    assert_eq!(report.episodes, 3);
    assert_eq!(report.terminated + report.truncated, 3);
}

#[test]
fn each_flaw_is_caught() {
    for (flaw, needle) in [
        (1, "differ"),
        (2, "EpisodeOver"),
        (3, "gave Ok"),
        (4, "trajectory differs"),
        (5, "unwritten"),
    ] {
        let err = run(flaw)
            .expect_err(&format!("flaw {flaw} must be caught"))
            .0;
        assert!(err.contains(needle), "flaw {flaw}: {err}");
    }
}

#[test]
fn a_wrong_spec_and_seed_blindness_are_caught() {
    let mut spec = Counter::default().spec();
    spec.observation_dim = 3;
    let options = CheckOptions {
        seeds: vec![1],
        expected_spec: Some(spec),
        ..Default::default()
    };
    assert!(check(Counter::default, random_actions(1), &options).is_err());
    let options = CheckOptions {
        seeds: vec![7, 14],
        ..Default::default()
    };
    let err = check(Counter::default, random_actions(1), &options)
        .unwrap_err()
        .0;
    assert!(err.contains("same first observations"), "{err}");
}
