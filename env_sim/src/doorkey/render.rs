//! Pictures of a DoorKey state: MiniGrid's `pprint_grid` text, and a PNG drawn in MiniGrid's
//! colours with the agent's visible cells highlighted (as MiniGrid's `render(highlight=True)`).

use super::view::{process_vis, view_to_world, VIEW_SIZE};
use super::{color, door_state, object, Cell, DoorKey};

/// MiniGrid's `pprint_grid`: two characters per cell (object letter + colour initial), the agent
/// as `>>`, `VV`, `<<`, `^^`, an open door `__`, a locked door `L?`, a closed door `D?`, rows top
/// to bottom, lines joined by `\n` (no trailing newline).
pub fn render_ascii(env: &DoorKey) -> String {
    let size = env.size();
    let mut out = String::with_capacity((size * (2 * size + 1)) as usize);
    for y in 0..size {
        for x in 0..size {
            if [x, y] == env.agent_pos() {
                let c = [">", "V", "<", "^"][env.direction() as usize & 3];
                out.push_str(c);
                out.push_str(c);
                continue;
            }
            let cell = env.cell(x, y);
            let colour = color_initial(cell[1]);
            match cell[0] {
                object::EMPTY => out.push_str("  "),
                object::DOOR => match cell[2] {
                    door_state::OPEN => out.push_str("__"),
                    door_state::LOCKED => {
                        out.push('L');
                        out.push(colour);
                    }
                    _ => {
                        out.push('D');
                        out.push(colour);
                    }
                },
                kind => {
                    out.push(object_letter(kind));
                    out.push(colour);
                }
            }
        }
        if y < size - 1 {
            out.push('\n');
        }
    }
    out
}

fn object_letter(kind: u8) -> char {
    match kind {
        object::WALL => 'W',
        object::FLOOR => 'F',
        object::DOOR => 'D',
        object::KEY => 'K',
        object::BALL => 'A',
        object::BOX => 'B',
        object::GOAL => 'G',
        object::LAVA => 'V',
        _ => '?',
    }
}

fn color_initial(c: u8) -> char {
    match c {
        color::RED => 'R',
        color::GREEN => 'G',
        color::BLUE => 'B',
        color::PURPLE => 'P',
        color::YELLOW => 'Y',
        color::GREY => 'G',
        _ => '?',
    }
}

/// MiniGrid's `COLORS`.
fn rgb(c: u8) -> [u8; 3] {
    match c {
        color::RED => [255, 0, 0],
        color::GREEN => [0, 255, 0],
        color::BLUE => [0, 0, 255],
        color::PURPLE => [112, 39, 195],
        color::YELLOW => [255, 255, 0],
        _ => [100, 100, 100],
    }
}

/// An RGB canvas of `tile`-pixel cells.
struct Canvas {
    width: usize,
    pixels: Vec<u8>,
    tile: usize,
}

impl Canvas {
    /// Fills the part of cell `(cx, cy)` where `inside(u, v)` holds, `u, v` in 0..1 across the cell.
    fn fill(&mut self, cx: i32, cy: i32, rgb: [u8; 3], inside: impl Fn(f32, f32) -> bool) {
        let t = self.tile;
        for py in 0..t {
            for px in 0..t {
                let (u, v) = ((px as f32 + 0.5) / t as f32, (py as f32 + 0.5) / t as f32);
                if inside(u, v) {
                    let i = ((cy as usize * t + py) * self.width + cx as usize * t + px) * 3;
                    self.pixels[i..i + 3].copy_from_slice(&rgb);
                }
            }
        }
    }

    /// MiniGrid's `highlight_img`: blend 30% towards white.
    fn highlight(&mut self, cx: i32, cy: i32) {
        let t = self.tile;
        for py in 0..t {
            let row = ((cy as usize * t + py) * self.width + cx as usize * t) * 3;
            for v in &mut self.pixels[row..row + t * 3] {
                *v = (f32::from(*v) + (255.0 - f32::from(*v)) * 0.3).min(255.0) as u8;
            }
        }
    }
}

fn rect(x0: f32, x1: f32, y0: f32, y1: f32) -> impl Fn(f32, f32) -> bool {
    move |u, v| u >= x0 && u <= x1 && v >= y0 && v <= y1
}

fn draw_object(canvas: &mut Canvas, x: i32, y: i32, cell: Cell) {
    let c = rgb(cell[1]);
    let dark = c.map(|v| (f32::from(v) * 0.45) as u8);
    match cell[0] {
        object::WALL => canvas.fill(x, y, c, |_, _| true),
        object::DOOR => match cell[2] {
            door_state::OPEN => {
                canvas.fill(x, y, c, rect(0.88, 1.0, 0.0, 1.0));
                canvas.fill(x, y, [0, 0, 0], rect(0.92, 0.96, 0.04, 0.96));
            }
            door_state::LOCKED => {
                canvas.fill(x, y, c, |_, _| true);
                canvas.fill(x, y, dark, rect(0.06, 0.94, 0.06, 0.94));
                canvas.fill(x, y, c, rect(0.52, 0.75, 0.50, 0.56));
            }
            _ => {
                canvas.fill(x, y, c, |_, _| true);
                canvas.fill(x, y, [0, 0, 0], rect(0.04, 0.96, 0.04, 0.96));
                canvas.fill(x, y, c, rect(0.08, 0.92, 0.08, 0.92));
                canvas.fill(x, y, [0, 0, 0], rect(0.12, 0.88, 0.12, 0.88));
                canvas.fill(x, y, c, |u, v| {
                    (u - 0.75).powi(2) + (v - 0.5).powi(2) <= 0.0064
                });
            }
        },
        object::KEY => {
            canvas.fill(x, y, c, rect(0.50, 0.63, 0.31, 0.88));
            canvas.fill(x, y, c, rect(0.38, 0.50, 0.59, 0.66));
            canvas.fill(x, y, c, rect(0.38, 0.50, 0.81, 0.88));
            canvas.fill(x, y, c, |u, v| {
                (u - 0.56).powi(2) + (v - 0.28).powi(2) <= 0.0361
            });
            canvas.fill(x, y, [0, 0, 0], |u, v| {
                (u - 0.56).powi(2) + (v - 0.28).powi(2) <= 0.0064
            });
        }
        object::BOX => {
            canvas.fill(x, y, c, rect(0.12, 0.88, 0.12, 0.88));
            canvas.fill(x, y, [0, 0, 0], rect(0.18, 0.82, 0.18, 0.82));
            canvas.fill(x, y, c, rect(0.16, 0.84, 0.47, 0.53));
        }
        object::BALL => canvas.fill(x, y, c, |u, v| {
            (u - 0.5).powi(2) + (v - 0.5).powi(2) <= 0.0961
        }),
        object::EMPTY => {}
        _ => canvas.fill(x, y, c, rect(0.0, 1.0, 0.0, 1.0)),
    }
}

/// The red agent triangle of MiniGrid's `render_tile`, pointing along `dir`.
fn draw_agent(canvas: &mut Canvas, x: i32, y: i32, dir: u8) {
    let theta = std::f32::consts::FRAC_PI_2 * f32::from(dir);
    let (s, c) = theta.sin_cos();
    let (a, b, d) = ((0.12f32, 0.19f32), (0.87f32, 0.50f32), (0.12f32, 0.81f32));
    canvas.fill(x, y, [255, 0, 0], move |u, v| {
        // Rotate the query point back by -theta around the centre, then test the east triangle.
        let (du, dv) = (u - 0.5, v - 0.5);
        let (pu, pv) = (0.5 + du * c + dv * s, 0.5 - du * s + dv * c);
        let side =
            |p: (f32, f32), q: (f32, f32)| (q.0 - p.0) * (pv - p.1) - (q.1 - p.1) * (pu - p.0);
        let (s1, s2, s3) = (side(a, b), side(b, d), side(d, a));
        (s1 >= 0.0 && s2 >= 0.0 && s3 >= 0.0) || (s1 <= 0.0 && s2 <= 0.0 && s3 <= 0.0)
    });
}

/// The whole grid as a PNG (`tile` pixels per cell), the agent's visible cells highlighted.
pub fn render_png(env: &DoorKey, tile: usize) -> Result<Vec<u8>, png::EncodingError> {
    let size = env.size();
    let tile = tile.max(4);
    let width = size as usize * tile;
    let mut canvas = Canvas {
        width,
        pixels: vec![0; width * width * 3],
        tile,
    };
    // The cells the agent sees, mapped back onto the world as `get_full_render` does.
    let mut cells = [[[0u8; 3]; VIEW_SIZE]; VIEW_SIZE];
    for (vx, column) in cells.iter_mut().enumerate() {
        for (vy, cell) in column.iter_mut().enumerate() {
            let [x, y] = view_to_world(env.agent_pos(), env.direction(), vx, vy);
            *cell = env.cell(x, y);
        }
    }
    let mask = process_vis(&cells);
    for y in 0..size {
        for x in 0..size {
            canvas.fill(x, y, [100, 100, 100], |u, v| u <= 0.031 || v <= 0.031);
            draw_object(&mut canvas, x, y, env.cell(x, y));
            if [x, y] == env.agent_pos() {
                draw_agent(&mut canvas, x, y, env.direction());
            }
        }
    }
    for (vx, column) in mask.iter().enumerate() {
        for (vy, &seen) in column.iter().enumerate() {
            let [x, y] = view_to_world(env.agent_pos(), env.direction(), vx, vy);
            if seen && x >= 0 && y >= 0 && x < size && y < size {
                canvas.highlight(x, y);
            }
        }
    }
    let mut bytes = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut bytes, width as u32, width as u32);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header()?;
        writer.write_image_data(&canvas.pixels)?;
    }
    Ok(bytes)
}
