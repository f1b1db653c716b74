//! Trash-Grid (SPEC §2.1; the paper's section "Trash-Grid"): N robots collect small and big
//! trash on a 10 x 10 grid and deliver it to a recycling station in the bottom-right corner.
//!
//! | item | value (defaults of [`TrashGridConfig`]) |
//! |---|---|
//! | agents | N = 3, starting at (0,0), (0,2), (0,4) facing south; they act one after another in id order within a step |
//! | actions | 6: 0 Forward, 1 Left, 2 Right, 3 Pickup, 4 Putdown, 5 Split |
//! | directions | 0 east (+col), 1 south (+row), 2 west, 3 north; Left = (d+3)%4, Right = (d+1)%4 |
//! | observation | 58 f32 per agent: `[0..4)` self (row, col, load, dir); `[4..12)` each other agent in id order (drow, dcol, load, dir); `[12..42)` each trash slot (drow, dcol, type: 1 small, 2 big, 0 gone -> (0,0,0)); `[42..58)` each station cell in row-major order (drow, dcol). Relative = other minus self. Raw integers. |
//! | state | 106 f32: 10 x 10 cell codes row-major (0 empty, 1 agent, 2 small or split piece, 3 big, 4 empty station cell), then per agent (load, dir) |
//! | rewards | individual; every agent every step -0.01; the agent that walks into an agent or trash -0.1; delivering `load * R * (1 - beta * t / T)` with R = 1, beta = 0.5, t the 1-based step index; the global reward is the sum ([`global_reward`]) |
//! | termination | terminated when all K1 + K2 = 10 trash are delivered (also at t == T); otherwise truncated at t == T = 128 |
//! | infos | [`TrashInfo`]: events and the achieved-subgoal bitmask (0 FindTrash, 1 PickupSTrash, 2 PickupBTrash, 3 PutTrash) |
//!
//! Also here: [`layout`] (JSON layouts, validation, seeded generation), [`render`] (ASCII and
//! PNG pictures) and [`scripted`] (a hand-written reference team, the yardstick for learned
//! policies: clears all 10 trash in about 31.6 steps).
//!
//! Decisions where SPEC leaves room (a user's reading, written down):
//! - A new [`TrashGrid`] holds the layout of seed 0 but must be reset before it can be stepped
//!   (stepping first gives [`EnvError::EpisodeOver`](crate::EnvError::EpisodeOver)), as in
//!   Gymnasium/PettingZoo.
//! - A joint action is checked as a whole before anything moves: a wrong count, an action
//!   outside 0..6, or a step after the end is refused and the environment is unchanged.
//! - A layout's `max_steps` is the T of the episode it starts (truncation and the delivery
//!   discount); [`TrashGrid::max_steps`] reports it. `spec().max_steps` stays the configured T
//!   that seeded resets use.
//! - Rewards are computed in f32 exactly as `step_reward + collision_reward` (collision) or
//!   `step_reward + (load as f32 * R) * (1.0 - beta * t as f32 / T as f32)` (delivery).
//! - A carried or delivered slot remembers the cell where it was picked up
//!   ([`TrashSlot::row`]/[`TrashSlot::col`]); observations still read it as (0, 0, 0).
//! - Seeded layouts: see [`layout`] for the exact, platform-independent procedure.
//! - The grid, agent and trash counts are configurable up to [`MAX_SIDE`] x [`MAX_SIDE`],
//!   [`MAX_AGENTS`] agents and [`MAX_TRASH`] trash; the station is any rectangle of at most
//!   [`MAX_STATION_CELLS`] cells.

mod config;
mod env;
pub mod layout;
pub mod render;
#[cfg(test)]
mod rules_tests;
pub mod scripted;

pub use config::{TrashGridConfig, MAX_AGENTS, MAX_CELLS, MAX_SIDE, MAX_STATION_CELLS, MAX_TRASH};
pub use env::{AgentState, Cell, TrashGrid, TrashSlot, TrashState};
pub use layout::{AgentPlacement, TrashKind, TrashLayout, TrashPlacement};
pub use scripted::ScriptedTeam;

use serde::Serialize;

use crate::api::{Action, StepInfo};

/// Action 0: move one cell ahead if it is inside the grid and free.
pub const FORWARD: Action = 0;
/// Action 1: turn left, `dir = (dir + 3) % 4`.
pub const LEFT: Action = 1;
/// Action 2: turn right, `dir = (dir + 1) % 4`.
pub const RIGHT: Action = 2;
/// Action 3: pick up the small trash ahead if load < capacity.
pub const PICKUP: Action = 3;
/// Action 4: deliver everything carried, only on a station cell.
pub const PUTDOWN: Action = 4;
/// Action 5: split the big trash ahead into one small trash (a split piece).
pub const SPLIT: Action = 5;
/// Number of actions.
pub const N_ACTIONS: usize = 6;
/// Action names in index order.
pub const ACTION_NAMES: [&str; N_ACTIONS] =
    ["Forward", "Left", "Right", "Pickup", "Putdown", "Split"];

/// Direction 0: +col.
pub const EAST: u8 = 0;
/// Direction 1: +row (down on the screen).
pub const SOUTH: u8 = 1;
/// Direction 2: -col.
pub const WEST: u8 = 2;
/// Direction 3: -row.
pub const NORTH: u8 = 3;

/// Subgoal 0: the cell ahead holds trash after the agent's own action.
pub const FIND_TRASH: u8 = 0;
/// Subgoal 1: picked up a small trash that was never big.
pub const PICKUP_S_TRASH: u8 = 1;
/// Subgoal 2: picked up a split piece.
pub const PICKUP_B_TRASH: u8 = 2;
/// Subgoal 3: delivered at least one trash.
pub const PUT_TRASH: u8 = 3;
/// Number of subgoals of the task tree.
pub const N_SUBGOALS: usize = 4;
/// Subgoal names in index order.
pub const SUBGOAL_NAMES: [&str; N_SUBGOALS] =
    ["FindTrash", "PickupSTrash", "PickupBTrash", "PutTrash"];

/// What happened to one agent in one step.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct TrashInfo {
    /// Picked up a small trash that was never big.
    pub picked_small: bool,
    /// Picked up a split piece (a small trash that was big).
    pub picked_split_piece: bool,
    /// Split a big trash.
    pub split: bool,
    /// Number of trash delivered (0 unless a Putdown in the station with load > 0).
    pub delivered: u8,
    /// Walked into an agent or a trash (paid the collision penalty).
    pub collided: bool,
    /// Faces trash (small or big) after its own action.
    pub facing_trash: bool,
    /// Bit `g` set when subgoal `g` was achieved this step (see [`FIND_TRASH`] etc.).
    pub achieved: u8,
}

impl StepInfo for TrashInfo {
    fn achieved(&self) -> u8 {
        self.achieved
    }
}

/// The global (team) reward: the sum of the individual rewards, added in agent-id order.
pub fn global_reward(rewards: &[f32]) -> f32 {
    rewards.iter().sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn action_and_subgoal_indices_are_the_papers_order() {
        assert_eq!(
            [FORWARD, LEFT, RIGHT, PICKUP, PUTDOWN, SPLIT],
            [0, 1, 2, 3, 4, 5]
        );
        assert_eq!(ACTION_NAMES[usize::from(SPLIT)], "Split");
        assert_eq!(
            [FIND_TRASH, PICKUP_S_TRASH, PICKUP_B_TRASH, PUT_TRASH],
            [0, 1, 2, 3]
        );
        assert_eq!(SUBGOAL_NAMES[usize::from(PICKUP_B_TRASH)], "PickupBTrash");
        assert_eq!([EAST, SOUTH, WEST, NORTH], [0, 1, 2, 3]);
    }

    #[test]
    fn global_reward_is_the_sum() {
        assert_eq!(global_reward(&[-0.01, -0.11, 0.5]), -0.01f32 + -0.11 + 0.5);
        let info = TrashInfo {
            achieved: 0b1010,
            ..Default::default()
        };
        assert_eq!(info.achieved(), 0b1010);
    }
}
