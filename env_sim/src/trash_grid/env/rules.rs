//! The step rules of [`TrashGrid`] (SPEC §2.1 rule 3): one agent's action and its events.

use super::*;

impl TrashGrid {
    /// Applies agent `i`'s action and judges its events (SPEC §2.1 rule 3).
    ///
    /// Written for random actions: which action it is and whether a move succeeds are
    /// selects, not branches (random actions mispredicted a 6-way branch about 5 times in 6);
    /// what is left are branches on rare events (a pickup, delivery or split that succeeds).
    /// The rules and their order are those of the match this replaced (`b2ae4dc`).
    #[inline(always)]
    pub(super) fn act(&mut self, i: usize, action: Action, discount: f32) -> (f32, TrashInfo) {
        // Turning left is +3, right +1 (mod 4); the other actions keep the heading. Eight
        // entries so that `action & 7` indexes it without a check (actions are < 6 here).
        const TURN: [u8; 8] = [0, 3, 1, 0, 0, 0, 0, 0];
        let a = self.agents[i];
        let own = idx(a.row, a.col);
        let ahead = self.ahead_idx(a);
        let inside = ahead.is_some();
        let cell = ahead.unwrap_or(own);
        // Both cells are read unconditionally and combined with masks (all ones when true),
        // which the compiler keeps branch-free.
        let mask = |b: bool| 0u8.wrapping_sub(u8::from(b));
        // What is ahead; `NO_SLOT` (no cell code) outside the grid.
        let g = self.grid[cell] | !mask(inside);
        let forward = action == FORWARD;
        let free = (g == EMPTY) | (g == STATION);
        let moved = forward & free;
        let collided = forward & inside & !free;
        // A move: the own cell gets its empty code back, the cell ahead the agent. Without a
        // move both writes store what is there (`cell == own` when outside the grid).
        let m = mask(moved);
        let own_code = (self.base_grid[own] & m) | (self.grid[own] & !m);
        self.grid[own] = own_code;
        let ahead_code = (AGENT & m) | (self.grid[cell] & !m);
        self.grid[cell] = ahead_code;
        let row = (((cell / MAX_SIDE) as u8) & m) | (a.row & !m);
        let col = (((cell % MAX_SIDE) as u8) & m) | (a.col & !m);
        let dir = (a.dir + TURN[usize::from(action & 7)]) & 3;
        let mut now = AgentState {
            row,
            col,
            dir,
            load: a.load,
        };
        let mut info = TrashInfo {
            collided,
            ..TrashInfo::default()
        };
        let mut reward = if collided {
            self.step_reward + self.collision_reward
        } else {
            self.step_reward
        };
        if (action == PICKUP) & (g == SMALL) & (a.load < self.capacity) {
            let slot = usize::from(self.slot_at[cell]);
            self.grid[cell] = EMPTY;
            self.slot_at[cell] = NO_SLOT;
            self.trash[slot].state = TrashState::Carried { agent: i as u8 };
            let k = 3 * slot;
            self.tail_abs[k..k + 3].fill(0.0);
            self.tail_row[k..k + 3].fill(0.0);
            self.tail_col[k..k + 3].fill(0.0);
            now.load += 1;
            if self.trash[slot].was_big {
                info.picked_split_piece = true;
                info.achieved |= 1 << PICKUP_B_TRASH;
            } else {
                info.picked_small = true;
                info.achieved |= 1 << PICKUP_S_TRASH;
            }
        }
        if (action == PUTDOWN) & (a.load > 0) & (self.base_grid[own] == STATION) {
            let carried = TrashState::Carried { agent: i as u8 };
            for slot in &mut self.trash[..self.n_trash] {
                if slot.state == carried {
                    slot.state = TrashState::Delivered;
                }
            }
            self.delivered += a.load;
            now.load = 0;
            info.delivered = a.load;
            info.achieved |= 1 << PUT_TRASH;
            reward += f32::from(a.load) * self.delivery_reward * discount;
        }
        if (action == SPLIT) & (g == BIG) {
            self.grid[cell] = SMALL;
            let slot = usize::from(self.slot_at[cell]);
            self.trash[slot].kind = TrashKind::Small;
            self.tail_abs[3 * slot + 2] = 1.0;
            info.split = true;
        }
        self.agents[i] = now;
        let facing = self
            .ahead_idx(now)
            .is_some_and(|c| (self.grid[c] == SMALL) | (self.grid[c] == BIG));
        info.facing_trash = facing;
        info.achieved |= u8::from(facing) << FIND_TRASH;
        (reward, info)
    }
}
