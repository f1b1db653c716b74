//! The Trash-Grid adapter every trainer on it shares (SPEC §2.1): building a checked env,
//! the subgoals feasible for a robot and the actions it may take, both read from its own
//! observation as a robot node would, the subgoal masks applied to logits and values
//! ([`MASKED_LOGIT`]), the team metrics ([`eval`]) and the batched team stepper the MARL
//! baselines train on ([`TeamEnvs`]).
//!
//! GMAH on Trash-Grid is in [`crate::gmah::trash`]; the baselines in [`crate::algos`].

pub mod eval;
pub mod features;
mod team_envs;

pub use team_envs::{Dims, TeamEnvs};

use gmah_env::trash_grid::{TrashGrid, TrashGridConfig, TrashKind, TrashState};

use crate::error::{Result, TrainerError};

/// `meta.json` `env` value of every Trash-Grid run.
pub const ENV_NAME: &str = "trash-grid";

/// Builds an environment, refusing configurations whose sizes the stages cannot handle.
pub fn make_env(cfg: &TrashGridConfig) -> Result<TrashGrid> {
    let env = TrashGrid::new(cfg.clone())?;
    if cfg.n_agents() == 0 {
        return Err(TrainerError::Config(
            "Trash-Grid needs at least one agent".into(),
        ));
    }
    Ok(env)
}

/// Which subgoals an agent can still achieve now (bit g = subgoal g), from the true env state:
/// FindTrash while trash lies on the grid; PickupSTrash while the agent has room and a
/// never-big small trash lies on the grid; PickupBTrash while it has room and a big trash or a
/// split piece lies on the grid; PutTrash while it carries something.
pub fn feasible_goals(env: &TrashGrid, agent: usize) -> u8 {
    let a = env.agents()[agent];
    let cap = env.config().capacity;
    let (mut any, mut small, mut big) = (false, false, false);
    for s in env.trash() {
        if s.state != TrashState::OnGrid {
            continue;
        }
        any = true;
        match (s.kind, s.was_big) {
            (TrashKind::Small, false) => small = true,
            _ => big = true,
        }
    }
    goal_bits(any, small, big, a.load, cap)
}

/// [`feasible_goals`] read from an agent's raw observation (SPEC §2.1 layout: `n_agents`
/// agents, then `n_trash` slots `(drow, dcol, type)`) of an episode with slot kinds `kinds`,
/// for a carrying capacity `capacity`: what a deployed robot can know. Equal to
/// [`feasible_goals`] on the true state (tested), since the observation shows every slot's type
/// and the agent's own load.
pub fn feasible_from_observation(
    raw: &[f32],
    n_agents: usize,
    n_trash: usize,
    kinds: &features::SlotKinds,
    capacity: u8,
) -> u8 {
    let (mut any, mut small, mut big) = (false, false, false);
    let base = 4 * n_agents;
    for s in 0..n_trash {
        let Some(&t) = raw.get(base + 3 * s + 2) else {
            break;
        };
        if t == 2.0 || (t == 1.0 && kinds.is_big(s)) {
            (any, big) = (true, true);
        } else if t == 1.0 {
            (any, small) = (true, true);
        }
    }
    let load = raw.get(2).map_or(0, |&l| l.clamp(0.0, 255.0) as u8);
    goal_bits(any, small, big, load, capacity)
}

/// The subgoal bitmask of the feasibility rule (see [`feasible_goals`]).
fn goal_bits(any: bool, small: bool, big: bool, load: u8, cap: u8) -> u8 {
    let mut m = 0u8;
    if any {
        m |= 1;
    }
    if small && load < cap {
        m |= 2;
    }
    if big && load < cap {
        m |= 4;
    }
    if load > 0 {
        m |= 8;
    }
    m
}

/// The env's action mask (SPEC §2.1 rule 8: turns and Forward always; Pickup with small
/// trash ahead and room; Split with big trash ahead; Putdown in the station with a load; bit
/// a: action a) read from an agent's raw observation, what a deployed robot can know: the
/// cell ahead follows from its heading, trash slots and station cells are relative to it.
/// Equal to the env's `write_action_mask` (tested).
pub fn action_mask_from_observation(
    raw: &[f32],
    n_agents: usize,
    n_trash: usize,
    capacity: u8,
) -> u8 {
    use gmah_env::trash_grid::{FORWARD, LEFT, PICKUP, PUTDOWN, RIGHT, SPLIT};
    const AHEAD: [(f32, f32); 4] = [(0.0, 1.0), (1.0, 0.0), (0.0, -1.0), (-1.0, 0.0)];
    let mut m = (1 << FORWARD) | (1 << LEFT) | (1 << RIGHT);
    if raw.len() < 4 {
        return m;
    }
    let load = raw[2].clamp(0.0, 255.0) as u8;
    let ahead = AHEAD[(raw[3].clamp(0.0, 3.0) as usize) & 3];
    let base = 4 * n_agents;
    for s in 0..n_trash {
        let Some(t) = raw.get(base + 3 * s..base + 3 * s + 3) else {
            break;
        };
        if (t[0], t[1]) == ahead {
            if t[2] == 1.0 && load < capacity {
                m |= 1 << PICKUP;
            } else if t[2] == 2.0 {
                m |= 1 << SPLIT;
            }
        }
    }
    let station = &raw[(base + 3 * n_trash).min(raw.len())..];
    if load > 0 && station.chunks_exact(2).any(|c| c[0] == 0.0 && c[1] == 0.0) {
        m |= 1 << PUTDOWN;
    }
    m
}

/// Adds [`MASKED_LOGIT`] to the logits of the actions (or subgoals) whose bit is clear in
/// `allowed`. Nothing is masked when nothing is allowed.
pub fn mask_in_place(logits: &mut [f32], allowed: u8) {
    if allowed == 0 {
        return;
    }
    for (a, l) in logits.iter_mut().enumerate() {
        if a < 8 && allowed & (1 << a) == 0 {
            *l += MASKED_LOGIT;
        }
    }
}

/// Logit of a subgoal the feasibility mask rules out: large and negative, so softmax gives it
/// probability 0, but finite, so log-probabilities and KLs stay finite.
pub const MASKED_LOGIT: f32 = -1e9;

/// The additive bias of a feasibility mask over the 4 subgoals: 0 where feasible,
/// [`MASKED_LOGIT`] elsewhere. A mask with nothing feasible (an empty-handed agent with no
/// trash left) masks nothing: the agent's choice then does not matter.
pub fn mask_bias(feasible: u8) -> [f32; gmah_env::trash_grid::N_SUBGOALS] {
    let mut b = [0.0; gmah_env::trash_grid::N_SUBGOALS];
    mask_in_place(&mut b, feasible);
    b
}

/// `values + mask_bias(feasible)`.
pub fn masked(values: &[f32], feasible: u8) -> [f32; gmah_env::trash_grid::N_SUBGOALS] {
    let mut out = mask_bias(feasible);
    for (o, v) in out.iter_mut().zip(values) {
        *o += v;
    }
    out
}
