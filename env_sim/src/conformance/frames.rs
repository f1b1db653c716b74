//! The per-moment checks of [`super::check_with_invariant`]: a trajectory's frames (floats as
//! bits), the writers filling every entry, refused steps changing nothing, and replays.

use super::*;

/// One recorded moment of a trajectory, floats as bits so that comparison is bit-exact.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Frame<I> {
    pub(super) step_count: u32,
    pub(super) obs: Vec<u32>,
    pub(super) state: Vec<u32>,
    pub(super) masks: Vec<bool>,
    pub(super) rewards: Vec<u32>,
    pub(super) infos: Vec<I>,
    pub(super) status: Status,
}

pub(super) fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Observations and state as bits, and the action masks, of every agent.
pub(super) type Views = (Vec<u32>, Vec<u32>, Vec<bool>);

/// What `write` writes into a buffer of `len` entries, checked on a NaN-filled and a junk-filled
/// buffer: it must write every entry (and no NaN), and not depend on the old contents. `what`
/// names the writer in the error.
pub(super) fn written_fully(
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
pub(super) fn views<E: ParallelEnv>(env: &E, ctx: &str) -> Result<Views, String> {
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

pub(super) fn frame_after_reset<E: ParallelEnv>(
    env: &E,
    ctx: &str,
) -> Result<Frame<E::Info>, String> {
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
pub(super) fn check_refusals<E: ParallelEnv>(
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

pub(super) fn step_frame<E: ParallelEnv>(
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
pub(super) fn replay<E: ParallelEnv>(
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

pub(super) fn flatten_bits(obs: &[Vec<f32>]) -> Vec<u32> {
    obs.iter().flat_map(|o| bits(o)).collect()
}
