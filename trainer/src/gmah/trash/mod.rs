//! GMAH on the multi-agent Trash-Grid (SPEC §2.1, §3; paper "Trash-Grid: Multi Agents").
//!
//! Three stages, each its own resumable run folder under the pipeline's `--out`:
//!
//! | stage | folder | module | what is trained |
//! |---|---|---|---|
//! | low | `low/` | [`low`] | goal-conditioned PPO `pi_l(a | o, g, agent)` over the 4 subgoals, intrinsic reward, HER |
//! | high | `high/` | [`high`] | the adaptive trigger's autoencoder, then PPO `pi_h(g | o, agent)` on SMDP transitions, low level frozen |
//! | mix | `mix/` | [`mix`] | the goal mixing network and the high-level values, by the TD loss of SPEC §3.4 |
//!
//! [`deploy`] loads a pipeline folder for inference (the ROS nodes use it) and holds the
//! in-process team evaluator; [`crate::envs::trash::eval`] reports the Trash-Grid metrics (the stages' reward
//! bookkeeping is GMAH's shared [`crate::gmah::her`]); [`nets`] the per-agent network bundle
//! (shared weights with an agent-id one-hot, or one network per agent); [`crate::experiment::trash`] the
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
//!   the mixer trains alone for its first updates ([`mix`]).
//! - The trigger thresholds are the DoorKey sweep's eps1 = 0.5, eps2 = 0.3, pinned; on the
//!   committed pipeline the trigger helps slightly (+0.04 team return against GMAH-no,
//!   RECIPE.md).
//! - Issue 13's levers, each measured in `checkpoints/gmah_trash/RECIPE.md` (on by default; run
//!   folders written before them read them as off):
//!   - the low level's reward subtracts a collision cost (0.5) and a step cost (0.02)
//!     ([`low::LowConfig`]);
//!   - the low level only picks actions the env's action mask allows, read from the robot's own
//!     observation ([`crate::envs::trash::action_mask_from_observation`]);
//!   - the high level only picks feasible subgoals, read from the observation
//!     ([`crate::envs::trash::feasible_from_observation`]), at training (the PPO ratio uses the masked policy) and
//!     at deployment, and the mixer's max target runs over them;
//!   - the frozen low level samples at temperature 0.5 under the high level, at training and at
//!     deployment ([`high::HighConfig`]`::low_temperature`);
//!   - the high level is trained on the team reward; the mixer fine-tunes for 100k steps at a
//!     high-level learning rate of 3e-6;
//!   - beyond the paper, the "who is nearer" trash features
//!     ([`crate::envs::trash::features::Contest`], `low.contest`): each trash entry says whether
//!     another robot with room is nearer to it, and the entries are sorted uncontested first,
//!     so a robot's "nearest trash" is one no other robot is closer to. Both levels and the
//!     trigger see them (they share the low level's features). It is the allocation the
//!     scripted team gets from its matching, read from the robot's own observation, with the
//!     decision still the learned levels';
//!   - an option, off by default: the low level trains on trash spawned in a wider block
//!     (`low.train_spawn`); it fixes layouts with trash in the corners but collides more on the
//!     env's own layouts (RECIPE.md, run `wide`).

pub mod deploy;
pub mod evaluate;
pub mod fast_mlp;
pub mod high;
pub mod low;
pub mod mix;
pub mod nets;
pub mod pipeline;
pub mod team;

/// Run-folder names of the three stages inside a pipeline folder.
pub const LOW_DIR: &str = "low";
pub const HIGH_DIR: &str = "high";
pub const MIX_DIR: &str = "mix";
