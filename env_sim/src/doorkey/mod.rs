//! DoorKey-8x8 with a box as the target (SPEC §2.2, paper section "Mini-Grid"), MiniGrid-exact.
//!
//! | item | value |
//! |---|---|
//! | agents | 1 |
//! | grid | `size` x `size` (8) including the outer wall; positions are MiniGrid's `[x, y]`, x = column, y = row, y = 0 at the top |
//! | layout | a vertical wall at column `wall_x`, a locked yellow door in it at row `door_y`, a yellow key and the agent (random direction) in the left room, a blue box in the left room with probability 0.2, else in the right room |
//! | actions | MiniGrid's: 0 left, 1 right, 2 forward, 3 pickup, 4 drop, 5 toggle, 6 done |
//! | observation (148 f32) | `[0..147)`: the 7x7x3 egocentric image flattened in MiniGrid's `obs["image"][x][y][c]` order, index `(x * 7 + y) * 3 + c`, raw integers; `[147]`: `obs["direction"]` (0 east, 1 south, 2 west, 3 north) |
//! | state (`size*size*3 + 3` = 195 f32) | `[0..size*size*3)`: the full grid as MiniGrid's `grid.encode()` (index `(x * size + y) * 3 + c`) with the agent's cell overwritten by `[10, 0, dir]` as `FullyObsWrapper` does; then the carried object's encoding (`[1, 0, 0]` when the hands are empty) |
//! | action mask | all 7 actions are always valid (MiniGrid accepts every action; the useless ones just count a step) |
//! | reward | toggling the box (facing it): `1 - 0.5 * t / T`, t = step count after this step (1 at the first step), T = `max_steps`; 0 otherwise |
//! | termination | terminated when the box is toggled; truncated when `step_count >= max_steps` (a success on the last step is both) |
//! | subgoals | bit 0 PickupKey (the key is picked up this step), bit 1 OpenDoor (the door becomes open this step: unlocked, or a closed door reopened), bit 2 ToggleBox |
//!
//! The encoding tables, `gen_obs_grid`, `process_vis` and the action semantics are ported from
//! minigrid 3.2.0 (`minigrid/core/constants.py`, `core/grid.py`, `core/world_object.py`,
//! `minigrid_env.py`, `envs/doorkey.py`). Layouts are drawn with the same calls in the same order as
//! `DoorKeyEnv._gen_grid`, but from a ChaCha8 generator instead of numpy's PCG64, so a seed gives a
//! different layout from MiniGrid's for the same seed while the distribution is the same. Unlike
//! MiniGrid's DoorKey there is no green goal square: the box is the target.

mod config;
mod env;
mod layout;
mod render;
mod view;

pub use config::DoorKeyConfig;
pub use env::{DoorKey, DoorKeyInfo, OBSERVATION_DIM};
pub use layout::DoorKeyLayout;
pub use render::{render_ascii, render_png};
pub use view::{Image, VIEW_SIZE};

/// One grid cell or view cell in MiniGrid's encoding: `[OBJECT_IDX, COLOR_IDX, STATE]`.
pub type Cell = [u8; 3];

/// MiniGrid's `OBJECT_TO_IDX`.
pub mod object {
    pub const UNSEEN: u8 = 0;
    pub const EMPTY: u8 = 1;
    pub const WALL: u8 = 2;
    pub const FLOOR: u8 = 3;
    pub const DOOR: u8 = 4;
    pub const KEY: u8 = 5;
    pub const BALL: u8 = 6;
    pub const BOX: u8 = 7;
    pub const GOAL: u8 = 8;
    pub const LAVA: u8 = 9;
    pub const AGENT: u8 = 10;
}

/// MiniGrid's `COLOR_TO_IDX`.
pub mod color {
    pub const RED: u8 = 0;
    pub const GREEN: u8 = 1;
    pub const BLUE: u8 = 2;
    pub const PURPLE: u8 = 3;
    pub const YELLOW: u8 = 4;
    pub const GREY: u8 = 5;
}

/// MiniGrid's `STATE_TO_IDX` (doors only; every other object encodes state 0).
pub mod door_state {
    pub const OPEN: u8 = 0;
    pub const CLOSED: u8 = 1;
    pub const LOCKED: u8 = 2;
}

/// MiniGrid's `DIR_TO_VEC`: 0 east (+x), 1 south (+y), 2 west (-x), 3 north (-y).
pub const DIR_TO_VEC: [[i32; 2]; 4] = [[1, 0], [0, 1], [-1, 0], [0, -1]];

/// MiniGrid's `Actions` enum.
pub mod action {
    pub const LEFT: u8 = 0;
    pub const RIGHT: u8 = 1;
    pub const FORWARD: u8 = 2;
    pub const PICKUP: u8 = 3;
    pub const DROP: u8 = 4;
    pub const TOGGLE: u8 = 5;
    pub const DONE: u8 = 6;
    /// Number of actions.
    pub const COUNT: usize = 7;
}

/// Subgoal ids of the DoorKey task tree (bits of [`crate::StepInfo::achieved`]).
pub mod subgoal {
    pub const PICKUP_KEY: u8 = 0;
    pub const OPEN_DOOR: u8 = 1;
    pub const TOGGLE_BOX: u8 = 2;
    /// Number of subgoals.
    pub const COUNT: usize = 3;
    /// Names in id order.
    pub const NAMES: [&str; COUNT] = ["PickupKey", "OpenDoor", "ToggleBox"];
}

/// An empty cell as MiniGrid encodes `None`: `[1, 0, 0]`.
pub const EMPTY: Cell = [object::EMPTY, 0, 0];
/// A grey wall `[2, 5, 0]` (also what MiniGrid's `slice` puts outside the grid).
pub const WALL: Cell = [object::WALL, color::GREY, 0];
/// The yellow key `[5, 4, 0]`.
pub const YELLOW_KEY: Cell = [object::KEY, color::YELLOW, 0];
/// The blue box target `[7, 2, 0]`.
pub const BLUE_BOX: Cell = [object::BOX, color::BLUE, 0];
/// The locked yellow door `[4, 4, 2]`.
pub const LOCKED_YELLOW_DOOR: Cell = [object::DOOR, color::YELLOW, door_state::LOCKED];

/// Largest supported `size` (MiniGrid registers DoorKey 5x5 up to 16x16).
pub const MAX_SIZE: usize = 16;
/// Smallest supported `size` (a wall column needs a room of width 1 on each side).
pub const MIN_SIZE: usize = 5;

/// MiniGrid's `WorldObj.see_behind()` on an encoded cell: walls and closed or locked doors block.
#[inline]
pub fn see_behind(cell: Cell) -> bool {
    match cell[0] {
        object::WALL => false,
        object::DOOR => cell[2] == door_state::OPEN,
        _ => true,
    }
}

/// MiniGrid's `WorldObj.can_overlap()` (empty cells included, as `fwd_cell is None` is).
#[inline]
pub fn can_overlap(cell: Cell) -> bool {
    match cell[0] {
        object::EMPTY | object::FLOOR | object::GOAL | object::LAVA => true,
        object::DOOR => cell[2] == door_state::OPEN,
        _ => false,
    }
}

/// MiniGrid's `WorldObj.can_pickup()`: keys, balls and boxes.
#[inline]
pub fn can_pickup(cell: Cell) -> bool {
    matches!(cell[0], object::KEY | object::BALL | object::BOX)
}

/// The name used for a carried object in replays (`"key"`, `"box"`, `"ball"`).
pub fn object_name(cell: Cell) -> &'static str {
    match cell[0] {
        object::UNSEEN => "unseen",
        object::EMPTY => "empty",
        object::WALL => "wall",
        object::FLOOR => "floor",
        object::DOOR => "door",
        object::KEY => "key",
        object::BALL => "ball",
        object::BOX => "box",
        object::GOAL => "goal",
        object::LAVA => "lava",
        object::AGENT => "agent",
        _ => "unknown",
    }
}
