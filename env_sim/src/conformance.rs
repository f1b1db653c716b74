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

/// One recorded moment of a trajectory, floats as bits so that comparison is bit-exact.
#[derive(Debug, Clone, PartialEq)]
struct Frame<I> {
    step_count: u32,
    obs: Vec<u32>,
    state: Vec<u32>,
    masks: Vec<bool>,
    rewards: Vec<u32>,
    infos: Vec<I>,
    status: Status,
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Observations and state as bits, and the action masks, of every agent.
type Views = (Vec<u32>, Vec<u32>, Vec<bool>);

/// What `write` writes into a buffer of `len` entries, checked on a NaN-filled and a junk-filled
/// buffer: it must write every entry (and no NaN), and not depend on the old contents. `what`
/// names the writer in the error.
fn written_fully(
    len: usize,
    what: &str,
    ctx: &str,
    write: impl Fn(&mut [f32]),
) -> Result<Vec<f32>, String> {
    let mut a = vec![f32::NAN; len];
    let mut b = vec![-12345.0f32; len];
    write(&mut a);
    write(&mut b);
    if let Some(i) = a.iter().position(|x| x.is_nan()) {
        return Err(format!(
            "{ctx}: {what} left entry {i} unwritten (or wrote NaN)"
        ));
    }
    if bits(&a) != bits(&b) {
        return Err(format!(
            "{ctx}: {what} depends on the buffer's old contents"
        ));
    }
    Ok(a)
}

/// Observation, state and masks of every agent, checking that the writers fill every entry
/// and ignore the buffer's previous contents.
fn views<E: ParallelEnv>(env: &E, ctx: &str) -> Result<Views, String> {
    let spec = env.spec();
    let mut obs = Vec::with_capacity(spec.n_agents * spec.observation_dim);
    let mut masks = Vec::with_capacity(spec.n_agents * spec.n_actions);
    for agent in 0..spec.n_agents {
        let what = format!("write_observation(agent {agent})");
        let a = written_fully(spec.observation_dim, &what, ctx, |out| {
            env.write_observation(agent, out)
        })?;
        let convenience = env.observations();
        if convenience.len() != spec.n_agents || convenience[agent].len() != spec.observation_dim {
            return Err(format!(
                "{ctx}: observations() has {} vectors, agent {agent}'s of length {}; spec says {} of {}",
                convenience.len(),
                convenience.get(agent).map_or(0, Vec::len),
                spec.n_agents,
                spec.observation_dim
            ));
        }
        if bits(&convenience[agent]) != bits(&a) {
            return Err(format!(
                "{ctx}: observations() differs from write_observation for agent {agent}"
            ));
        }
        obs.extend(bits(&a));
        let mut m1 = vec![false; spec.n_actions];
        let mut m2 = vec![true; spec.n_actions];
        env.write_action_mask(agent, &mut m1);
        env.write_action_mask(agent, &mut m2);
        if m1 != m2 {
            return Err(format!(
                "{ctx}: write_action_mask(agent {agent}) leaves entries unwritten"
            ));
        }
        let convenience = env.action_mask(agent);
        if convenience.len() != spec.n_actions || convenience != m1 {
            return Err(format!(
                "{ctx}: action_mask(agent {agent}) has {} entries (n_actions {}) or differs from write_action_mask",
                convenience.len(),
                spec.n_actions
            ));
        }
        masks.extend(m1);
    }
    let s1 = written_fully(spec.state_dim, "write_state", ctx, |out| {
        env.write_state(out)
    })?;
    let convenience = env.state();
    if convenience.len() != spec.state_dim || bits(&convenience) != bits(&s1) {
        return Err(format!(
            "{ctx}: state() has length {} (state_dim {}) or differs from write_state",
            convenience.len(),
            spec.state_dim
        ));
    }
    Ok((obs, bits(&s1), masks))
}

fn frame_after_reset<E: ParallelEnv>(env: &E, ctx: &str) -> Result<Frame<E::Info>, String> {
    let (obs, state, masks) = views(env, ctx)?;
    if env.step_count() != 0 {
        return Err(format!(
            "{ctx}: step_count is {} right after reset",
            env.step_count()
        ));
    }
    Ok(Frame {
        step_count: 0,
        obs,
        state,
        masks,
        rewards: Vec::new(),
        infos: Vec::new(),
        status: Status::default(),
    })
}

/// Tries a wrong action count and an out-of-range action; both must be refused and change nothing.
fn check_refusals<E: ParallelEnv>(
    env: &mut E,
    actions: &[Action],
    ctx: &str,
) -> Result<(), String> {
    let spec = env.spec();
    let before = views(env, ctx)?;
    let count = env.step_count();
    let mut too_many = actions.to_vec();
    too_many.push(0);
    match env.step(&too_many) {
        Err(EnvError::WrongActionCount { expected, got })
            if expected == spec.n_agents && got == spec.n_agents + 1 => {}
        other => {
            return Err(format!(
                "{ctx}: {} actions for {} agents gave {other:?}",
                too_many.len(),
                spec.n_agents
            ))
        }
    }
    let bad_agent = spec.n_agents - 1;
    let mut bad = actions.to_vec();
    bad[bad_agent] = Action::try_from(spec.n_actions).unwrap_or(Action::MAX);
    match env.step(&bad) {
        Err(EnvError::InvalidAction { agent, .. }) if agent == bad_agent => {}
        other => {
            return Err(format!(
                "{ctx}: action {} for agent {bad_agent} gave {other:?}",
                bad[bad_agent]
            ))
        }
    }
    if views(env, ctx)? != before || env.step_count() != count {
        return Err(format!("{ctx}: a refused step changed the environment"));
    }
    Ok(())
}

fn step_frame<E: ParallelEnv>(
    env: &mut E,
    actions: &[Action],
    ctx: &str,
) -> Result<Frame<E::Info>, String> {
    let spec = env.spec();
    let count = env.step_count();
    let result = env
        .step(actions)
        .map_err(|e| format!("{ctx}: step({actions:?}) failed: {e}"))?;
    let n = spec.n_agents;
    if result.obs.len() != n
        || result.rewards.len() != n
        || result.infos.len() != n
        || result.terminated.len() != n
        || result.truncated.len() != n
    {
        return Err(format!(
            "{ctx}: StepResult does not have one entry per agent ({n})"
        ));
    }
    if result.obs.iter().any(|o| o.len() != spec.observation_dim) {
        return Err(format!("{ctx}: StepResult observation of the wrong length"));
    }
    if let Some(r) = result.rewards.iter().find(|r| !r.is_finite()) {
        return Err(format!("{ctx}: reward {r} is not finite"));
    }
    let status = Status {
        terminated: result.terminated[0],
        truncated: result.truncated[0],
    };
    if result.terminated.iter().any(|&t| t != status.terminated)
        || result.truncated.iter().any(|&t| t != status.truncated)
    {
        return Err(format!("{ctx}: agents disagree on terminated/truncated"));
    }
    let limit = if spec.n_subgoals >= 8 {
        u8::MAX
    } else {
        (1u8 << spec.n_subgoals) - 1
    };
    if let Some(info) = result.infos.iter().find(|i| i.achieved() & !limit != 0) {
        return Err(format!(
            "{ctx}: achieved bitmask {:#b} uses bits beyond n_subgoals = {}",
            info.achieved(),
            spec.n_subgoals
        ));
    }
    if env.step_count() != count + 1 {
        return Err(format!(
            "{ctx}: step_count went from {count} to {}",
            env.step_count()
        ));
    }
    let (obs, state, masks) = views(env, ctx)?;
    let flat: Vec<u32> = result.obs.iter().flat_map(|o| bits(o)).collect();
    if flat != obs {
        return Err(format!(
            "{ctx}: StepResult observations differ from write_observation"
        ));
    }
    Ok(Frame {
        step_count: env.step_count(),
        obs,
        state,
        masks,
        rewards: bits(&result.rewards),
        infos: result.infos,
        status,
    })
}

/// Replays `actions` from `reset(seed)` on `env` and compares with `expected`, frame by frame.
fn replay<E: ParallelEnv>(
    env: &mut E,
    seed: u64,
    actions: &[Vec<Action>],
    expected: &[Frame<E::Info>],
    what: &str,
) -> Result<(), String> {
    env.reset_in_place(seed);
    let ctx = format!("seed {seed}, {what}");
    let first = frame_after_reset(env, &ctx)?;
    if first != expected[0] {
        return Err(format!(
            "{ctx}: first observations/state differ from the first run"
        ));
    }
    for (k, a) in actions.iter().enumerate() {
        let frame = step_frame(env, a, &format!("{ctx}, step {}", k + 1))?;
        if frame != expected[k + 1] {
            return Err(format!(
                "{ctx}, step {}: trajectory differs from the first run (same seed, same actions):\n first: {:?}\n now:   {:?}",
                k + 1,
                expected[k + 1],
                frame
            ));
        }
    }
    Ok(())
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

fn flatten_bits(obs: &[Vec<f32>]) -> Vec<u32> {
    obs.iter().flat_map(|o| bits(o)).collect()
}

#[cfg(test)]
mod tests {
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
}
