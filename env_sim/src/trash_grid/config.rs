//! [`TrashGridConfig`]: every number of SPEC §2.1's table, with the table's values as defaults,
//! and the checks that turn a nonsensical configuration into [`EnvError::InvalidConfig`].

use serde::{Deserialize, Serialize};

use crate::api::EnvError;

/// Largest grid side the fixed-size cell arrays hold (cells are indexed `row * 16 + col`).
pub const MAX_SIDE: usize = 16;
/// Number of cells of the fixed-size grid arrays.
pub const MAX_CELLS: usize = MAX_SIDE * MAX_SIDE;
/// Most agents a Trash-Grid can have.
pub const MAX_AGENTS: usize = 16;
/// Most trash items (small + big) a Trash-Grid can have.
pub const MAX_TRASH: usize = 32;
/// Most station cells a Trash-Grid can have.
pub const MAX_STATION_CELLS: usize = 64;

/// Configuration of a Trash-Grid. `Default` is SPEC §2.1's table (the paper's setting).
///
/// Ranges are inclusive `[first, last]` pairs. In JSON/YAML every field is optional (missing
/// fields take the default) and unknown fields are refused.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrashGridConfig {
    /// Grid height (rows; row 0 at the top). SPEC: 10. At most [`MAX_SIDE`].
    pub rows: u8,
    /// Grid width (columns). SPEC: 10. At most [`MAX_SIDE`].
    pub cols: u8,
    /// Start cell and heading `[row, col, dir]` of each agent; their number is N. SPEC: (0,0),
    /// (0,2), (0,4) facing south (dir 1; the paper's "oriented downwards"). At most [`MAX_AGENTS`].
    pub agent_starts: Vec<[u8; 3]>,
    /// K1, the number of small trash. SPEC: 5.
    pub n_small: u8,
    /// K2, the number of big trash. SPEC: 5. K1 + K2 is at most [`MAX_TRASH`] and at least 1.
    pub n_big: u8,
    /// Rows where seeded layouts place trash, `[first, last]`. SPEC: 3..=7.
    pub spawn_rows: [u8; 2],
    /// Columns where seeded layouts place trash, `[first, last]`. SPEC: 0..=8.
    pub spawn_cols: [u8; 2],
    /// Rows of the recycling station block, `[first, last]`. SPEC: 8..=9.
    pub station_rows: [u8; 2],
    /// Columns of the recycling station block, `[first, last]`. SPEC: 6..=9.
    pub station_cols: [u8; 2],
    /// Most trash an agent carries. SPEC/paper: 3.
    pub capacity: u8,
    /// R, the delivery reward per trash before discounting. SPEC/paper: 1.
    pub delivery_reward: f32,
    /// beta, the time discount of the delivery reward `load * R * (1 - beta * t / T)`. SPEC: 0.5.
    pub delivery_beta: f32,
    /// Added to the reward of the agent that walks into an agent or trash. SPEC: -0.1.
    pub collision_reward: f32,
    /// Added to every agent's reward on every step. SPEC: -0.01.
    pub step_reward: f32,
    /// T, the truncation horizon of seeded episodes (a JSON layout brings its own). SPEC: 128.
    pub max_steps: u32,
}

impl Default for TrashGridConfig {
    fn default() -> Self {
        Self {
            rows: 10,
            cols: 10,
            agent_starts: vec![[0, 0, 1], [0, 2, 1], [0, 4, 1]],
            n_small: 5,
            n_big: 5,
            spawn_rows: [3, 7],
            spawn_cols: [0, 8],
            station_rows: [8, 9],
            station_cols: [6, 9],
            capacity: 3,
            delivery_reward: 1.0,
            delivery_beta: 0.5,
            collision_reward: -0.1,
            step_reward: -0.01,
            max_steps: 128,
        }
    }
}

impl TrashGridConfig {
    /// N, the number of agents.
    pub fn n_agents(&self) -> usize {
        self.agent_starts.len()
    }

    /// K1 + K2, the number of trash slots.
    pub fn n_trash(&self) -> usize {
        usize::from(self.n_small) + usize::from(self.n_big)
    }

    /// Number of station cells (8 by default).
    pub fn n_station_cells(&self) -> usize {
        let rows = usize::from(self.station_rows[1].saturating_sub(self.station_rows[0])) + 1;
        let cols = usize::from(self.station_cols[1].saturating_sub(self.station_cols[0])) + 1;
        rows * cols
    }

    /// Length of one agent's observation: `N * 4 + (K1 + K2) * 3 + station_cells * 2` (58).
    pub fn observation_dim(&self) -> usize {
        self.n_agents() * 4 + self.n_trash() * 3 + self.n_station_cells() * 2
    }

    /// Length of the global state: `rows * cols + N * 2` (106).
    pub fn state_dim(&self) -> usize {
        usize::from(self.rows) * usize::from(self.cols) + self.n_agents() * 2
    }

    /// Whether `(row, col)` is a station cell.
    pub fn is_station(&self, row: u8, col: u8) -> bool {
        (self.station_rows[0]..=self.station_rows[1]).contains(&row)
            && (self.station_cols[0]..=self.station_cols[1]).contains(&col)
    }

    /// Cells where seeded layouts may put trash, in row-major order: the spawn block minus
    /// station cells and agent start cells.
    pub fn spawn_cells(&self) -> impl Iterator<Item = (u8, u8)> + '_ {
        (self.spawn_rows[0]..=self.spawn_rows[1])
            .flat_map(move |r| (self.spawn_cols[0]..=self.spawn_cols[1]).map(move |c| (r, c)))
            .filter(move |&(r, c)| {
                !self.is_station(r, c) && !self.agent_starts.iter().any(|a| a[0] == r && a[1] == c)
            })
    }

    /// Checks the configuration; the error names the field and what is wrong with it.
    pub fn validate(&self) -> Result<(), EnvError> {
        let bad = |msg: String| Err(EnvError::InvalidConfig(msg));
        let side = MAX_SIDE as u8;
        if self.rows == 0 || self.rows > side || self.cols == 0 || self.cols > side {
            return bad(format!(
                "grid is {}x{}; rows and cols must be in 1..={MAX_SIDE}",
                self.rows, self.cols
            ));
        }
        if self.agent_starts.is_empty() || self.agent_starts.len() > MAX_AGENTS {
            return bad(format!(
                "agent_starts has {} entries; there must be 1..={MAX_AGENTS} agents",
                self.agent_starts.len()
            ));
        }
        for (i, &[r, c, d]) in self.agent_starts.iter().enumerate() {
            if r >= self.rows || c >= self.cols {
                return bad(format!(
                    "agent_starts[{i}] = ({r},{c}) is off the {}x{} grid",
                    self.rows, self.cols
                ));
            }
            if d > 3 {
                return bad(format!(
                    "agent_starts[{i}] has direction {d}; directions are 0 east, 1 south, 2 west, 3 north"
                ));
            }
            if let Some(j) = self.agent_starts[..i]
                .iter()
                .position(|a| a[0] == r && a[1] == c)
            {
                return bad(format!(
                    "agent_starts[{i}] and agent_starts[{j}] are both at ({r},{c})"
                ));
            }
        }
        if self.n_trash() == 0 || self.n_trash() > MAX_TRASH {
            return bad(format!(
                "n_small + n_big = {}; it must be in 1..={MAX_TRASH}",
                self.n_trash()
            ));
        }
        for (name, range, limit) in [
            ("spawn_rows", self.spawn_rows, self.rows),
            ("spawn_cols", self.spawn_cols, self.cols),
            ("station_rows", self.station_rows, self.rows),
            ("station_cols", self.station_cols, self.cols),
        ] {
            if range[0] > range[1] || range[1] >= limit {
                return bad(format!(
                    "{name} = [{}, {}] must be a non-empty range [first, last] inside 0..{limit}",
                    range[0], range[1]
                ));
            }
        }
        if self.n_station_cells() > MAX_STATION_CELLS {
            return bad(format!(
                "the station has {} cells; at most {MAX_STATION_CELLS} are supported",
                self.n_station_cells()
            ));
        }
        let free = self.spawn_cells().count();
        if free < self.n_trash() {
            return bad(format!(
                "the spawn block has {free} free cells (outside the station and the agents' start \
                 cells) but {} trash must be placed",
                self.n_trash()
            ));
        }
        if self.capacity == 0 {
            return bad("capacity must be at least 1".into());
        }
        for (name, v) in [
            ("delivery_reward", self.delivery_reward),
            ("delivery_beta", self.delivery_beta),
            ("collision_reward", self.collision_reward),
            ("step_reward", self.step_reward),
        ] {
            if !v.is_finite() {
                return bad(format!("{name} = {v} is not a finite number"));
            }
        }
        if self.max_steps == 0 {
            return bad("max_steps must be at least 1".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_spec_table() {
        let c = TrashGridConfig::default();
        c.validate().unwrap();
        assert_eq!((c.rows, c.cols), (10, 10));
        assert_eq!(c.n_agents(), 3);
        assert_eq!(c.agent_starts, vec![[0, 0, 1], [0, 2, 1], [0, 4, 1]]);
        assert_eq!((c.n_small, c.n_big), (5, 5));
        assert_eq!(c.n_station_cells(), 8);
        assert_eq!(c.observation_dim(), 58);
        assert_eq!(c.state_dim(), 106);
        assert_eq!(c.spawn_cells().count(), 45);
        assert_eq!(c.capacity, 3);
        assert_eq!(c.max_steps, 128);
        assert_eq!(
            (
                c.delivery_reward,
                c.delivery_beta,
                c.collision_reward,
                c.step_reward
            ),
            (1.0, 0.5, -0.1, -0.01)
        );
        let station: Vec<_> = (0..10)
            .flat_map(|r| (0..10).map(move |c| (r, c)))
            .filter(|&(r, col)| c.is_station(r, col))
            .collect();
        assert_eq!(
            station,
            vec![
                (8, 6),
                (8, 7),
                (8, 8),
                (8, 9),
                (9, 6),
                (9, 7),
                (9, 8),
                (9, 9)
            ]
        );
    }

    #[test]
    fn bad_configs_are_refused_with_the_field_named() {
        let cases: Vec<(TrashGridConfig, &str)> = vec![
            (
                TrashGridConfig {
                    rows: 17,
                    ..Default::default()
                },
                "rows and cols",
            ),
            (
                TrashGridConfig {
                    agent_starts: vec![],
                    ..Default::default()
                },
                "agent_starts",
            ),
            (
                TrashGridConfig {
                    agent_starts: vec![[0, 0, 1], [0, 0, 2]],
                    ..Default::default()
                },
                "both at (0,0)",
            ),
            (
                TrashGridConfig {
                    agent_starts: vec![[0, 0, 4]],
                    ..Default::default()
                },
                "direction 4",
            ),
            (
                TrashGridConfig {
                    agent_starts: vec![[10, 0, 1]],
                    ..Default::default()
                },
                "off the",
            ),
            (
                TrashGridConfig {
                    n_small: 0,
                    n_big: 0,
                    ..Default::default()
                },
                "n_small + n_big",
            ),
            (
                TrashGridConfig {
                    n_small: 40,
                    ..Default::default()
                },
                "n_small + n_big",
            ),
            (
                TrashGridConfig {
                    spawn_rows: [3, 3],
                    ..Default::default()
                },
                "has 9 free cells",
            ),
            (
                TrashGridConfig {
                    station_rows: [9, 8],
                    ..Default::default()
                },
                "station_rows",
            ),
            (
                TrashGridConfig {
                    spawn_cols: [0, 10],
                    ..Default::default()
                },
                "spawn_cols",
            ),
            (
                TrashGridConfig {
                    capacity: 0,
                    ..Default::default()
                },
                "capacity",
            ),
            (
                TrashGridConfig {
                    step_reward: f32::NAN,
                    ..Default::default()
                },
                "step_reward",
            ),
            (
                TrashGridConfig {
                    max_steps: 0,
                    ..Default::default()
                },
                "max_steps",
            ),
        ];
        for (config, needle) in cases {
            match config.validate() {
                Err(EnvError::InvalidConfig(msg)) => {
                    assert!(msg.contains(needle), "{msg:?} should mention {needle:?}")
                }
                other => panic!("{config:?} gave {other:?}"),
            }
        }
    }

    #[test]
    fn config_json_refuses_unknown_fields_and_fills_defaults() {
        let c: TrashGridConfig = serde_json::from_str(r#"{"max_steps": 64}"#).unwrap();
        assert_eq!(
            c,
            TrashGridConfig {
                max_steps: 64,
                ..Default::default()
            }
        );
        let err = serde_json::from_str::<TrashGridConfig>(r#"{"max_step": 64}"#).unwrap_err();
        assert!(err.to_string().contains("unknown field"), "{err}");
    }
}
