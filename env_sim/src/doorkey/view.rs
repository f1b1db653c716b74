//! The 7x7x3 egocentric image, ported from minigrid 3.2.0's `gen_obs_grid`, `Grid.process_vis`
//! and `Grid.encode(vis_mask)` onto fixed arrays (no allocation).

use super::{see_behind, Cell, DIR_TO_VEC, EMPTY};

/// MiniGrid's `agent_view_size`.
pub const VIEW_SIZE: usize = 7;

/// The encoded view indexed `image[x][y]` exactly like MiniGrid's `obs["image"]`: the agent is at
/// `[3][6]` looking towards `y = 0`, `x` grows to the agent's right.
pub type Image = [[Cell; VIEW_SIZE]; VIEW_SIZE];

/// Which view cells the agent can see, `mask[x][y]`.
pub type VisMask = [[bool; VIEW_SIZE]; VIEW_SIZE];

/// The world cell shown at view cell `(vx, vy)`.
///
/// `gen_obs_grid` slices the `VIEW_SIZE` square in front of the agent (`get_view_exts`) and rotates
/// it left `agent_dir + 1` times; composed, view `(vx, vy)` is world
/// `agent + f * (6 - vy) + r * (vx - 3)` with `f = DIR_TO_VEC[dir]` and `r = (-f.y, f.x)`, the
/// same formula MiniGrid's `get_full_render` uses to map the mask back onto the world.
#[inline]
pub fn view_to_world(agent: [i32; 2], dir: u8, vx: usize, vy: usize) -> [i32; 2] {
    let [fx, fy] = DIR_TO_VEC[(dir & 3) as usize];
    let (rx, ry) = (-fy, fx);
    let ahead = (VIEW_SIZE - 1 - vy) as i32;
    let side = vx as i32 - (VIEW_SIZE / 2) as i32;
    [
        agent[0] + fx * ahead + rx * side,
        agent[1] + fy * ahead + ry * side,
    ]
}

/// `Grid.process_vis(agent_pos=(3, 6))` on the rotated view: rows from the agent's row outwards
/// (`j` from 6 down to 0), each a left-to-right then a right-to-left pass; a visible cell that
/// `see_behind()`s makes its side neighbour and the two cells beyond it (row `j - 1`) visible.
#[inline]
pub fn process_vis(cells: &Image) -> VisMask {
    const LAST: usize = VIEW_SIZE - 1;
    let mut mask = [[false; VIEW_SIZE]; VIEW_SIZE];
    mask[VIEW_SIZE / 2][LAST] = true;
    for j in (0..VIEW_SIZE).rev() {
        // Rows above `j` are only ever marked from row `j`: once a row has nothing visible, the
        // rest of the view is hidden (a shortcut that cannot change the result).
        if !mask.iter().any(|column| column[j]) {
            break;
        }
        for i in 0..LAST {
            if !mask[i][j] || !see_behind(cells[i][j]) {
                continue;
            }
            mask[i + 1][j] = true;
            if j > 0 {
                mask[i + 1][j - 1] = true;
                mask[i][j - 1] = true;
            }
        }
        for i in (1..VIEW_SIZE).rev() {
            if !mask[i][j] || !see_behind(cells[i][j]) {
                continue;
            }
            mask[i - 1][j] = true;
            if j > 0 {
                mask[i - 1][j - 1] = true;
                mask[i][j - 1] = true;
            }
        }
    }
    mask
}

/// `gen_obs()["image"]`: slice + rotate (`world` returns the grid cell at `[x, y]`, a wall outside
/// the grid as `Grid.slice` does), occlusion, hidden cells `[0, 0, 0]`, and the agent's own cell
/// replaced by what it carries (`carrying`, `[1, 0, 0]` when nothing).
#[inline]
pub fn egocentric_image(
    world: impl Fn(i32, i32) -> Cell,
    agent: [i32; 2],
    dir: u8,
    carrying: Option<Cell>,
) -> Image {
    let mut cells = [[[0u8; 3]; VIEW_SIZE]; VIEW_SIZE];
    for (vx, column) in cells.iter_mut().enumerate() {
        for (vy, cell) in column.iter_mut().enumerate() {
            let [x, y] = view_to_world(agent, dir, vx, vy);
            *cell = world(x, y);
        }
    }
    let mask = process_vis(&cells);
    for (column, visible) in cells.iter_mut().zip(mask.iter()) {
        for (cell, &seen) in column.iter_mut().zip(visible.iter()) {
            if !seen {
                *cell = [0, 0, 0];
            }
        }
    }
    cells[VIEW_SIZE / 2][VIEW_SIZE - 1] = carrying.unwrap_or(EMPTY);
    cells
}
