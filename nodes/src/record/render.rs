//! Pictures from a recording: each `/sim/state` sample (a `GridState`) drawn with the
//! environment's own renderer (`gmah_env::trash_grid::render`), as PNG frames or an animated
//! GIF, and a visitation heatmap per robot. The environment crate knows nothing of ROS or MCAP;
//! this side decodes the CDR samples and rebuilds a `TrashGrid` showing each frame.
//!
//! A frame is rebuilt as a layout: agents where the state puts them, trash on every cell coded
//! small (2) or big (3), with a configuration whose trash counts are the frame's (so the layout
//! validates). What a layout cannot carry is drawn over the picture afterwards, in the
//! renderer's style: the agents' loads (white dots) and the progress strip (t / T, delivered / K).

use std::io::Write;
use std::path::Path;

use anyhow::{bail, Context as _};
use gmah_env::trash_grid::render::{
    self, Image, AGENT_COLOURS, BACKGROUND, GRID_LINE, SMALL_TRASH,
};
use gmah_env::trash_grid::{
    AgentPlacement, TrashGrid, TrashGridConfig, TrashKind, TrashLayout, TrashPlacement,
};
use gmah_msgs::GridState;

/// Cell codes of `GridState.cells`.
const SMALL: u8 = 2;
const BIG: u8 = 3;
/// The renderer's colours that it does not export (render.rs: `LOAD_DOT`, `PROGRESS_T`).
const LOAD_DOT: [u8; 3] = [255, 255, 255];
const PROGRESS_T: [u8; 3] = [60, 110, 220];

/// Draws one recorded state with `cell_px` pixels per cell.
pub fn frame(state: &GridState, config: &TrashGridConfig, cell_px: u32) -> anyhow::Result<Image> {
    let (rows, cols) = (config.rows, config.cols);
    let n = config.n_agents();
    if state.agent_rows.len() != n || state.agent_cols.len() != n || state.agent_dirs.len() != n {
        bail!(
            "episode {} step {}: the state has {} agents, the env config {n}",
            state.episode,
            state.step,
            state.agent_rows.len()
        );
    }
    let mut trash = Vec::new();
    for (i, &code) in state
        .cells
        .0
        .iter()
        .enumerate()
        .take(usize::from(rows) * usize::from(cols))
    {
        let (row, col) = ((i / usize::from(cols)) as u8, (i % usize::from(cols)) as u8);
        match code {
            SMALL => trash.push(TrashPlacement {
                row,
                col,
                kind: TrashKind::Small,
            }),
            BIG => trash.push(TrashPlacement {
                row,
                col,
                kind: TrashKind::Big,
            }),
            _ => {}
        }
    }
    let agents: Vec<AgentPlacement> = (0..n)
        .map(|i| AgentPlacement {
            row: state.agent_rows[i],
            col: state.agent_cols[i],
            dir: state.agent_dirs[i] & 3,
        })
        .collect();
    // The environment needs at least one trash: with none left on the grid, place a stand-in
    // on a free cell and paint the cell over afterwards.
    let mut phantom = None;
    if trash.is_empty() {
        let free = (0..rows)
            .flat_map(|r| (0..cols).map(move |c| (r, c)))
            .find(|&(r, c)| {
                !config.is_station(r, c) && !agents.iter().any(|a| a.row == r && a.col == c)
            })
            .context("no free cell to draw an empty grid on")?;
        trash.push(TrashPlacement {
            row: free.0,
            col: free.1,
            kind: TrashKind::Small,
        });
        phantom = Some(free);
    }
    let mut frame_config = config.clone();
    frame_config.n_small = trash.iter().filter(|t| t.kind == TrashKind::Small).count() as u8;
    frame_config.n_big = trash.iter().filter(|t| t.kind == TrashKind::Big).count() as u8;
    frame_config.agent_starts = agents.iter().map(|a| [a.row, a.col, a.dir]).collect();
    let mut env = TrashGrid::new(frame_config).with_context(|| {
        format!(
            "episode {} step {}: rebuilding the grid",
            state.episode, state.step
        )
    })?;
    env.reset_with_layout(&TrashLayout {
        agents: agents.clone(),
        trash,
        max_steps: config.max_steps,
    })
    .with_context(|| {
        format!(
            "episode {} step {}: the recorded state is not a valid layout",
            state.episode, state.step
        )
    })?;
    let px = cell_px.max(8);
    let mut img = render::image(&env, px);
    if let Some((r, c)) = phantom {
        let (x0, y0) = (u32::from(c) * px, u32::from(r) * px);
        fill(&mut img, x0, y0, px, px, BACKGROUND);
        fill(&mut img, x0, y0, px, 1, GRID_LINE);
        fill(&mut img, x0, y0, 1, px, GRID_LINE);
    }
    // Loads: one dot per carried trash, placed as the renderer places them.
    let dot = (px / 8).max(2);
    for (i, a) in agents.iter().enumerate() {
        let load = state.agent_loads.get(i).copied().unwrap_or(0);
        let (x0, y0) = (u32::from(a.col) * px, u32::from(a.row) * px);
        for k in 0..u32::from(load) {
            let dx = px / 4 + k * (dot + dot / 2 + 1);
            fill(
                &mut img,
                x0 + dx.min(px - dot),
                y0 + px / 2 - dot / 2,
                dot,
                dot,
                LOAD_DOT,
            );
        }
    }
    // Progress strip below the grid: t / T on top, delivered / K below.
    let (width, y) = (u32::from(cols) * px, u32::from(rows) * px);
    let strip = img.height - y;
    let half = strip / 2;
    let t_frac = (state.step as f32 / config.max_steps.max(1) as f32).min(1.0);
    let total = config.n_trash().max(1);
    let delivered = total.saturating_sub(usize::from(state.trash_left));
    let d_frac = (delivered as f32 / total as f32).min(1.0);
    fill(
        &mut img,
        0,
        y,
        (width as f32 * t_frac) as u32,
        half,
        PROGRESS_T,
    );
    fill(
        &mut img,
        0,
        y + half,
        (width as f32 * d_frac) as u32,
        strip - half,
        SMALL_TRASH,
    );
    Ok(img)
}

fn fill(img: &mut Image, x0: u32, y0: u32, w: u32, h: u32, colour: [u8; 3]) {
    for y in y0..(y0 + h).min(img.height) {
        for x in x0..(x0 + w).min(img.width) {
            let i = (y as usize * img.width as usize + x as usize) * 3;
            img.pixels[i..i + 3].copy_from_slice(&colour);
        }
    }
}

/// Writes the frames as an animated GIF (`fps` frames per second, looping).
pub fn write_gif(frames: &[Image], fps: u32, out: impl Write) -> anyhow::Result<()> {
    let first = frames.first().context("no frames to write")?;
    let (w, h) = (
        u16::try_from(first.width).context("frame too wide for a GIF")?,
        u16::try_from(first.height).context("frame too tall for a GIF")?,
    );
    let mut encoder = gif::Encoder::new(out, w, h, &[]).context("starting the GIF")?;
    encoder
        .set_repeat(gif::Repeat::Infinite)
        .context("writing the GIF loop")?;
    let delay = (100 / fps.clamp(1, 100)) as u16;
    for img in frames {
        let mut frame = indexed(img).unwrap_or_else(|| {
            // More than 256 colours: let the encoder quantise.
            gif::Frame::from_rgb_speed(w, h, &img.pixels, 10)
        });
        frame.delay = delay;
        encoder.write_frame(&frame).context("writing a GIF frame")?;
    }
    Ok(())
}

/// The picture as a paletted GIF frame when it has at most 256 colours (the renderer uses a
/// handful), which is exact and far faster than quantising.
fn indexed(img: &Image) -> Option<gif::Frame<'static>> {
    let mut palette: Vec<[u8; 3]> = Vec::new();
    let mut indices = Vec::with_capacity(img.pixels.len() / 3);
    for px in img.pixels.chunks_exact(3) {
        let colour = [px[0], px[1], px[2]];
        let index = match palette.iter().position(|&c| c == colour) {
            Some(i) => i,
            None => {
                if palette.len() == 256 {
                    return None;
                }
                palette.push(colour);
                palette.len() - 1
            }
        };
        indices.push(index as u8);
    }
    Some(gif::Frame {
        width: img.width as u16,
        height: img.height as u16,
        palette: Some(palette.concat()),
        buffer: std::borrow::Cow::Owned(indices),
        ..Default::default()
    })
}

/// Writes each frame as `DIR/frame_<episode>_<step>.png`; returns how many.
pub fn write_png_dir(frames: &[(u32, u32, Image)], dir: &Path) -> anyhow::Result<usize> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    for (episode, step, img) in frames {
        let path = dir.join(format!("frame_{episode:04}_{step:04}.png"));
        let file =
            std::fs::File::create(&path).with_context(|| format!("creating {}", path.display()))?;
        img.write_png(std::io::BufWriter::new(file))
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(frames.len())
}

/// Visits per robot per cell over `states`: `counts[agent][row * cols + col]`.
pub fn visitation(states: &[GridState], n_agents: usize, rows: u8, cols: u8) -> Vec<Vec<u32>> {
    let cells = usize::from(rows) * usize::from(cols);
    let mut counts = vec![vec![0u32; cells]; n_agents];
    for s in states {
        for (agent, counts) in counts.iter_mut().enumerate() {
            if let (Some(&r), Some(&c)) = (s.agent_rows.get(agent), s.agent_cols.get(agent)) {
                if r < rows && c < cols {
                    counts[usize::from(r) * usize::from(cols) + usize::from(c)] += 1;
                }
            }
        }
    }
    counts
}

/// One panel per robot, side by side: each cell shaded from white (never visited) to the
/// robot's colour (its most visited cell), the station outlined in grey, with grid lines.
pub fn heatmap(counts: &[Vec<u32>], config: &TrashGridConfig, cell_px: u32) -> Image {
    let px = cell_px.max(4);
    let (rows, cols) = (u32::from(config.rows), u32::from(config.cols));
    let gap = px / 2;
    let n = counts.len() as u32;
    let width = n * cols * px + n.saturating_sub(1) * gap;
    let height = rows * px;
    let mut img = Image {
        width,
        height,
        pixels: vec![255; width as usize * height as usize * 3],
    };
    for (agent, cells) in counts.iter().enumerate() {
        let colour = AGENT_COLOURS[agent % AGENT_COLOURS.len()];
        let max = cells.iter().copied().max().unwrap_or(0).max(1) as f32;
        let x_off = agent as u32 * (cols * px + gap);
        for r in 0..rows {
            for c in 0..cols {
                let v = cells[(r * cols + c) as usize] as f32 / max;
                let shade =
                    [0, 1, 2].map(|k| (255.0 + (f32::from(colour[k]) - 255.0) * v).round() as u8);
                let (x0, y0) = (x_off + c * px, r * px);
                fill(&mut img, x0, y0, px, px, shade);
                let edge = if config.is_station(r as u8, c as u8) {
                    [90, 90, 90]
                } else {
                    GRID_LINE
                };
                fill(&mut img, x0, y0, px, 1, edge);
                fill(&mut img, x0, y0, 1, px, edge);
            }
        }
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;
    use gmah_env::ParallelEnv;
    use gmah_msgs::Cells;

    /// The state the sim would publish for `env` (as sim_node builds it).
    fn state_of(env: &TrashGrid) -> GridState {
        let mut s = vec![0.0; env.spec().state_dim];
        env.write_state(&mut s);
        let mut cells = [0u8; 100];
        for (c, v) in cells.iter_mut().zip(&s) {
            *c = *v as u8;
        }
        GridState {
            episode: 0,
            step: env.step_count(),
            cells: Cells(cells),
            agent_rows: env.agents().iter().map(|a| a.row).collect(),
            agent_cols: env.agents().iter().map(|a| a.col).collect(),
            agent_dirs: env.agents().iter().map(|a| a.dir).collect(),
            agent_loads: env.agents().iter().map(|a| a.load).collect(),
            trash_left: env.trash_left() as u8,
        }
    }

    #[test]
    fn a_start_frame_is_the_renderers_picture() {
        let config = TrashGridConfig::default();
        let mut env = TrashGrid::new(config.clone()).expect("default config");
        env.reset(7);
        let img = frame(&state_of(&env), &config, 16).expect("frame");
        // At step 0 nobody carries anything and nothing is delivered: the picture is exactly
        // what the environment draws.
        assert_eq!(img, render::image(&env, 16));
    }

    #[test]
    fn loads_and_empty_grids_are_drawn() {
        let config = TrashGridConfig::default();
        let mut env = TrashGrid::new(config.clone()).expect("default config");
        env.reset(3);
        let mut state = state_of(&env);
        // Nothing left on the grid, robot 0 carrying 2.
        for c in state.cells.0.iter_mut() {
            if *c == SMALL || *c == BIG {
                *c = 0;
            }
        }
        state.agent_loads[0] = 2;
        state.step = 64;
        let img = frame(&state, &config, 16).expect("frame");
        let (r, c) = (
            u32::from(state.agent_rows[0]),
            u32::from(state.agent_cols[0]),
        );
        let dot_at = img.pixel(c * 16 + 16 / 4, r * 16 + 16 / 2);
        assert_eq!(dot_at, LOAD_DOT);
        // No trash colour anywhere on the grid.
        for y in 0..160 {
            for x in 0..160 {
                assert_ne!(img.pixel(x, y), SMALL_TRASH, "trash drawn at ({x},{y})");
            }
        }
        // Half the episode on the progress bar.
        assert_eq!(img.pixel(10, 161), PROGRESS_T);
        assert_ne!(img.pixel(150, 161), PROGRESS_T);
    }

    #[test]
    fn a_state_that_disagrees_with_the_config_is_an_error() {
        let config = TrashGridConfig::default();
        let state = GridState {
            agent_rows: vec![0],
            agent_cols: vec![0],
            agent_dirs: vec![0],
            agent_loads: vec![0],
            ..Default::default()
        };
        assert!(frame(&state, &config, 16).is_err());
    }

    #[test]
    fn visitation_counts_and_heatmap() {
        let mk = |r: u8, c: u8| GridState {
            agent_rows: vec![r, 9],
            agent_cols: vec![c, 9],
            ..Default::default()
        };
        let states = vec![mk(0, 0), mk(0, 0), mk(1, 2)];
        let counts = visitation(&states, 2, 10, 10);
        assert_eq!(counts[0][0], 2);
        assert_eq!(counts[0][12], 1);
        assert_eq!(counts[1][99], 3);
        assert_eq!(counts[0].iter().sum::<u32>(), 3);
        let config = TrashGridConfig::default();
        let img = heatmap(&counts, &config, 8);
        assert_eq!(img.height, 80);
        assert_eq!(img.width, 2 * 80 + 4);
        // Robot 0's most visited cell has its full colour; a never visited cell is white.
        assert_eq!(img.pixel(4, 4), AGENT_COLOURS[0]);
        assert_eq!(img.pixel(4 + 8 * 5, 4 + 8 * 5), [255, 255, 255]);
    }

    #[test]
    fn gif_of_frames() {
        let config = TrashGridConfig::default();
        let mut env = TrashGrid::new(config.clone()).expect("default config");
        env.reset(1);
        let img = frame(&state_of(&env), &config, 8).expect("frame");
        let mut out = Vec::new();
        write_gif(&[img.clone(), img], 8, &mut out).expect("gif");
        assert_eq!(&out[..6], b"GIF89a");
    }
}
