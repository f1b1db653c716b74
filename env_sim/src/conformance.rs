//! A reusable conformance check for any [`ParallelEnv`] (in the spirit of PettingZoo's
//! `seed_test` and `parallel_api_test`). Every environment's tests call it.
//!
//! What it checks, for each seed:
//! - the spec equals the expected one (if given), stays the same while stepping, and the
//!   convenience methods return vectors of the spec's lengths (`observation_dim`, `state_dim`, `n_actions` mask entries);
//! - the writers fill every entry and do not depend on what the buffer held before;
//! - `step_count` is 0 after reset and grows by one per step; rewards are finite; achieved
//!   bitmasks use only `n_subgoals` bits; `StepResult` vectors have one entry per agent and all
//!   agents agree on terminated/truncated;
//! - a wrong number of actions and an action outside `0..n_actions` are refused
//!   (`WrongActionCount`, `InvalidAction`) and change nothing (they are tried before every step);
//! - every episode ends by `spec.max_steps` steps, and stepping after the end is refused with
//!   `EpisodeOver` and changes nothing;
//! - same seed and actions give a bit-identical trajectory (observations, rewards, infos,
//!   status, global state, action masks) in a fresh environment;
//! - reset really resets: the same environment, after finishing the episode, after a reset to
//!   another seed and a few steps, and after a reset mid-episode, replays bit-identically;
//! - if asked, seeds matter (not every seed gives the same first observations);
//! - an optional environment-specific invariant holds after every reset and step.
//!
//! How to call it (DoorKey does the same with its own constructor and spec):
//! ```
//! use gmah_env::conformance::{self, CheckOptions};
//! use gmah_env::trash_grid::{TrashGrid, TrashGridConfig};
//! let options = CheckOptions { seeds: vec![0, 1, 2], ..CheckOptions::default() };
//! let report = conformance::check(
//!     || TrashGrid::new(TrashGridConfig::default()).expect("valid config"),
//!     conformance::random_actions(7),
//!     &options,
//! )?;
//! assert_eq!(report.episodes, 3);
//! # Ok::<(), conformance::ConformanceError>(())
//! ```
//! Use [`check_with_invariant`] to add checks of your own (for Trash-Grid: trash conservation).

use crate::api::{Action, EnvError, EnvSpec, ParallelEnv, Status, StepInfo};
use crate::vec_env::splitmix64;

mod frames;
#[cfg(test)]
mod tests;

use frames::*;

/// What the check is run on.
#[derive(Debug, Clone)]
pub struct CheckOptions {
    /// One episode is played (and replayed) per seed.
    pub seeds: Vec<u64>,
    /// If set, `spec()` must equal it (the sizes SPEC gives for the environment).
    pub expected_spec: Option<EnvSpec>,
    /// If set (and there are at least two seeds), not all seeds may give the same first
    /// observations.
    pub expect_seeds_to_matter: bool,
}

impl Default for CheckOptions {
    fn default() -> Self {
        Self {
            seeds: vec![0, 1, 2, 3],
            expected_spec: None,
            expect_seeds_to_matter: true,
        }
    }
}

/// What the check saw.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ConformanceReport {
    pub episodes: usize,
    pub steps: usize,
    pub terminated: usize,
    pub truncated: usize,
}

/// A failed check, saying which seed, which step and what went wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("conformance check failed: {0}")]
pub struct ConformanceError(pub String);

/// Uniformly random actions in `0..n_actions` (including ones the mask calls useless), from a
/// SplitMix64 stream seeded with `seed`.
pub fn random_actions<E: ParallelEnv>(seed: u64) -> impl FnMut(&E, &mut [Action]) {
    let mut s = seed;
    move |env: &E, out: &mut [Action]| {
        let n = env.n_actions() as u64;
        for a in out {
            s = splitmix64(s);
            *a = (s % n) as Action;
        }
    }
}

/// Random actions among those the action mask allows (uniform; action 0 if none is allowed).
pub fn masked_random_actions<E: ParallelEnv>(seed: u64) -> impl FnMut(&E, &mut [Action]) {
    let mut s = seed;
    move |env: &E, out: &mut [Action]| {
        for (agent, a) in out.iter_mut().enumerate() {
            let allowed: Vec<Action> = env
                .action_mask(agent)
                .iter()
                .enumerate()
                .filter(|(_, &ok)| ok)
                .map(|(i, _)| i as Action)
                .collect();
            s = splitmix64(s);
            *a = if allowed.is_empty() {
                0
            } else {
                allowed[(s % allowed.len() as u64) as usize]
            };
        }
    }
}

/// Runs the check without an environment-specific invariant.
pub fn check<E, M, A>(
    make_env: M,
    actions: A,
    options: &CheckOptions,
) -> Result<ConformanceReport, ConformanceError>
where
    E: ParallelEnv,
    M: FnMut() -> E,
    A: FnMut(&E, &mut [Action]),
{
    check_with_invariant(make_env, actions, |_: &E| Ok(()), options)
}

/// Runs the whole check; `invariant` is called after every reset and step of the first run and
/// returns a message when the environment's own rules are broken.
pub fn check_with_invariant<E, M, A, I>(
    mut make_env: M,
    mut actions: A,
    mut invariant: I,
    options: &CheckOptions,
) -> Result<ConformanceReport, ConformanceError>
where
    E: ParallelEnv,
    M: FnMut() -> E,
    A: FnMut(&E, &mut [Action]),
    I: FnMut(&E) -> Result<(), String>,
{
    let fail = |msg: String| ConformanceError(msg);
    let mut report = ConformanceReport::default();
    let mut first_obs: Vec<Vec<u32>> = Vec::new();
    for (i, &seed) in options.seeds.iter().enumerate() {
        let mut env = make_env();
        let spec = env.spec();
        if let Some(expected) = options.expected_spec {
            if spec != expected {
                return Err(fail(format!("spec is {spec:?}, expected {expected:?}")));
            }
        }
        if spec.n_agents == 0
            || spec.n_actions == 0
            || spec.observation_dim == 0
            || spec.state_dim == 0
        {
            return Err(fail(format!("spec has an empty space: {spec:?}")));
        }
        if spec.n_actions > usize::from(Action::MAX) {
            return Err(fail(format!(
                "n_actions {} does not fit an Action",
                spec.n_actions
            )));
        }
        let ctx = format!("seed {seed}");
        let obs = env.reset(seed);
        if obs.len() != spec.n_agents || obs.iter().any(|o| o.len() != spec.observation_dim) {
            return Err(fail(format!(
                "{ctx}: reset() returned observations of the wrong shape"
            )));
        }
        let first = frame_after_reset(&env, &ctx).map_err(fail)?;
        if flatten_bits(&obs) != first.obs {
            return Err(fail(format!(
                "{ctx}: reset() observations differ from write_observation"
            )));
        }
        invariant(&env).map_err(|m| fail(format!("{ctx}, after reset: {m}")))?;
        env.reset_in_place(seed);
        if frame_after_reset(&env, &ctx).map_err(fail)? != first {
            return Err(fail(format!(
                "{ctx}: resetting twice with the same seed gives different first observations"
            )));
        }
        first_obs.push(first.obs.clone());

        // First run: drive with the action source, recording actions and frames.
        let mut recorded: Vec<Vec<Action>> = Vec::new();
        let mut frames = vec![first];
        let mut buf = vec![0 as Action; spec.n_agents];
        loop {
            let k = recorded.len() + 1;
            let ctx = format!("seed {seed}, step {k}");
            if k as u64 > u64::from(spec.max_steps) {
                return Err(fail(format!(
                    "seed {seed}: the episode did not end within max_steps = {}",
                    spec.max_steps
                )));
            }
            actions(&env, &mut buf);
            if let Some(a) = buf.iter().find(|&&a| usize::from(a) >= spec.n_actions) {
                return Err(fail(format!(
                    "{ctx}: the action source gave action {a} (n_actions {})",
                    spec.n_actions
                )));
            }
            check_refusals(&mut env, &buf, &ctx).map_err(fail)?;
            let frame = step_frame(&mut env, &buf, &ctx).map_err(fail)?;
            if env.spec() != spec {
                return Err(fail(format!("{ctx}: spec changed to {:?}", env.spec())));
            }
            invariant(&env).map_err(|m| fail(format!("{ctx}: {m}")))?;
            let done = frame.status.done();
            report.terminated += usize::from(frame.status.terminated);
            report.truncated += usize::from(frame.status.truncated);
            frames.push(frame);
            recorded.push(buf.clone());
            if done {
                break;
            }
        }
        report.episodes += 1;
        report.steps += recorded.len();

        // Stepping after the end is refused and changes nothing.
        let ctx = format!("seed {seed}, after the end");
        let before = views(&env, &ctx).map_err(fail)?;
        match env.step(&buf) {
            Err(EnvError::EpisodeOver) => {}
            other => {
                return Err(fail(format!(
                    "{ctx}: step gave {other:?}, expected EpisodeOver"
                )))
            }
        }
        if views(&env, &ctx).map_err(fail)? != before {
            return Err(fail(format!(
                "{ctx}: the refused step changed the environment"
            )));
        }

        // Same seed and actions in a fresh environment.
        let mut fresh = make_env();
        replay(&mut fresh, seed, &recorded, &frames, "fresh environment").map_err(fail)?;
        // Reset after the end of an episode.
        replay(
            &mut env,
            seed,
            &recorded,
            &frames,
            "same environment after the end",
        )
        .map_err(fail)?;
        // Reset after another seed's steps (mid-episode).
        let other = options
            .seeds
            .get(i + 1)
            .copied()
            .unwrap_or(seed ^ 0x5DEE_CE66_D1CE_4E5B);
        env.reset_in_place(other);
        for _ in 0..3 {
            actions(&env, &mut buf);
            match env.step(&buf) {
                Ok(result) if result.terminated[0] || result.truncated[0] => break,
                Ok(_) => {}
                Err(e) => return Err(fail(format!("seed {other}: step failed: {e}"))),
            }
        }
        replay(
            &mut env,
            seed,
            &recorded,
            &frames,
            "same environment after another seed",
        )
        .map_err(fail)?;
        // Reset in the middle of the same seed's episode.
        let half = recorded.len() / 2;
        env.reset_in_place(seed);
        for a in &recorded[..half] {
            env.step(a)
                .map_err(|e| fail(format!("seed {seed}: replay step failed: {e}")))?;
        }
        replay(
            &mut env,
            seed,
            &recorded,
            &frames,
            "same environment after a reset mid-episode",
        )
        .map_err(fail)?;
    }
    if options.expect_seeds_to_matter
        && first_obs.len() >= 2
        && first_obs.iter().all(|o| *o == first_obs[0])
    {
        return Err(fail(format!(
            "all seeds {:?} give the same first observations",
            options.seeds
        )));
    }
    Ok(report)
}
