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
//! - The trigger thresholds are the DoorKey sweep's eps1 = 0.5, eps2 = 0.3, pinned; an
//!   evaluation-time sweep on Trash-Grid (RECIPE.md) found the trigger's effect within the noise
//!   to slightly negative, and clearly harmful when it fires more (eps1 >= 0.7).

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
    let mut m = 0u8;
    if any {
        m |= 1;
    }
    if small && a.load < cap {
        m |= 2;
    }
    if big && a.load < cap {
        m |= 4;
    }
    if a.load > 0 {
        m |= 8;
    }
    m
}
