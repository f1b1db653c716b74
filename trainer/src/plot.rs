//! Minimal PNG line charts (mean curve with a shaded 95% band), drawn pixel by pixel with the
//! `png` crate and a built-in 5x7 bitmap font, so plotting needs no system fonts and nothing is
//! downloaded at build time.

use std::path::Path;

use crate::error::{Result, TrainerError};

/// One curve: `mean[i]` at `x[i]`, band `[lo[i], hi[i]]` (NaN points are skipped).
#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub color: [u8; 3],
    pub x: Vec<f64>,
    pub mean: Vec<f64>,
    pub lo: Vec<f64>,
    pub hi: Vec<f64>,
}

/// Colours for up to six methods.
pub const PALETTE: [[u8; 3]; 6] = [
    [214, 39, 40],
    [31, 119, 180],
    [44, 160, 44],
    [255, 127, 14],
    [148, 103, 189],
    [127, 127, 127],
];

const W: usize = 800;
const H: usize = 500;
const L: usize = 70; // left margin
const R: usize = 20;
const T: usize = 56;
const B: usize = 50;

struct Canvas {
    px: Vec<u8>,
}

impl Canvas {
    fn new() -> Self {
        Canvas {
            px: vec![255; W * H * 3],
        }
    }

    fn blend(&mut self, x: i64, y: i64, c: [u8; 3], alpha: f32) {
        if x < 0 || y < 0 || x as usize >= W || y as usize >= H {
            return;
        }
        let i = (y as usize * W + x as usize) * 3;
        for (p, &ck) in self.px[i..i + 3].iter_mut().zip(&c) {
            *p = (*p as f32 * (1.0 - alpha) + ck as f32 * alpha).round() as u8;
        }
    }

    fn line(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, c: [u8; 3], width: i64) {
        let steps = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            let (x, y) = (x0 + (x1 - x0) * t, y0 + (y1 - y0) * t);
            for dx in 0..width {
                for dy in 0..width {
                    self.blend(
                        x.round() as i64 + dx - width / 2,
                        y.round() as i64 + dy - width / 2,
                        c,
                        1.0,
                    );
                }
            }
        }
    }

    fn text(&mut self, x: i64, y: i64, s: &str, c: [u8; 3], scale: i64) {
        let mut cx = x;
        for ch in s.chars() {
            let g = glyph(ch.to_ascii_uppercase());
            for (row, bits) in g.iter().enumerate() {
                for col in 0..5 {
                    if bits & (1 << (4 - col)) != 0 {
                        for sx in 0..scale {
                            for sy in 0..scale {
                                self.blend(
                                    cx + col * scale + sx,
                                    y + row as i64 * scale + sy,
                                    c,
                                    1.0,
                                );
                            }
                        }
                    }
                }
            }
            cx += 6 * scale;
        }
    }
}

/// A 5x7 glyph: 7 rows, low 5 bits each (bit 4 = leftmost). Unknown characters are blank.
fn glyph(c: char) -> [u8; 7] {
    match c {
        '0' => [14, 17, 19, 21, 25, 17, 14],
        '1' => [4, 12, 4, 4, 4, 4, 14],
        '2' => [14, 17, 1, 2, 4, 8, 31],
        '3' => [31, 2, 4, 2, 1, 17, 14],
        '4' => [2, 6, 10, 18, 31, 2, 2],
        '5' => [31, 16, 30, 1, 1, 17, 14],
        '6' => [6, 8, 16, 30, 17, 17, 14],
        '7' => [31, 1, 2, 4, 8, 8, 8],
        '8' => [14, 17, 17, 14, 17, 17, 14],
        '9' => [14, 17, 17, 15, 1, 2, 12],
        '.' => [0, 0, 0, 0, 0, 12, 12],
        '-' => [0, 0, 0, 31, 0, 0, 0],
        '=' => [0, 0, 31, 0, 31, 0, 0],
        '(' => [2, 4, 8, 8, 8, 4, 2],
        ')' => [8, 4, 2, 2, 2, 4, 8],
        '%' => [24, 25, 2, 4, 8, 19, 3],
        '/' => [0, 1, 2, 4, 8, 16, 0],
        ',' => [0, 0, 0, 0, 12, 4, 8],
        ':' => [0, 12, 12, 0, 12, 12, 0],
        'A' => [14, 17, 17, 31, 17, 17, 17],
        'B' => [30, 17, 17, 30, 17, 17, 30],
        'C' => [14, 17, 16, 16, 16, 17, 14],
        'D' => [28, 18, 17, 17, 17, 18, 28],
        'E' => [31, 16, 16, 30, 16, 16, 31],
        'F' => [31, 16, 16, 30, 16, 16, 16],
        'G' => [14, 17, 16, 23, 17, 17, 15],
        'H' => [17, 17, 17, 31, 17, 17, 17],
        'I' => [14, 4, 4, 4, 4, 4, 14],
        'J' => [7, 2, 2, 2, 2, 18, 12],
        'K' => [17, 18, 20, 24, 20, 18, 17],
        'L' => [16, 16, 16, 16, 16, 16, 31],
        'M' => [17, 27, 21, 21, 17, 17, 17],
        'N' => [17, 17, 25, 21, 19, 17, 17],
        'O' => [14, 17, 17, 17, 17, 17, 14],
        'P' => [30, 17, 17, 30, 16, 16, 16],
        'Q' => [14, 17, 17, 17, 21, 18, 13],
        'R' => [30, 17, 17, 30, 20, 18, 17],
        'S' => [15, 16, 16, 14, 1, 1, 30],
        'T' => [31, 4, 4, 4, 4, 4, 4],
        'U' => [17, 17, 17, 17, 17, 17, 14],
        'V' => [17, 17, 17, 17, 17, 10, 4],
        'W' => [17, 17, 17, 21, 21, 21, 10],
        'X' => [17, 17, 10, 4, 10, 17, 17],
        'Y' => [17, 17, 17, 10, 4, 4, 4],
        'Z' => [31, 1, 2, 4, 8, 16, 31],
        _ => [0; 7],
    }
}

fn fmt_tick(v: f64) -> String {
    if v.abs() >= 1e6 {
        format!("{}M", trim(v / 1e6))
    } else if v.abs() >= 1e3 {
        format!("{}K", trim(v / 1e3))
    } else {
        trim(v)
    }
}

fn trim(v: f64) -> String {
    let s = format!("{v:.2}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// Draws `series` into a PNG at `path`, y clamped to `[y_min, y_max]`.
pub fn line_chart(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    y_min: f64,
    y_max: f64,
) -> Result<()> {
    let mut cv = Canvas::new();
    let x_max = series
        .iter()
        .flat_map(|s| s.x.iter().copied())
        .fold(1.0f64, f64::max);
    let (pw, ph) = ((W - L - R) as f64, (H - T - B) as f64);
    let sx = |x: f64| L as f64 + x / x_max * pw;
    let sy = |y: f64| T as f64 + (1.0 - (y.clamp(y_min, y_max) - y_min) / (y_max - y_min)) * ph;
    let grey = [200, 200, 200];
    let black = [0, 0, 0];
    for k in 0..=5 {
        let y = y_min + (y_max - y_min) * k as f64 / 5.0;
        cv.line(L as f64, sy(y), (W - R) as f64, sy(y), grey, 1);
        cv.text(8, sy(y) as i64 - 7, &fmt_tick(y), black, 2);
        let x = x_max * k as f64 / 5.0;
        cv.line(sx(x), T as f64, sx(x), (H - B) as f64, grey, 1);
        cv.text(
            sx(x) as i64 - 12,
            (H - B + 8) as i64,
            &fmt_tick(x),
            black,
            2,
        );
    }
    cv.line(
        L as f64,
        (H - B) as f64,
        (W - R) as f64,
        (H - B) as f64,
        black,
        2,
    );
    cv.line(L as f64, T as f64, L as f64, (H - B) as f64, black, 2);
    // Bands first (translucent), then the mean lines on top.
    for s in series {
        for i in 0..s.x.len() {
            let (lo, hi) = (s.lo[i], s.hi[i]);
            if lo.is_nan() || hi.is_nan() {
                continue;
            }
            let x0 = sx(s.x[i]);
            let x1 = if i + 1 < s.x.len() {
                sx(s.x[i + 1])
            } else {
                x0 + 1.0
            };
            for x in x0.round() as i64..x1.round().max(x0.round() + 1.0) as i64 {
                for y in sy(hi).round() as i64..=sy(lo).round() as i64 {
                    cv.blend(x, y, s.color, 0.18);
                }
            }
        }
    }
    for s in series {
        for i in 1..s.x.len() {
            let (a, b) = (s.mean[i - 1], s.mean[i]);
            if a.is_nan() || b.is_nan() {
                continue;
            }
            cv.line(sx(s.x[i - 1]), sy(a), sx(s.x[i]), sy(b), s.color, 2);
        }
    }
    cv.text(L as i64, 8, title, black, 2);
    cv.text((W / 2) as i64 - 40, (H - 20) as i64, x_label, black, 2);
    cv.text(8, T as i64 - 16, y_label, black, 1);
    for (k, s) in series.iter().enumerate() {
        let y = (H - B - 20 - 18 * k) as i64;
        let x = (W - R - 190) as i64;
        cv.line(
            x as f64,
            y as f64 + 6.0,
            x as f64 + 24.0,
            y as f64 + 6.0,
            s.color,
            3,
        );
        cv.text(x + 30, y, &s.name, black, 2);
    }
    let file = std::fs::File::create(path).map_err(|e| TrainerError::io(path, e))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), W as u32, H as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.set_compression(png::Compression::Best);
    let mut wr = enc
        .write_header()
        .map_err(|e| TrainerError::io(path, std::io::Error::other(e)))?;
    wr.write_image_data(&cv.px)
        .map_err(|e| TrainerError::io(path, std::io::Error::other(e)))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_a_png() {
        let p = std::env::temp_dir().join(format!("gmah-plot-{}.png", std::process::id()));
        let s = Series {
            name: "PPO".into(),
            color: PALETTE[0],
            x: vec![0.0, 1e5, 2e5],
            mean: vec![0.1, 0.5, f64::NAN],
            lo: vec![0.0, 0.4, f64::NAN],
            hi: vec![0.2, 0.6, f64::NAN],
        };
        line_chart(&p, "TEST", "FRAMES", "RETURN", &[s], 0.0, 1.0).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        assert_eq!(fmt_tick(250000.0), "250K");
        assert_eq!(fmt_tick(1e6), "1M");
    }
}
