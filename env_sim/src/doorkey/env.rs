//! The DoorKey environment: grid state, MiniGrid's `step`, and the `ParallelEnv` implementation
//! (see the table in the module docs of [`crate::doorkey`]).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::layout::generate_with;
use super::view::{egocentric_image, Image, VIEW_SIZE};
use super::{
    action, can_overlap, can_pickup, door_state, object, subgoal, Cell, DoorKeyConfig,
    DoorKeyLayout, BLUE_BOX, DIR_TO_VEC, EMPTY, LOCKED_YELLOW_DOOR, MAX_SIZE, WALL, YELLOW_KEY,
};
use crate::{Action, EnvError, EnvSpec, ParallelEnv, Status, StepInfo};

/// Length of the trainer's observation: the flattened 7x7x3 image plus the direction.
pub const OBSERVATION_DIM: usize = VIEW_SIZE * VIEW_SIZE * 3 + 1;

/// What happened at one step (all false / 0 on a step where nothing changed but the pose).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct DoorKeyInfo {
    /// The agent picked up the key.
    pub picked_key: bool,
    /// The agent picked up the box (MiniGrid's `Box.can_pickup()`).
    pub picked_box: bool,
    /// The agent dropped what it carried onto the cell ahead.
    pub dropped: bool,
    /// The locked door was opened with the key.
    pub unlocked_door: bool,
    /// The door became open (unlocked, or a closed door reopened).
    pub opened_door: bool,
    /// An open door was closed.
    pub closed_door: bool,
    /// The agent toggled the box: success, the episode ends.
    pub toggled_box: bool,
    /// A forward that did not move (the cell ahead is not free).
    pub blocked: bool,
    /// Subgoal bits: 0 PickupKey, 1 OpenDoor, 2 ToggleBox.
    pub achieved: u8,
}

impl StepInfo for DoorKeyInfo {
    fn achieved(&self) -> u8 {
        self.achieved
    }
}

/// MiniGrid's DoorKey with the box target, one agent. Fixed-size arrays, nothing allocated after
/// construction.
#[derive(Debug, Clone)]
pub struct DoorKey {
    config: DoorKeyConfig,
    size: i32,
    /// `cells[y * size + x]`, MiniGrid encodings, `[1, 0, 0]` for `None`.
    cells: [Cell; MAX_SIZE * MAX_SIZE],
    agent: [i32; 2],
    dir: u8,
    carrying: Option<Cell>,
    step_count: u32,
    over: bool,
    layout: DoorKeyLayout,
}

impl DoorKey {
    /// A DoorKey at the layout of seed 0 (call `reset_in_place` or `reset_with_layout` next).
    pub fn new(config: DoorKeyConfig) -> Result<Self, EnvError> {
        config.validate()?;
        let layout = DoorKeyLayout::generate(0, &config)?;
        let mut env = Self {
            config,
            size: config.size as i32,
            cells: [EMPTY; MAX_SIZE * MAX_SIZE],
            agent: [1, 1],
            dir: 0,
            carrying: None,
            step_count: 0,
            over: false,
            layout,
        };
        env.load(&layout);
        Ok(env)
    }

    /// Starts an episode at an explicit layout (validated against the configuration).
    pub fn reset_with_layout(&mut self, layout: &DoorKeyLayout) -> Result<(), EnvError> {
        layout.validate(&self.config)?;
        self.load(layout);
        Ok(())
    }

    fn load(&mut self, layout: &DoorKeyLayout) {
        let size = self.size;
        for y in 0..size {
            for x in 0..size {
                let border = x == 0 || y == 0 || x == size - 1 || y == size - 1;
                let cell = if border || x == layout.wall_x {
                    WALL
                } else {
                    EMPTY
                };
                self.cells[(y * size + x) as usize] = cell;
            }
        }
        self.set(layout.wall_x, layout.door_y, LOCKED_YELLOW_DOOR);
        self.set(layout.key[0], layout.key[1], YELLOW_KEY);
        self.set(layout.box_pos[0], layout.box_pos[1], BLUE_BOX);
        self.agent = layout.agent;
        self.dir = layout.agent_dir as u8;
        self.carrying = None;
        self.step_count = 0;
        self.over = false;
        self.layout = *layout;
    }

    pub fn config(&self) -> &DoorKeyConfig {
        &self.config
    }

    /// The layout the current episode started from.
    pub fn layout(&self) -> &DoorKeyLayout {
        &self.layout
    }

    /// The grid cell at `[x, y]`; a wall outside the grid (as MiniGrid's `Grid.slice`).
    #[inline]
    pub fn cell(&self, x: i32, y: i32) -> Cell {
        if x < 0 || y < 0 || x >= self.size || y >= self.size {
            WALL
        } else {
            self.cells[(y * self.size + x) as usize]
        }
    }

    #[inline]
    fn set(&mut self, x: i32, y: i32, cell: Cell) {
        if x >= 0 && y >= 0 && x < self.size && y < self.size {
            self.cells[(y * self.size + x) as usize] = cell;
        }
    }

    /// Grid side including the outer wall.
    pub fn size(&self) -> i32 {
        self.size
    }

    /// The agent's `[x, y]`.
    pub fn agent_pos(&self) -> [i32; 2] {
        self.agent
    }

    /// MiniGrid's `agent_dir` / `obs["direction"]`.
    pub fn direction(&self) -> u8 {
        self.dir
    }

    /// The carried object's encoding, if any.
    pub fn carrying(&self) -> Option<Cell> {
        self.carrying
    }

    /// Whether the episode ended (terminated or truncated).
    pub fn is_over(&self) -> bool {
        self.over
    }

    /// MiniGrid's `front_pos`.
    pub fn front_pos(&self) -> [i32; 2] {
        let [dx, dy] = DIR_TO_VEC[self.dir as usize];
        [self.agent[0] + dx, self.agent[1] + dy]
    }

    /// `obs["image"]`, indexed `[x][y][channel]`.
    #[inline]
    pub fn image(&self) -> Image {
        egocentric_image(|x, y| self.cell(x, y), self.agent, self.dir, self.carrying)
    }

    /// One step of MiniGrid's `MiniGridEnv.step` with the box target; returns the reward, whether
    /// the episode ended, and what happened.
    pub fn step_action(&mut self, act: Action) -> Result<(f32, Status, DoorKeyInfo), EnvError> {
        if act as usize >= action::COUNT {
            return Err(EnvError::InvalidAction {
                agent: 0,
                action: act,
                n_actions: action::COUNT,
            });
        }
        if self.over {
            return Err(EnvError::EpisodeOver);
        }
        self.step_count += 1;
        let mut info = DoorKeyInfo::default();
        let mut reward = 0.0f32;
        let mut terminated = false;
        let [fx, fy] = self.front_pos();
        let fwd = self.cell(fx, fy);
        match act {
            action::LEFT => self.dir = (self.dir + 3) % 4,
            action::RIGHT => self.dir = (self.dir + 1) % 4,
            action::FORWARD => {
                if can_overlap(fwd) {
                    self.agent = [fx, fy];
                } else {
                    info.blocked = true;
                }
            }
            // Pickup only with empty hands, of a key or a box (or ball); otherwise nothing.
            action::PICKUP if can_pickup(fwd) && self.carrying.is_none() => {
                self.carrying = Some(fwd);
                self.set(fx, fy, EMPTY);
                info.picked_key = fwd[0] == object::KEY;
                info.picked_box = fwd[0] == object::BOX;
                if info.picked_key {
                    info.achieved |= 1 << subgoal::PICKUP_KEY;
                }
            }
            action::DROP => {
                if let (true, Some(obj)) = (fwd == EMPTY, self.carrying) {
                    self.set(fx, fy, obj);
                    self.carrying = None;
                    info.dropped = true;
                }
            }
            action::TOGGLE => match fwd[0] {
                object::DOOR => {
                    let [_, color, state] = fwd;
                    let new_state = match state {
                        // Door.toggle: only a carried key of the door's colour unlocks it.
                        door_state::LOCKED => match self.carrying {
                            Some([object::KEY, key_color, _]) if key_color == color => {
                                info.unlocked_door = true;
                                door_state::OPEN
                            }
                            _ => door_state::LOCKED,
                        },
                        door_state::OPEN => door_state::CLOSED,
                        _ => door_state::OPEN,
                    };
                    info.opened_door = new_state == door_state::OPEN;
                    info.closed_door = new_state == door_state::CLOSED;
                    if info.opened_door {
                        info.achieved |= 1 << subgoal::OPEN_DOOR;
                    }
                    self.set(fx, fy, [object::DOOR, color, new_state]);
                }
                object::BOX => {
                    // Box.toggle replaces the box by its contents (nothing); here it is also the
                    // target: success.
                    self.set(fx, fy, EMPTY);
                    info.toggled_box = true;
                    info.achieved |= 1 << subgoal::TOGGLE_BOX;
                    terminated = true;
                    let t = f64::from(self.step_count);
                    let horizon = f64::from(self.config.max_steps);
                    reward = (1.0 - 0.5 * t / horizon) as f32;
                }
                _ => {}
            },
            // `done` does nothing (MiniGrid: "not used by default") but counts a step; so do a
            // pickup that finds nothing to pick up and a toggle of a wall, key or empty cell.
            _ => {}
        }
        let truncated = self.step_count >= self.config.max_steps;
        self.over = terminated || truncated;
        Ok((
            reward,
            Status {
                terminated,
                truncated,
            },
            info,
        ))
    }
}

impl ParallelEnv for DoorKey {
    type Info = DoorKeyInfo;

    fn spec(&self) -> EnvSpec {
        EnvSpec {
            n_agents: 1,
            observation_dim: OBSERVATION_DIM,
            n_actions: action::COUNT,
            state_dim: self.config.size * self.config.size * 3 + 3,
            n_subgoals: subgoal::COUNT,
            max_steps: self.config.max_steps,
        }
    }

    fn reset_in_place(&mut self, seed: u64) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let layout = generate_with(&mut rng, &self.config);
        self.load(&layout);
    }

    fn step_in_place(
        &mut self,
        actions: &[Action],
        rewards: &mut [f32],
        infos: &mut [DoorKeyInfo],
    ) -> Result<Status, EnvError> {
        if actions.len() != 1 {
            return Err(EnvError::WrongActionCount {
                expected: 1,
                got: actions.len(),
            });
        }
        let (reward, status, info) = self.step_action(actions[0])?;
        if let Some(r) = rewards.first_mut() {
            *r = reward;
        }
        if let Some(i) = infos.first_mut() {
            *i = info;
        }
        Ok(status)
    }

    /// `[0..147)` the image as `(x * 7 + y) * 3 + c`, `[147]` the direction.
    fn write_observation(&self, _agent: usize, out: &mut [f32]) {
        let image = self.image();
        for (o, v) in out.iter_mut().zip(image.iter().flatten().flatten()) {
            *o = f32::from(*v);
        }
        if let Some(d) = out.get_mut(OBSERVATION_DIM - 1) {
            *d = f32::from(self.dir);
        }
    }

    /// The full grid `(x * size + y) * 3 + c` with the agent as `[10, 0, dir]`, then the carried
    /// object (`[1, 0, 0]` for nothing).
    fn write_state(&self, out: &mut [f32]) {
        let size = self.size;
        let mut values = (0..size)
            .flat_map(|x| (0..size).map(move |y| (x, y)))
            .flat_map(|(x, y)| {
                if [x, y] == self.agent {
                    [object::AGENT, super::color::RED, self.dir]
                } else {
                    self.cell(x, y)
                }
            })
            .chain(self.carrying.unwrap_or(EMPTY));
        for o in out.iter_mut() {
            match values.next() {
                Some(v) => *o = f32::from(v),
                None => break,
            }
        }
    }

    /// MiniGrid accepts every action in every state: all true.
    fn write_action_mask(&self, _agent: usize, out: &mut [bool]) {
        out.fill(true);
    }

    fn step_count(&self) -> u32 {
        self.step_count
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blue_box_encoding_is_the_papers() {
        assert_eq!(BLUE_BOX, [7, 2, 0]);
        assert_eq!(YELLOW_KEY, [5, 4, 0]);
        assert_eq!(LOCKED_YELLOW_DOOR, [4, 4, 2]);
    }
}
