//! DoorKey layouts: the JSON form (`gmah-env doorkey layout`, `--layout FILE`), its validation,
//! and the seeded generator ported from MiniGrid's `DoorKeyEnv._gen_grid`.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{DoorKeyConfig, MAX_SIZE, MIN_SIZE};
use crate::EnvError;

fn default_max_steps() -> u32 {
    DoorKeyConfig::default().max_steps
}

/// One episode's layout. Positions are MiniGrid's `[x, y]` (x = column, y = row, y = 0 at the top).
///
/// JSON: `{"size":8,"wall_x":X,"door_y":Y,"key":[x,y],"box":[x,y],"agent":[x,y],"agent_dir":D,"max_steps":256}`;
/// unknown keys are refused and a missing `max_steps` means 256.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DoorKeyLayout {
    /// Grid side including the outer wall.
    pub size: i32,
    /// Column of the splitting wall (MiniGrid's `splitIdx`).
    pub wall_x: i32,
    /// Row of the locked yellow door in that wall (MiniGrid's `doorIdx`).
    pub door_y: i32,
    /// The yellow key, in the left room.
    pub key: [i32; 2],
    /// The blue box, in either room.
    #[serde(rename = "box")]
    pub box_pos: [i32; 2],
    /// The agent, in the left room.
    pub agent: [i32; 2],
    /// 0 east, 1 south, 2 west, 3 north.
    pub agent_dir: i32,
    /// Truncation horizon T.
    #[serde(default = "default_max_steps")]
    pub max_steps: u32,
}

impl DoorKeyLayout {
    /// Draws a layout from `seed` (a ChaCha8 generator seeded with it) with `_gen_grid`'s calls
    /// in `_gen_grid`'s order.
    ///
    /// The port of `DoorKeyEnv._gen_grid` (minigrid 3.2.0), with the box added last:
    ///
    /// 1. `splitIdx = _rand_int(2, width - 2)`; the vertical wall at that column;
    /// 2. `place_agent(size=(splitIdx, height))`: rejection sampling of `x = _rand_int(0, splitIdx)`,
    ///    `y = _rand_int(0, height)` until the cell is empty, then `agent_dir = _rand_int(0, 4)`;
    /// 3. `doorIdx = _rand_int(1, height - 2)` (so never the last interior row, as in MiniGrid);
    /// 4. `place_obj(Key, top=(0, 0), size=(splitIdx, height))`: same rejection sampling, also
    ///    refusing the agent's cell;
    /// 5. the box: `rng.gen_bool(box_in_agent_room_prob)` picks the left room, else the right room
    ///    (`top=(splitIdx + 1, 0), size=(width - splitIdx - 1, height)`), then `place_obj` there.
    ///
    /// MiniGrid's green goal at `(width-2, height-2)` is not placed: the box is the target.
    /// numpy's generator cannot be reproduced, so a seed gives a different layout from
    /// MiniGrid's for the same seed; `_rand_int` is rand's unbiased `gen_range`, so every draw has
    /// MiniGrid's distribution.
    pub fn generate(seed: u64, config: &DoorKeyConfig) -> Result<Self, EnvError> {
        config.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        Ok(generate_with(&mut rng, config))
    }

    /// The configuration this layout implies: its size and `max_steps`, the default box
    /// probability (which only matters for seeded layouts). For tools that load a layout file.
    pub fn implied_config(&self) -> Result<DoorKeyConfig, EnvError> {
        if !(MIN_SIZE as i32..=MAX_SIZE as i32).contains(&self.size) {
            return Err(EnvError::InvalidLayout(format!(
                "size {} is outside {MIN_SIZE}..={MAX_SIZE}",
                self.size
            )));
        }
        if self.max_steps == 0 {
            return Err(EnvError::InvalidLayout(
                "max_steps must be at least 1".into(),
            ));
        }
        Ok(DoorKeyConfig {
            size: self.size as usize,
            max_steps: self.max_steps,
            ..DoorKeyConfig::default()
        })
    }

    /// Whether `[x, y]` is inside the left room (columns `1..wall_x`, rows `1..size-1`).
    pub fn in_left_room(&self, p: [i32; 2]) -> bool {
        (1..self.wall_x).contains(&p[0]) && (1..self.size - 1).contains(&p[1])
    }

    /// Whether `[x, y]` is inside the right room (columns `wall_x+1..size-1`, rows `1..size-1`).
    pub fn in_right_room(&self, p: [i32; 2]) -> bool {
        (self.wall_x + 1..self.size - 1).contains(&p[0]) && (1..self.size - 1).contains(&p[1])
    }

    /// Checks the layout on its own and against `config` (same size, same `max_steps`).
    pub fn validate(&self, config: &DoorKeyConfig) -> Result<(), EnvError> {
        let bad = |msg: String| Err(EnvError::InvalidLayout(msg));
        let size = self.size;
        if !(MIN_SIZE as i32..=MAX_SIZE as i32).contains(&size) {
            return bad(format!("size {size} is outside {MIN_SIZE}..={MAX_SIZE}"));
        }
        if size as usize != config.size {
            return bad(format!(
                "size {size} differs from the environment's configured size {}",
                config.size
            ));
        }
        if self.max_steps == 0 {
            return bad("max_steps must be at least 1".into());
        }
        if self.max_steps != config.max_steps {
            return bad(format!(
                "max_steps {} differs from the environment's configured max_steps {}",
                self.max_steps, config.max_steps
            ));
        }
        if !(2..=size - 3).contains(&self.wall_x) {
            return bad(format!(
                "wall_x {} is outside 2..={} (each room needs at least one free column)",
                self.wall_x,
                size - 3
            ));
        }
        if !(1..=size - 2).contains(&self.door_y) {
            return bad(format!(
                "door_y {} is outside 1..={} (the door must be in the wall between the rooms)",
                self.door_y,
                size - 2
            ));
        }
        let left = format!("x in 1..={}, y in 1..={}", self.wall_x - 1, size - 2);
        if !self.in_left_room(self.key) {
            return bad(format!(
                "key {:?} is not in the left room ({left})",
                self.key
            ));
        }
        if !self.in_left_room(self.agent) {
            return bad(format!(
                "agent {:?} is not in the left room ({left})",
                self.agent
            ));
        }
        if !self.in_left_room(self.box_pos) && !self.in_right_room(self.box_pos) {
            return bad(format!(
                "box {:?} is not inside a room (left: {left}; right: x in {}..={}, y in 1..={})",
                self.box_pos,
                self.wall_x + 1,
                size - 2,
                size - 2
            ));
        }
        if self.key == self.agent {
            return bad(format!("key and agent are both at {:?}", self.key));
        }
        if self.box_pos == self.agent {
            return bad(format!("box and agent are both at {:?}", self.agent));
        }
        if self.box_pos == self.key {
            return bad(format!("box and key are both at {:?}", self.key));
        }
        if !(0..4).contains(&self.agent_dir) {
            return bad(format!(
                "agent_dir {} is outside 0..=3 (0 east, 1 south, 2 west, 3 north)",
                self.agent_dir
            ));
        }
        Ok(())
    }
}

/// MiniGrid's `_rand_int(low, high)`: uniform in `low..high` (numpy's exclusive upper bound).
fn rand_int(rng: &mut ChaCha8Rng, low: i32, high: i32) -> i32 {
    rng.gen_range(low..high)
}

/// [`DoorKeyLayout::generate`] on a given generator.
///
/// `config` must be valid ([`DoorKeyConfig::validate`]).
pub(crate) fn generate_with(rng: &mut ChaCha8Rng, config: &DoorKeyConfig) -> DoorKeyLayout {
    let size = config.size as i32;
    let wall_x = rand_int(rng, 2, size - 2);
    // Occupied cells so far: outer wall, splitting wall, agent, key (the door is on the wall).
    let free = |p: [i32; 2], taken: &[[i32; 2]]| {
        p[0] > 0
            && p[0] < size - 1
            && p[1] > 0
            && p[1] < size - 1
            && p[0] != wall_x
            && !taken.contains(&p)
    };
    let place = |rng: &mut ChaCha8Rng, x0: i32, x1: i32, taken: &[[i32; 2]]| loop {
        let p = [rand_int(rng, x0, x1), rand_int(rng, 0, size)];
        if free(p, taken) {
            return p;
        }
    };
    let agent = place(rng, 0, wall_x, &[]);
    let agent_dir = rand_int(rng, 0, 4);
    let door_y = rand_int(rng, 1, size - 2);
    let key = place(rng, 0, wall_x, &[agent]);
    let box_pos = if rng.gen_bool(config.box_in_agent_room_prob) {
        place(rng, 0, wall_x, &[agent, key])
    } else {
        place(rng, wall_x + 1, size, &[agent, key])
    };
    DoorKeyLayout {
        size,
        wall_x,
        door_y,
        key,
        box_pos,
        agent,
        agent_dir,
        max_steps: config.max_steps,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generated_layouts_are_valid_and_cover_the_minigrid_ranges() {
        let config = DoorKeyConfig::default();
        let mut walls = [false; 8];
        let mut doors = [false; 8];
        let mut dirs = [false; 4];
        for seed in 0..2000 {
            let layout = DoorKeyLayout::generate(seed, &config).expect("valid config");
            layout
                .validate(&config)
                .expect("generated layouts are valid");
            walls[layout.wall_x as usize] = true;
            doors[layout.door_y as usize] = true;
            dirs[layout.agent_dir as usize] = true;
        }
        // splitIdx = randint(2, 6) -> 2..=5; doorIdx = randint(1, 6) -> 1..=5.
        assert_eq!(walls, [false, false, true, true, true, true, false, false]);
        assert_eq!(doors, [false, true, true, true, true, true, false, false]);
        assert_eq!(dirs, [true; 4]);
    }

    #[test]
    fn same_seed_same_layout() {
        let config = DoorKeyConfig::default();
        let a = DoorKeyLayout::generate(7, &config).expect("valid config");
        let b = DoorKeyLayout::generate(7, &config).expect("valid config");
        assert_eq!(a, b);
        let c = DoorKeyLayout::generate(8, &config).expect("valid config");
        let d = DoorKeyLayout::generate(9, &config).expect("valid config");
        assert!(
            a != c || a != d,
            "different seeds should not all give one layout"
        );
    }
}
