//! Shared by the Trash-Grid integration tests: an independent, deliberately naive reference
//! implementation of SPEC §2.1 (vectors and linear scans, written from the SPEC text, not from
//! the optimised simulator) and the invariants every Trash-Grid state must satisfy.
#![allow(dead_code)]

use gmah_env::trash_grid::{TrashGrid, TrashInfo, TrashKind, TrashLayout, TrashState};
use gmah_env::ParallelEnv;

#[derive(Debug, Clone)]
pub struct RefAgent {
    pub row: i32,
    pub col: i32,
    pub dir: i32,
    pub load: i32,
}

#[derive(Debug, Clone)]
pub struct RefTrash {
    pub row: i32,
    pub col: i32,
    pub big: bool,
    pub was_big: bool,
    pub on_grid: bool,
}

/// The reference model, the default rewards (R = 1, beta = 0.5, -0.1 collision, -0.01 step)
/// and by default the default grid (10 x 10, station rows 8..=9 x cols 6..=9, capacity 3);
/// [`Reference::with_grid`] takes another grid size, station and capacity.
#[derive(Debug, Clone)]
pub struct Reference {
    pub agents: Vec<RefAgent>,
    pub trash: Vec<RefTrash>,
    pub t: u32,
    pub max_steps: u32,
    pub delivered: usize,
    pub rows: i32,
    pub cols: i32,
    /// First row, last row, first col, last col.
    pub station: [i32; 4],
    pub capacity: i32,
}

pub fn in_station(row: i32, col: i32) -> bool {
    (8..=9).contains(&row) && (6..=9).contains(&col)
}

impl Reference {
    pub fn new(layout: &TrashLayout) -> Self {
        Self {
            agents: layout
                .agents
                .iter()
                .map(|a| RefAgent {
                    row: a.row.into(),
                    col: a.col.into(),
                    dir: a.dir.into(),
                    load: 0,
                })
                .collect(),
            trash: layout
                .trash
                .iter()
                .map(|t| RefTrash {
                    row: t.row.into(),
                    col: t.col.into(),
                    big: t.kind == TrashKind::Big,
                    was_big: t.kind == TrashKind::Big,
                    on_grid: true,
                })
                .collect(),
            t: 0,
            max_steps: layout.max_steps,
            delivered: 0,
            rows: 10,
            cols: 10,
            station: [8, 9, 6, 9],
            capacity: 3,
        }
    }

    /// The reference on a `rows` x `cols` grid with station `[first row, last row, first col,
    /// last col]` and carrying capacity `capacity`.
    pub fn with_grid(
        layout: &TrashLayout,
        rows: i32,
        cols: i32,
        station: [i32; 4],
        capacity: i32,
    ) -> Self {
        Self {
            rows,
            cols,
            station,
            capacity,
            ..Self::new(layout)
        }
    }

    fn in_station(&self, row: i32, col: i32) -> bool {
        let s = self.station;
        (s[0]..=s[1]).contains(&row) && (s[2]..=s[3]).contains(&col)
    }

    fn ahead(a: &RefAgent) -> (i32, i32) {
        match a.dir {
            0 => (a.row, a.col + 1),
            1 => (a.row + 1, a.col),
            2 => (a.row, a.col - 1),
            _ => (a.row - 1, a.col),
        }
    }

    fn trash_at(&self, row: i32, col: i32) -> Option<usize> {
        self.trash
            .iter()
            .position(|t| t.on_grid && t.row == row && t.col == col)
    }

    fn agent_at(&self, row: i32, col: i32) -> bool {
        self.agents.iter().any(|a| a.row == row && a.col == col)
    }

    /// One step; returns rewards, infos, terminated, truncated.
    pub fn step(&mut self, actions: &[u8]) -> (Vec<f32>, Vec<TrashInfo>, bool, bool) {
        self.t += 1;
        let t = self.t;
        let mut rewards = vec![];
        let mut infos = vec![];
        // Who carries which slot: index lists per agent, in pickup order.
        for (i, &action) in actions.iter().enumerate().take(self.agents.len()) {
            let mut info = TrashInfo::default();
            let mut r: f32 = -0.01;
            let (ar, ac) = Self::ahead(&self.agents[i]);
            let inside = (0..self.rows).contains(&ar) && (0..self.cols).contains(&ac);
            match action {
                0 => {
                    if inside {
                        if self.agent_at(ar, ac) || self.trash_at(ar, ac).is_some() {
                            info.collided = true;
                            r += -0.1;
                        } else {
                            self.agents[i].row = ar;
                            self.agents[i].col = ac;
                        }
                    }
                }
                1 => self.agents[i].dir = (self.agents[i].dir + 3) % 4,
                2 => self.agents[i].dir = (self.agents[i].dir + 1) % 4,
                3 => {
                    if let Some(k) = self.trash_at(ar, ac) {
                        if !self.trash[k].big && self.agents[i].load < self.capacity {
                            self.trash[k].on_grid = false;
                            self.agents[i].load += 1;
                            if self.trash[k].was_big {
                                info.picked_split_piece = true;
                                info.achieved |= 1 << 2;
                            } else {
                                info.picked_small = true;
                                info.achieved |= 1 << 1;
                            }
                        }
                    }
                }
                4 => {
                    let in_station = self.in_station(self.agents[i].row, self.agents[i].col);
                    let a = &mut self.agents[i];
                    if in_station && a.load > 0 {
                        let load = a.load as u8;
                        info.delivered = load;
                        info.achieved |= 1 << 3;
                        r += (f32::from(load) * 1.0)
                            * (1.0 - 0.5 * t as f32 / self.max_steps as f32);
                        self.delivered += a.load as usize;
                        a.load = 0;
                    }
                }
                5 => {
                    if let Some(k) = self.trash_at(ar, ac) {
                        if self.trash[k].big {
                            self.trash[k].big = false;
                            info.split = true;
                        }
                    }
                }
                other => panic!("reference model given action {other}"),
            }
            let (fr, fc) = Self::ahead(&self.agents[i]);
            if self.trash_at(fr, fc).is_some() {
                info.facing_trash = true;
                info.achieved |= 1;
            }
            rewards.push(r);
            infos.push(info);
        }
        let terminated = self.delivered == self.trash.len();
        let truncated = !terminated && self.t >= self.max_steps;
        (rewards, infos, terminated, truncated)
    }

    pub fn obs(&self, i: usize) -> Vec<f32> {
        let me = &self.agents[i];
        let mut o = vec![me.row as f32, me.col as f32, me.load as f32, me.dir as f32];
        for (j, a) in self.agents.iter().enumerate() {
            if j != i {
                o.extend([
                    (a.row - me.row) as f32,
                    (a.col - me.col) as f32,
                    a.load as f32,
                    a.dir as f32,
                ]);
            }
        }
        for t in &self.trash {
            if t.on_grid {
                o.extend([
                    (t.row - me.row) as f32,
                    (t.col - me.col) as f32,
                    if t.big { 2.0 } else { 1.0 },
                ]);
            } else {
                o.extend([0.0, 0.0, 0.0]);
            }
        }
        for r in self.station[0]..=self.station[1] {
            for c in self.station[2]..=self.station[3] {
                o.extend([(r - me.row) as f32, (c - me.col) as f32]);
            }
        }
        o
    }

    pub fn state(&self) -> Vec<f32> {
        let mut s = vec![];
        for r in 0..self.rows {
            for c in 0..self.cols {
                let code = if self.agent_at(r, c) {
                    1.0
                } else if let Some(k) = self.trash_at(r, c) {
                    if self.trash[k].big {
                        3.0
                    } else {
                        2.0
                    }
                } else if self.in_station(r, c) {
                    4.0
                } else {
                    0.0
                };
                s.push(code);
            }
        }
        for a in &self.agents {
            s.extend([a.load as f32, a.dir as f32]);
        }
        s
    }
}

/// The invariants of SPEC §2.1 / the issue: trash conserved (on grid + carried + delivered =
/// K1 + K2, and the slot states agree with the loads), no two things on one cell, loads in
/// 0..=capacity, observations and global state consistent with the accessors.
pub fn invariant(env: &TrashGrid) -> Result<(), String> {
    let k = env.trash().len();
    let on_grid = env.trash_on_grid();
    let carried: usize = env.agents().iter().map(|a| usize::from(a.load)).sum();
    let delivered = env.delivered_count();
    if on_grid + carried + delivered != k {
        return Err(format!("trash not conserved: {on_grid} on grid + {carried} carried + {delivered} delivered != {k}"));
    }
    for (i, a) in env.agents().iter().enumerate() {
        let slots = env
            .trash()
            .iter()
            .filter(|t| t.state == TrashState::Carried { agent: i as u8 })
            .count();
        if slots != usize::from(a.load) {
            return Err(format!(
                "agent {i} has load {} but carries {slots} slots",
                a.load
            ));
        }
        if a.load > env.config().capacity {
            return Err(format!("agent {i} has load {} > capacity", a.load));
        }
        if a.dir > 3 {
            return Err(format!("agent {i} has direction {}", a.dir));
        }
    }
    let delivered_slots = env
        .trash()
        .iter()
        .filter(|t| t.state == TrashState::Delivered)
        .count();
    if delivered_slots != delivered {
        return Err(format!(
            "{delivered_slots} slots delivered but the count says {delivered}"
        ));
    }
    // No two things on one cell; nothing off the grid; no trash in the station.
    let mut seen = std::collections::BTreeSet::new();
    for a in env.agents() {
        if !seen.insert((a.row, a.col)) || a.row >= env.rows() || a.col >= env.cols() {
            return Err(format!(
                "agent cell ({},{}) shared or off the grid",
                a.row, a.col
            ));
        }
    }
    for t in env.trash().iter().filter(|t| t.state == TrashState::OnGrid) {
        if !seen.insert((t.row, t.col)) || env.is_station(t.row, t.col) {
            return Err(format!(
                "trash cell ({},{}) shared or in the station",
                t.row, t.col
            ));
        }
    }
    // Observations decode to the accessors' positions.
    let spec = env.spec();
    for (i, me) in env.agents().iter().enumerate() {
        let o = env.observations()[i].clone();
        if o.len() != spec.observation_dim {
            return Err(format!("observation length {}", o.len()));
        }
        let (sr, sc) = (f32::from(me.row), f32::from(me.col));
        if o[..4] != [sr, sc, f32::from(me.load), f32::from(me.dir)] {
            return Err(format!("agent {i}: self part {:?} != {me:?}", &o[..4]));
        }
        let mut k = 4;
        for (j, other) in env.agents().iter().enumerate().filter(|&(j, _)| j != i) {
            let want = [
                f32::from(other.row) - sr,
                f32::from(other.col) - sc,
                f32::from(other.load),
                f32::from(other.dir),
            ];
            if o[k..k + 4] != want {
                return Err(format!(
                    "agent {i} sees agent {j} as {:?}, expected {want:?}",
                    &o[k..k + 4]
                ));
            }
            k += 4;
        }
        for (s, t) in env.trash().iter().enumerate() {
            let want = if t.state == TrashState::OnGrid {
                let kind = if t.kind == TrashKind::Big { 2.0 } else { 1.0 };
                [f32::from(t.row) - sr, f32::from(t.col) - sc, kind]
            } else {
                [0.0; 3]
            };
            if o[k..k + 3] != want {
                return Err(format!(
                    "agent {i} sees slot {s} as {:?}, expected {want:?}",
                    &o[k..k + 3]
                ));
            }
            k += 3;
        }
        let [r0, r1] = env.config().station_rows;
        let [c0, c1] = env.config().station_cols;
        for r in r0..=r1 {
            for c in c0..=c1 {
                if o[k..k + 2] != [f32::from(r) - sr, f32::from(c) - sc] {
                    return Err(format!(
                        "agent {i}: station cell ({r},{c}) reads {:?}",
                        &o[k..k + 2]
                    ));
                }
                k += 2;
            }
        }
    }
    // The global state's cell codes agree with the accessors.
    let state = env.state();
    let cols = usize::from(env.cols());
    for r in 0..env.rows() {
        for c in 0..env.cols() {
            let code = state[usize::from(r) * cols + usize::from(c)];
            let want = if env.agents().iter().any(|a| a.row == r && a.col == c) {
                1.0
            } else if let Some(t) = env
                .trash()
                .iter()
                .find(|t| t.state == TrashState::OnGrid && t.row == r && t.col == c)
            {
                if t.kind == TrashKind::Big {
                    3.0
                } else {
                    2.0
                }
            } else if env.is_station(r, c) {
                4.0
            } else {
                0.0
            };
            if code != want {
                return Err(format!(
                    "state cell ({r},{c}) reads {code}, expected {want}"
                ));
            }
        }
    }
    Ok(())
}
