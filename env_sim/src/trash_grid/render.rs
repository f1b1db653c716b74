//! Pictures of a Trash-Grid: ASCII for terminals and logs, and an RGB image (drawn pixel by
//! pixel, written as PNG with the `png` crate) showing agents with heading and load, small
//! trash, big trash, split pieces and the station.
//!
//! ASCII: one line of status, a column header, then one line per row with 3 characters per
//! cell: ` . ` empty, ` = ` station, ` s ` small trash, ` * ` split piece, ` B ` big trash, and
//! `0v2` for agent 0 heading south (`>` east, `v` south, `<` west, `^` north) carrying 2.
//!
//! PNG: `cell_px` pixels per cell, light cells with grey grid lines, the station dark grey (as in
//! the paper's figure), small trash a green disc, a split piece a green disc with a brown ring,
//! big trash a brown square, each agent a triangle in its own colour pointing where it heads with
//! one white dot per carried trash. A strip below the grid shows the episode's progress: the top
//! bar is t / T (blue), the bottom bar delivered / K (green).

use std::fmt::Write as _;
use std::io::Write;

use super::env::{Cell, TrashGrid};
use crate::api::ParallelEnv;

/// Errors writing a picture.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("cannot encode the PNG: {0}")]
    Png(#[from] png::EncodingError),
    #[error("cannot write the PNG: {0}")]
    Io(#[from] std::io::Error),
}

const ARROWS: [char; 4] = ['>', 'v', '<', '^'];

/// The ASCII picture (see the module docs for the legend), ending with a newline.
pub fn ascii(env: &TrashGrid) -> String {
    let mut s = String::new();
    let loads: Vec<String> = env.agents().iter().map(|a| a.load.to_string()).collect();
    let _ = writeln!(
        s,
        "t={}/{} delivered {}/{} on grid {} loads [{}]{}",
        env.step_count(),
        env.max_steps(),
        env.delivered_count(),
        env.trash().len(),
        env.trash_on_grid(),
        loads.join(" "),
        match (env.status().terminated, env.status().truncated) {
            (true, _) => " terminated",
            (_, true) => " truncated",
            _ => "",
        }
    );
    s.push_str("   ");
    for c in 0..env.cols() {
        let _ = write!(s, "{c:^3}");
    }
    s.push('\n');
    for r in 0..i32::from(env.rows()) {
        let _ = write!(s, "{r:>2} ");
        for c in 0..i32::from(env.cols()) {
            match env.cell(r, c) {
                Cell::Agent(i) => {
                    let a = env.agents()[usize::from(i)];
                    let _ = write!(s, "{}{}{}", i, ARROWS[usize::from(a.dir & 3)], a.load);
                }
                Cell::Small(slot) if env.trash()[usize::from(slot)].was_big => s.push_str(" * "),
                Cell::Small(_) => s.push_str(" s "),
                Cell::Big(_) => s.push_str(" B "),
                Cell::Station => s.push_str(" = "),
                Cell::Empty | Cell::Wall => s.push_str(" . "),
            }
        }
        s.push('\n');
    }
    s
}

/// An RGB8 picture, row-major, 3 bytes per pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<u8>,
}

impl Image {
    fn new(width: u32, height: u32, colour: [u8; 3]) -> Self {
        let pixels = colour
            .iter()
            .copied()
            .cycle()
            .take(width as usize * height as usize * 3)
            .collect();
        Self {
            width,
            height,
            pixels,
        }
    }

    /// The colour at `(x, y)`.
    pub fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        let i = (y as usize * self.width as usize + x as usize) * 3;
        [self.pixels[i], self.pixels[i + 1], self.pixels[i + 2]]
    }

    fn put(&mut self, x: u32, y: u32, colour: [u8; 3]) {
        if x < self.width && y < self.height {
            let i = (y as usize * self.width as usize + x as usize) * 3;
            self.pixels[i..i + 3].copy_from_slice(&colour);
        }
    }

    fn rect(&mut self, x0: u32, y0: u32, w: u32, h: u32, colour: [u8; 3]) {
        for y in y0..y0 + h {
            for x in x0..x0 + w {
                self.put(x, y, colour);
            }
        }
    }

    /// Fills the pixels of the cell at `(x0, y0)` (size `px`) where `inside(u, v)` holds, with
    /// `(u, v)` the pixel centre in cell coordinates `[-1, 1]^2` (v down).
    fn shape(
        &mut self,
        x0: u32,
        y0: u32,
        px: u32,
        colour: [u8; 3],
        inside: impl Fn(f32, f32) -> bool,
    ) {
        for y in 0..px {
            for x in 0..px {
                let u = (x as f32 + 0.5) / px as f32 * 2.0 - 1.0;
                let v = (y as f32 + 0.5) / px as f32 * 2.0 - 1.0;
                if inside(u, v) {
                    self.put(x0 + x, y0 + y, colour);
                }
            }
        }
    }

    /// Writes the image as PNG.
    pub fn write_png(&self, out: impl Write) -> Result<(), RenderError> {
        let mut encoder = png::Encoder::new(out, self.width, self.height);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header()?;
        writer.write_image_data(&self.pixels)?;
        writer.finish()?;
        Ok(())
    }
}

/// Colours of the picture.
pub const BACKGROUND: [u8; 3] = [245, 245, 240];
pub const GRID_LINE: [u8; 3] = [200, 200, 200];
pub const STATION: [u8; 3] = [128, 128, 128];
pub const SMALL_TRASH: [u8; 3] = [40, 170, 60];
pub const BIG_TRASH: [u8; 3] = [140, 90, 40];
/// Agent colours by id (cycled for more agents).
pub const AGENT_COLOURS: [[u8; 3]; 4] =
    [[220, 40, 40], [40, 90, 220], [150, 50, 190], [230, 150, 20]];
const LOAD_DOT: [u8; 3] = [255, 255, 255];
const PROGRESS_T: [u8; 3] = [60, 110, 220];
const STRIP: [u8; 3] = [225, 225, 225];

/// Height of the progress strip below the grid, in pixels.
fn strip_height(cell_px: u32) -> u32 {
    (cell_px / 4).max(4)
}

/// Draws the environment with `cell_px` pixels per cell (at least 8).
pub fn image(env: &TrashGrid, cell_px: u32) -> Image {
    let px = cell_px.max(8);
    let (rows, cols) = (u32::from(env.rows()), u32::from(env.cols()));
    let strip = strip_height(px);
    let mut img = Image::new(cols * px, rows * px + strip, BACKGROUND);
    for r in 0..rows {
        for c in 0..cols {
            let (x0, y0) = (c * px, r * px);
            if env.is_station(r as u8, c as u8) {
                img.rect(x0, y0, px, px, STATION);
            }
            // Grid lines on the left and top edge of every cell.
            img.rect(x0, y0, px, 1, GRID_LINE);
            img.rect(x0, y0, 1, px, GRID_LINE);
            match env.cell(r as i32, c as i32) {
                Cell::Big(_) => {
                    img.shape(x0, y0, px, BIG_TRASH, |u, v| u.abs() < 0.7 && v.abs() < 0.7)
                }
                Cell::Small(slot) => {
                    if env.trash()[usize::from(slot)].was_big {
                        img.shape(x0, y0, px, BIG_TRASH, |u, v| u * u + v * v < 0.5 * 0.5);
                    }
                    img.shape(x0, y0, px, SMALL_TRASH, |u, v| u * u + v * v < 0.38 * 0.38);
                }
                Cell::Agent(i) => draw_agent(&mut img, env, usize::from(i), x0, y0, px),
                Cell::Empty | Cell::Station | Cell::Wall => {}
            }
        }
    }
    // Progress strip: t / T on top, delivered / K below.
    let y = rows * px;
    let width = cols * px;
    img.rect(0, y, width, strip, STRIP);
    let t_frac = env.step_count() as f32 / env.max_steps().max(1) as f32;
    let d_frac = env.delivered_count() as f32 / env.trash().len().max(1) as f32;
    let half = strip / 2;
    img.rect(
        0,
        y,
        (width as f32 * t_frac.min(1.0)) as u32,
        half,
        PROGRESS_T,
    );
    img.rect(
        0,
        y + half,
        (width as f32 * d_frac) as u32,
        strip - half,
        SMALL_TRASH,
    );
    img
}

fn draw_agent(img: &mut Image, env: &TrashGrid, i: usize, x0: u32, y0: u32, px: u32) {
    let a = env.agents()[i];
    let colour = AGENT_COLOURS[i % AGENT_COLOURS.len()];
    // Rotate the pixel into the east-facing frame: direction d is d quarter turns clockwise
    // (v points down), so turn the point d quarter turns back.
    let dir = a.dir & 3;
    img.shape(x0, y0, px, colour, |u, v| {
        let (mut x, mut y) = (u, v);
        for _ in 0..dir {
            (x, y) = (y, -x);
        }
        // Triangle with its tip at (0.8, 0) and base at x = -0.7, y in [-0.7, 0.7].
        x >= -0.7 && y.abs() <= (0.8 - x) * (0.7 / 1.5)
    });
    // One dot per carried trash, in a row near the triangle's base.
    let dot = (px / 8).max(2);
    for k in 0..u32::from(a.load) {
        let dx = px / 4 + k * (dot + dot / 2 + 1);
        img.rect(
            x0 + dx.min(px - dot),
            y0 + px / 2 - dot / 2,
            dot,
            dot,
            LOAD_DOT,
        );
    }
}

/// Draws the environment (32 px per cell) and writes it as PNG.
pub fn write_png(env: &TrashGrid, out: impl Write) -> Result<(), RenderError> {
    image(env, 32).write_png(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trash_grid::{TrashGridConfig, TrashLayout, PICKUP, SPLIT};

    fn env() -> TrashGrid {
        let config = TrashGridConfig::default();
        let layout = TrashLayout::from_json(
            r#"{"agents":[[2,0,1],[0,2,0],[8,6,3]],
                "trash":[[3,0,"small"],[3,1,"small"],[3,2,"small"],[3,3,"small"],[3,4,"small"],
                         [1,2,"big"],[4,1,"big"],[4,2,"big"],[4,3,"big"],[4,4,"big"]]}"#,
            &config,
        )
        .unwrap();
        let mut env = TrashGrid::new(config).unwrap();
        env.reset_with_layout(&layout).unwrap();
        env
    }

    #[test]
    fn ascii_shows_agents_trash_and_station() {
        let mut env = env();
        // Agent 0 picks (3,0) up, agents 1 and 2 turn left (to north and west).
        env.step(&[PICKUP, 1, 1]).unwrap();
        // Agent 0 walks into (3,0); agent 1 faces the wall: nothing to split; agent 2 -> south.
        env.step(&[0, SPLIT, 1]).unwrap();
        let text = ascii(&env);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "t=2/128 delivered 0/10 on grid 9 loads [1 0 0]");
        assert_eq!(lines[1], "    0  1  2  3  4  5  6  7  8  9 ");
        assert_eq!(lines[2], " 0  .  . 1^0 .  .  .  .  .  .  . ");
        assert_eq!(lines[3], " 1  .  .  B  .  .  .  .  .  .  . ");
        assert_eq!(lines[4], " 2  .  .  .  .  .  .  .  .  .  . ");
        assert_eq!(lines[5], " 3 0v1 s  s  s  s  .  .  .  .  . ");
        assert_eq!(lines[6], " 4  .  B  B  B  B  .  .  .  .  . ");
        assert_eq!(lines[10], " 8  .  .  .  .  .  . 2v0 =  =  = ");
        assert_eq!(lines[11], " 9  .  .  .  .  .  .  =  =  =  = ");
        assert_eq!(lines.len(), 12);
    }

    #[test]
    fn ascii_marks_split_pieces() {
        // Agent 1 at (0,2) faces east; turn it right (south, towards the big trash at (1,2)).
        let mut e = env();
        e.step(&[1, 2, 1]).unwrap();
        e.step(&[1, SPLIT, 0]).unwrap();
        assert!(
            ascii(&e).lines().nth(3).unwrap().contains(" * "),
            "{}",
            ascii(&e)
        );
    }

    #[test]
    fn png_has_the_right_size_and_colours() {
        let env = env();
        let img = image(&env, 32);
        assert_eq!((img.width, img.height), (320, 328));
        // Station cell (9,9) centre is grey; (8,6) holds agent 2 in its colour at the centre.
        assert_eq!(img.pixel(9 * 32 + 16, 9 * 32 + 16), STATION);
        assert_eq!(img.pixel(6 * 32 + 16, 8 * 32 + 16), AGENT_COLOURS[2]);
        // Agent 2 heads north: the tip region above the centre is coloured, below the base not.
        assert_eq!(img.pixel(6 * 32 + 16, 8 * 32 + 5), AGENT_COLOURS[2]);
        assert_eq!(img.pixel(6 * 32 + 16, 8 * 32 + 30), STATION);
        // Big trash at (1,2) is a brown square, small trash at (3,1) a green disc.
        assert_eq!(img.pixel(2 * 32 + 6, 32 + 6), BIG_TRASH);
        assert_eq!(img.pixel(32 + 16, 3 * 32 + 16), SMALL_TRASH);
        assert_eq!(img.pixel(32 + 3, 3 * 32 + 3), BACKGROUND);
        let mut bytes = Vec::new();
        img.write_png(&mut bytes).unwrap();
        let decoder = png::Decoder::new(bytes.as_slice());
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (320, 328));
        assert_eq!(&buf[..info.buffer_size()], img.pixels.as_slice());
    }

    #[test]
    fn png_shows_the_load() {
        let mut env = env();
        let before = image(&env, 32);
        env.step(&[PICKUP, 1, 1]).unwrap();
        env.step(&[1, 1, 1]).unwrap(); // agent 0 at (2,0) turns to east, keeps load 1
        let after = image(&env, 32);
        let cell = |img: &Image| -> usize {
            (0..32u32)
                .flat_map(|y| (0..32u32).map(move |x| (x, y)))
                .filter(|&(x, y)| img.pixel(x, 2 * 32 + y) == LOAD_DOT)
                .count()
        };
        assert_eq!(cell(&before), 0);
        assert!(cell(&after) > 0);
    }
}
