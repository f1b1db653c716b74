//! GMAH on the multi-agent Trash-Grid (SPEC §2.1, §3; paper "Trash-Grid: Multi Agents").
//!
//! Three stages, each its own resumable run folder under the pipeline's `--out`:
//!
//! | stage | folder | module | what is trained |
//! |---|---|---|---|
//! | low | `low/` | [`low`] | goal-conditioned PPO `pi_l(a | o, g, agent)` over the 4 subgoals, intrinsic reward, HER |
//! | high | `high/` | [`high`] | the adaptive trigger's autoencoder, then PPO `pi_h(g | o, agent)` on SMDP transitions, low level frozen |
//! | mix | `mix/` | [`mixer`] | the goal mixing network and the high-level values, by the TD loss of SPEC §3.4 |
//!
//! [`deploy`] loads a pipeline folder for inference (the ROS nodes use it) and holds the
//! in-process team evaluator; [`eval`] reports the Trash-Grid metrics (the stages' reward
//! bookkeeping is GMAH's shared [`crate::gmah::her`]); [`nets`] the per-agent network bundle
//! (shared weights with an agent-id one-hot, or one network per agent); [`experiment`] the
//! comparison with the MARL baselines (`gmah-train experiment trash`).
//!
//! Frame counting: a "frame" here is one joint environment step (all N agents act), so
//! `total_frames` and `perf/steps_per_s` are env steps; each frame yields N agent samples.
//!
//! Reproduce the committed pipeline: `gmah-train trash all --seed 1 --out DIR` (see
//! `checkpoints/gmah_trash/RECIPE.md` for the figures and timings).
//!
//! Deviations from SPEC §3 / the paper, each measured or argued where it is made:
//! - Network input: the egocentric, distance-sorted features of [`nets::egocentric`] instead of
//!   the normalised raw observation (both levels and the trigger; still normalised). Measured: with the raw
//!   observation the low level still needed 5.2 / 12.8 / 15.0 / 12.7 steps to achieve FindTrash /
//!   PickupSTrash / PickupBTrash / PutTrash after 2M frames (successes only); with these features
//!   3.6 / 6.8 / 8.1 / 13.1 after 1.5M, and the team clears the grid. The features tell small
//!   trash from split pieces (both read type 1) by the episode's [`nets::SlotKinds`]: a slot is
//!   a big slot iff it read type 2 in the episode's first observation, whatever its index, so
//!   explicit layouts that list big trash first get the same features as seeded ones.
//! - Low-level PPO: 4 epochs, 256-row minibatches, lr 5e-4, clip 0.2, 2 x 128 (SPEC: 10, 64,
//!   1e-3, 0.1, 2 x 64), see [`low::LowConfig`]'s `Default`.
//! - Low-level subgoal draws are uniform over the *achievable* subgoals (SPEC: uniform over all
//!   4); an agent with none achievable idles and its rows are left out of the batch; a
//!   sub-episode is cut after 48 steps (bootstrapped) or when its subgoal becomes impossible.
//! - Goal values for the mixer are `log pi_h(g | o)` (log-softmax of the actor's outputs), and
//!   the mixer trains alone for its first updates ([`mixer`]).
//! - The trigger thresholds are the DoorKey sweep's eps1 = 0.5, eps2 = 0.3, pinned; on the
//!   committed pipeline the trigger helps slightly (+0.04 team return against GMAH-no,
//!   RECIPE.md).
//! - Issue 13's levers, each measured in `checkpoints/gmah_trash/RECIPE.md` (on by default; run
//!   folders written before them read them as off):
//!   - the low level's reward subtracts a collision cost (0.5) and a step cost (0.02)
//!     ([`low::LowConfig`]);
//!   - the low level only picks actions the env's action mask allows, read from the robot's own
//!     observation ([`action_mask_from_observation`]);
//!   - the high level only picks feasible subgoals, read from the observation
//!     ([`feasible_from_observation`]), at training (the PPO ratio uses the masked policy) and
//!     at deployment, and the mixer's max target runs over them;
//!   - the frozen low level samples at temperature 0.5 under the high level, at training and at
//!     deployment ([`high::HighConfig`]`::low_temperature`);
//!   - the high level is trained on the team reward; the mixer fine-tunes for 100k steps at a
//!     high-level learning rate of 3e-6.

pub mod cli;
pub mod deploy;
pub mod eval;
pub mod experiment;
pub mod high;
pub mod low;
pub mod mixer;
pub mod nets;
pub mod pipeline;
pub mod team;

use gmah_env::trash_grid::{TrashGrid, TrashGridConfig, TrashKind, TrashState};

use crate::error::{Result, TrainerError};

/// `meta.json` `env` value of every Trash-Grid run.
pub const ENV_NAME: &str = "trash-grid";
/// Run-folder names of the three stages inside a pipeline folder.
pub const LOW_DIR: &str = "low";
pub const HIGH_DIR: &str = "high";
pub const MIX_DIR: &str = "mix";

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
    kinds: &nets::SlotKinds,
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
