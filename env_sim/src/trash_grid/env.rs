//! The Trash-Grid simulator itself: fixed-size state (a 16 x 16 array of cell codes, a slot
//! index per cell, fixed arrays of agents and trash slots), resets, the joint step, and the
//! allocation-free state and action-mask writers. One agent's step rules (SPEC §2.1) are in
//! [`rules`], the observation writers in [`observe`].

use super::config::{
    TrashGridConfig, MAX_AGENTS, MAX_CELLS, MAX_SIDE, MAX_STATION_CELLS, MAX_TRASH,
};
use super::layout::{
    generate_into, spawn_candidates, AgentPlacement, TrashKind, TrashLayout, TrashPlacement,
};
use super::{
    TrashInfo, FIND_TRASH, FORWARD, LEFT, N_ACTIONS, N_SUBGOALS, PICKUP, PICKUP_B_TRASH,
    PICKUP_S_TRASH, PUTDOWN, PUT_TRASH, RIGHT, SPLIT,
};
use crate::api::{Action, EnvError, EnvSpec, ParallelEnv, Status};

// Cell codes, exactly the global-state codes of SPEC §2.1.
const EMPTY: u8 = 0;
const AGENT: u8 = 1;
const SMALL: u8 = 2;
const BIG: u8 = 3;
const STATION: u8 = 4;
const NO_SLOT: u8 = u8::MAX;

/// Row and column steps per direction (east, south, west, north); -1 is `u8::MAX` so that
/// `wrapping_add` followed by `< rows` also rejects the cells above row 0 / left of col 0.
const DROW: [u8; 4] = [0, 1, 0, u8::MAX];
/// Longest observation tail (trash slots and station cells).
const TAIL: usize = 3 * MAX_TRASH + 2 * MAX_STATION_CELLS;
/// Width of the blocks the AVX tail writer works in (one AVX register of f32).
const W: usize = 8;
const DCOL: [u8; 4] = [1, 0, u8::MAX, 0];

/// One agent's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AgentState {
    pub row: u8,
    pub col: u8,
    /// 0 east, 1 south, 2 west, 3 north.
    pub dir: u8,
    /// Trash carried, 0..=capacity.
    pub load: u8,
}

impl AgentState {
    /// The cell ahead, if it is inside a `rows` x `cols` grid.
    pub fn ahead(&self, rows: u8, cols: u8) -> Option<(u8, u8)> {
        let d = usize::from(self.dir & 3);
        let r = self.row.wrapping_add(DROW[d]);
        let c = self.col.wrapping_add(DCOL[d]);
        (r < rows && c < cols).then_some((r, c))
    }
}

/// Where a trash item is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TrashState {
    #[default]
    OnGrid,
    /// Picked up and carried by this agent.
    Carried { agent: u8 },
    /// Delivered to the station.
    Delivered,
}

/// One trash slot. A split piece keeps its slot: `kind` becomes Small and `was_big` stays set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrashSlot {
    /// The cell it lies on (for carried/delivered trash: where it was picked up).
    pub row: u8,
    pub col: u8,
    /// What it is now.
    pub kind: TrashKind,
    /// Whether it started big (a split piece, once split).
    pub was_big: bool,
    pub state: TrashState,
}

impl Default for TrashSlot {
    fn default() -> Self {
        Self {
            row: 0,
            col: 0,
            kind: TrashKind::Small,
            was_big: false,
            state: TrashState::OnGrid,
        }
    }
}

/// What occupies a cell (what the renderer and tools read).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cell {
    Empty,
    /// An empty station cell.
    Station,
    Agent(u8),
    /// Small trash (or a split piece) of this slot.
    Small(u8),
    Big(u8),
    /// Outside the grid.
    Wall,
}

/// The Trash-Grid environment. See the [module docs](super) for the rules and layouts.
#[derive(Debug, Clone)]
pub struct TrashGrid {
    config: TrashGridConfig,
    spec: EnvSpec,
    rows: u8,
    cols: u8,
    n_agents: usize,
    n_trash: usize,
    capacity: u8,
    /// Station block: first row, last row, first col, last col.
    station: [u8; 4],
    delivery_reward: f32,
    delivery_beta: f32,
    collision_reward: f32,
    step_reward: f32,
    /// Cell codes of the empty grid (station cells 4).
    base_grid: [u8; MAX_CELLS],
    candidates: [u8; MAX_CELLS],
    n_candidates: usize,

    // The episode's starting layout.
    start_agents: [AgentPlacement; MAX_AGENTS],
    start_trash: [TrashPlacement; MAX_TRASH],
    max_steps: u32,

    // The running episode.
    grid: [u8; MAX_CELLS],
    slot_at: [u8; MAX_CELLS],
    agents: [AgentState; MAX_AGENTS],
    trash: [TrashSlot; MAX_TRASH],
    step: u32,
    delivered: u8,
    status: Status,
    started: bool,

    // The observation's tail (trash slots, then station cells) kept ready to write:
    // `tail_abs - tail_row * self.row - tail_col * self.col` is an agent's tail, so writing it
    // is one branch-free, vectorisable loop. `tail_abs` holds absolute (row, col, type) per
    // slot ((0, 0, 0) once gone) and (row, col) per station cell; `tail_row` / `tail_col` are 1
    // where an entry is a row / column to be made relative. Updated on reset, pickup and split.
    tail_len: usize,
    tail_abs: [f32; TAIL],
    tail_row: [f32; TAIL],
    tail_col: [f32; TAIL],
}

#[inline(always)]
fn idx(row: u8, col: u8) -> usize {
    usize::from(row) * MAX_SIDE + usize::from(col)
}

impl TrashGrid {
    /// Builds an environment; it holds the layout of seed 0 and must be reset before stepping.
    pub fn new(config: TrashGridConfig) -> Result<Self, EnvError> {
        config.validate()?;
        let mut base_grid = [EMPTY; MAX_CELLS];
        for r in config.station_rows[0]..=config.station_rows[1] {
            for c in config.station_cols[0]..=config.station_cols[1] {
                base_grid[idx(r, c)] = STATION;
            }
        }
        let mut candidates = [0u8; MAX_CELLS];
        let n_candidates = spawn_candidates(&config, &mut candidates);
        let spec = EnvSpec {
            n_agents: config.n_agents(),
            observation_dim: config.observation_dim(),
            n_actions: N_ACTIONS,
            state_dim: config.state_dim(),
            n_subgoals: N_SUBGOALS,
            max_steps: config.max_steps,
        };
        let mut env = Self {
            spec,
            rows: config.rows,
            cols: config.cols,
            n_agents: config.n_agents(),
            n_trash: config.n_trash(),
            capacity: config.capacity,
            station: [
                config.station_rows[0],
                config.station_rows[1],
                config.station_cols[0],
                config.station_cols[1],
            ],
            delivery_reward: config.delivery_reward,
            delivery_beta: config.delivery_beta,
            collision_reward: config.collision_reward,
            step_reward: config.step_reward,
            base_grid,
            candidates,
            n_candidates,
            start_agents: [AgentPlacement {
                row: 0,
                col: 0,
                dir: 0,
            }; MAX_AGENTS],
            start_trash: [TrashPlacement {
                row: 0,
                col: 0,
                kind: TrashKind::Small,
            }; MAX_TRASH],
            max_steps: config.max_steps,
            grid: base_grid,
            slot_at: [NO_SLOT; MAX_CELLS],
            agents: [AgentState::default(); MAX_AGENTS],
            trash: [TrashSlot::default(); MAX_TRASH],
            step: 0,
            delivered: 0,
            status: Status::default(),
            started: false,
            tail_len: 3 * config.n_trash() + 2 * config.n_station_cells(),
            tail_abs: [0.0; TAIL],
            tail_row: [0.0; TAIL],
            tail_col: [0.0; TAIL],
            config,
        };
        let mut k = 3 * env.n_trash;
        for r in env.station[0]..=env.station[1] {
            for c in env.station[2]..=env.station[3] {
                env.tail_abs[k..k + 2].copy_from_slice(&[f32::from(r), f32::from(c)]);
                env.tail_row[k..k + 2].copy_from_slice(&[1.0, 0.0]);
                env.tail_col[k..k + 2].copy_from_slice(&[0.0, 1.0]);
                k += 2;
            }
        }
        env.reset_in_place(0);
        env.started = false;
        Ok(env)
    }

    /// Starts a new episode from an explicit layout (validated against the configuration; on
    /// error the environment is unchanged). The layout's `max_steps` is this episode's T.
    pub fn reset_with_layout(&mut self, layout: &TrashLayout) -> Result<(), EnvError> {
        layout.validate(&self.config)?;
        self.start_agents[..self.n_agents].copy_from_slice(&layout.agents);
        self.start_trash[..self.n_trash].copy_from_slice(&layout.trash);
        self.max_steps = layout.max_steps;
        self.restart();
        Ok(())
    }

    /// Rebuilds the running state from the episode's starting layout.
    fn restart(&mut self) {
        self.grid = self.base_grid;
        self.slot_at = [NO_SLOT; MAX_CELLS];
        for (agent, p) in self.agents[..self.n_agents]
            .iter_mut()
            .zip(&self.start_agents)
        {
            *agent = AgentState {
                row: p.row,
                col: p.col,
                dir: p.dir,
                load: 0,
            };
            self.grid[idx(p.row, p.col)] = AGENT;
        }
        for (i, (slot, p)) in self.trash[..self.n_trash]
            .iter_mut()
            .zip(&self.start_trash)
            .enumerate()
        {
            *slot = TrashSlot {
                row: p.row,
                col: p.col,
                kind: p.kind,
                was_big: p.kind == TrashKind::Big,
                state: TrashState::OnGrid,
            };
            let cell = idx(p.row, p.col);
            self.grid[cell] = match p.kind {
                TrashKind::Small => SMALL,
                TrashKind::Big => BIG,
            };
            self.slot_at[cell] = i as u8;
            let kind = match p.kind {
                TrashKind::Small => 1.0,
                TrashKind::Big => 2.0,
            };
            let k = 3 * i;
            self.tail_abs[k..k + 3].copy_from_slice(&[f32::from(p.row), f32::from(p.col), kind]);
            self.tail_row[k..k + 3].copy_from_slice(&[1.0, 0.0, 0.0]);
            self.tail_col[k..k + 3].copy_from_slice(&[0.0, 1.0, 0.0]);
        }
        self.step = 0;
        self.delivered = 0;
        self.status = Status::default();
        self.started = true;
    }

    // ---- read accessors (renderer, scripted policy, ROS sim node) ----

    /// The configuration this environment was built with.
    pub fn config(&self) -> &TrashGridConfig {
        &self.config
    }
    pub fn rows(&self) -> u8 {
        self.rows
    }
    pub fn cols(&self) -> u8 {
        self.cols
    }
    /// T of the running episode (the layout's `max_steps`, or the configured one for seeds).
    pub fn max_steps(&self) -> u32 {
        self.max_steps
    }
    /// The agents in id order.
    pub fn agents(&self) -> &[AgentState] {
        &self.agents[..self.n_agents]
    }
    /// The trash slots in slot (observation) order.
    pub fn trash(&self) -> &[TrashSlot] {
        &self.trash[..self.n_trash]
    }
    /// Trash not yet delivered (on the grid or carried).
    pub fn trash_left(&self) -> usize {
        self.n_trash - usize::from(self.delivered)
    }
    /// Trash still lying on the grid.
    pub fn trash_on_grid(&self) -> usize {
        self.trash()
            .iter()
            .filter(|t| t.state == TrashState::OnGrid)
            .count()
    }
    /// Trash delivered so far this episode.
    pub fn delivered_count(&self) -> usize {
        usize::from(self.delivered)
    }
    /// Whether the last step ended the episode (terminated or truncated).
    pub fn status(&self) -> Status {
        self.status
    }
    /// Whether the environment can be stepped (reset and not over).
    pub fn is_running(&self) -> bool {
        self.started && !self.status.done()
    }
    /// Whether `(row, col)` is a station cell.
    pub fn is_station(&self, row: u8, col: u8) -> bool {
        row < self.rows && col < self.cols && self.base_grid[idx(row, col)] == STATION
    }
    /// What occupies `(row, col)`; `Wall` outside the grid.
    pub fn cell(&self, row: i32, col: i32) -> Cell {
        if row < 0 || col < 0 || row >= i32::from(self.rows) || col >= i32::from(self.cols) {
            return Cell::Wall;
        }
        let (r, c) = (row as u8, col as u8);
        let i = idx(r, c);
        match self.grid[i] {
            AGENT => Cell::Agent(
                self.agents()
                    .iter()
                    .position(|a| a.row == r && a.col == c)
                    .expect("the grid marks an agent only where one stands") as u8,
            ),
            SMALL => Cell::Small(self.slot_at[i]),
            BIG => Cell::Big(self.slot_at[i]),
            STATION => Cell::Station,
            _ => Cell::Empty,
        }
    }
    /// The cell ahead of `agent`, if inside the grid.
    pub fn ahead(&self, agent: usize) -> Option<(u8, u8)> {
        self.agents[agent].ahead(self.rows, self.cols)
    }
    /// The starting layout of the running episode.
    pub fn layout(&self) -> TrashLayout {
        TrashLayout {
            agents: self.start_agents[..self.n_agents].to_vec(),
            trash: self.start_trash[..self.n_trash].to_vec(),
            max_steps: self.max_steps,
        }
    }

    /// Index of the cell ahead of `a`, if inside the grid.
    #[inline(always)]
    fn ahead_idx(&self, a: AgentState) -> Option<usize> {
        let d = usize::from(a.dir & 3);
        let r = a.row.wrapping_add(DROW[d]);
        let c = a.col.wrapping_add(DCOL[d]);
        (r < self.rows && c < self.cols).then(|| idx(r, c))
    }
}

impl ParallelEnv for TrashGrid {
    type Info = TrashInfo;

    fn spec(&self) -> EnvSpec {
        self.spec
    }

    fn reset_in_place(&mut self, seed: u64) {
        generate_into(
            seed,
            &self.config,
            &self.candidates[..self.n_candidates],
            &mut self.start_agents[..self.n_agents],
            &mut self.start_trash[..self.n_trash],
        );
        self.max_steps = self.config.max_steps;
        self.restart();
    }

    fn step_in_place(
        &mut self,
        actions: &[Action],
        rewards: &mut [f32],
        infos: &mut [TrashInfo],
    ) -> Result<Status, EnvError> {
        let n = self.n_agents;
        if actions.len() != n {
            return Err(EnvError::WrongActionCount {
                expected: n,
                got: actions.len(),
            });
        }
        if !self.is_running() {
            return Err(EnvError::EpisodeOver);
        }
        if let Some((agent, &action)) = actions
            .iter()
            .enumerate()
            .find(|(_, &a)| usize::from(a) >= N_ACTIONS)
        {
            return Err(EnvError::InvalidAction {
                agent,
                action,
                n_actions: N_ACTIONS,
            });
        }
        let (rewards, infos) = (&mut rewards[..n], &mut infos[..n]);
        let t = self.step + 1;
        let discount = 1.0 - self.delivery_beta * t as f32 / self.max_steps as f32;
        for i in 0..n {
            let (reward, info) = self.act(i, actions[i], discount);
            rewards[i] = reward;
            infos[i] = info;
        }
        self.step = t;
        let terminated = usize::from(self.delivered) == self.n_trash;
        self.status = Status {
            terminated,
            truncated: !terminated && t >= self.max_steps,
        };
        Ok(self.status)
    }

    /// Panics if `agent >= n_agents` or `out` is shorter than `observation_dim`.
    fn write_observation(&self, agent: usize, out: &mut [f32]) {
        assert!(agent < self.n_agents, "agent {agent} of {}", self.n_agents);
        let out = &mut out[..self.spec.observation_dim];
        let (sr, sc) = self.write_head(agent, out);
        let tail = &mut out[4 * self.n_agents..];
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the CPU has AVX, checked just above (the check is a cached load).
            unsafe { self.write_tail_avx(sr, sc, tail) };
            return;
        }
        self.write_tail_portable(sr, sc, tail);
    }

    /// All agents at once (one AVX check, and the tail writer inlined). Panics if `out` is
    /// shorter than `n_agents * observation_dim`.
    fn write_observations(&self, out: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the CPU has AVX, checked just above (the check is a cached load).
            unsafe { self.write_observations_avx(out) };
            return;
        }
        let od = self.spec.observation_dim;
        for (agent, o) in out[..self.n_agents * od].chunks_exact_mut(od).enumerate() {
            let (sr, sc) = self.write_head(agent, o);
            self.write_tail_portable(sr, sc, &mut o[4 * self.n_agents..]);
        }
    }

    fn write_state(&self, out: &mut [f32]) {
        let out = &mut out[..self.spec.state_dim];
        let cols = usize::from(self.cols);
        let (cells, agents) = out.split_at_mut(usize::from(self.rows) * cols);
        for (r, row) in cells.chunks_exact_mut(cols).enumerate() {
            for (o, &code) in row
                .iter_mut()
                .zip(&self.grid[r * MAX_SIDE..r * MAX_SIDE + cols])
            {
                *o = f32::from(code);
            }
        }
        for (chunk, a) in agents.chunks_exact_mut(2).zip(self.agents()) {
            chunk[0] = f32::from(a.load);
            chunk[1] = f32::from(a.dir);
        }
    }

    /// Panics if `agent >= n_agents` or `out` is shorter than `n_actions`.
    fn write_action_mask(&self, agent: usize, out: &mut [bool]) {
        assert!(agent < self.n_agents, "agent {agent} of {}", self.n_agents);
        let out = &mut out[..N_ACTIONS];
        let a = self.agents[agent];
        let ahead = self.ahead_idx(a).map_or(EMPTY, |cell| self.grid[cell]);
        out[usize::from(FORWARD)] = true;
        out[usize::from(LEFT)] = true;
        out[usize::from(RIGHT)] = true;
        out[usize::from(PICKUP)] = ahead == SMALL && a.load < self.capacity;
        out[usize::from(PUTDOWN)] = a.load > 0 && self.base_grid[idx(a.row, a.col)] == STATION;
        out[usize::from(SPLIT)] = ahead == BIG;
    }

    fn step_count(&self) -> u32 {
        self.step
    }
}

mod observe;
mod rules;
#[cfg(test)]
mod tests;
