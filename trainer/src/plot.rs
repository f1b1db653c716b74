//! Minimal PNG charts drawn pixel by pixel with the `png` crate and a built-in 5x7 bitmap font,
//! so plotting needs no system fonts and nothing is downloaded at build time: line charts (mean
//! curve with a shaded 95% band), interval charts (rliable's interval estimates), grid heatmaps (visitation counts) and labelled image sheets
//! (frames of an episode).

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

/// Colours for up to eight methods.
pub const PALETTE: [[u8; 3]; 8] = [
    [214, 39, 40],
    [31, 119, 180],
    [44, 160, 44],
    [255, 127, 14],
    [148, 103, 189],
    [127, 127, 127],
    [140, 86, 75],
    [0, 0, 0],
];

const W: usize = 800;
const H: usize = 500;
const L: usize = 70; // left margin
const R: usize = 20;
const T: usize = 56;
const B: usize = 50;

struct Canvas {
    w: usize,
    h: usize,
    px: Vec<u8>,
}

impl Canvas {
    fn new(w: usize, h: usize) -> Self {
        Canvas {
            w,
            h,
            px: vec![255; w * h * 3],
        }
    }

    fn blend(&mut self, x: i64, y: i64, c: [u8; 3], alpha: f32) {
        if x < 0 || y < 0 || x as usize >= self.w || y as usize >= self.h {
            return;
        }
        let i = (y as usize * self.w + x as usize) * 3;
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
        '>' => [16, 8, 4, 2, 4, 8, 16],
        '<' => [1, 2, 4, 8, 4, 2, 1],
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

/// A y range covering the finite `values` whose 5 grid steps are round numbers (1, 2, 2.5, 4
/// or 5 times a power of ten); `fallback` when there is nothing finite.
pub fn nice_range(values: impl IntoIterator<Item = f64>, fallback: (f64, f64)) -> (f64, f64) {
    let (lo, hi) = values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return fallback;
    }
    let span = (hi - lo).max(1e-9);
    let raw = span / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    for m in [1.0, 2.0, 2.5, 4.0, 5.0, 10.0, 20.0] {
        let step = m * mag;
        let start = (lo / step).floor() * step;
        if start + 5.0 * step >= hi {
            return (start, start + 5.0 * step);
        }
    }
    (lo, hi)
}

/// Where a chart's legend goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Legend {
    /// Inside the plot, bottom right.
    Inside,
    /// In a column right of the plot (for many series, whose legend would hide curves).
    Right,
}

/// Width of the legend column of [`Legend::Right`]: each name starts 26 px into the column
/// (after its colour line) in 12 px glyphs, so 15 characters fit (the longest Trash-Grid rows,
/// `MAPPO-FEATURES` and `GMAH-NOTRIGGER`, have 14).
const LEGEND_W: usize = 210;

/// Draws `series` into a PNG at `path`, y clamped to `[y_min, y_max]`.
pub fn line_chart(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    (y_min, y_max): (f64, f64),
    legend: Legend,
) -> Result<()> {
    let legend_right = legend == Legend::Right;
    let mut cv = Canvas::new(if legend_right { W + LEGEND_W } else { W }, H);
    let x_max = series
        .iter()
        .flat_map(|s| s.x.iter().copied())
        .fold(1.0f64, f64::max);
    // The x axis starts at 0 unless a series reaches below it (e.g. a performance profile over
    // normalised scores).
    let x_min = series
        .iter()
        .flat_map(|s| s.x.iter().copied())
        .filter(|x| x.is_finite())
        .fold(0.0f64, f64::min);
    let (pw, ph) = ((W - L - R) as f64, (H - T - B) as f64);
    let sx = |x: f64| L as f64 + (x - x_min) / (x_max - x_min) * pw;
    let sy = |y: f64| T as f64 + (1.0 - (y.clamp(y_min, y_max) - y_min) / (y_max - y_min)) * ph;
    let grey = [200, 200, 200];
    let black = [0, 0, 0];
    for k in 0..=5 {
        let y = y_min + (y_max - y_min) * k as f64 / 5.0;
        cv.line(L as f64, sy(y), (W - R) as f64, sy(y), grey, 1);
        cv.text(8, sy(y) as i64 - 7, &fmt_tick(y), black, 2);
        let x = x_min + (x_max - x_min) * k as f64 / 5.0;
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
        let (x, y) = if legend_right {
            ((W - R + 16) as i64, (T + 18 * k) as i64)
        } else {
            ((W - R - 190) as i64, (H - B - 20 - 18 * k) as i64)
        };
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
    cv.save(path)
}

/// One row of an [`interval_chart`]: a point estimate and its interval.
#[derive(Debug, Clone)]
pub struct IntervalRow {
    pub label: String,
    pub color: [u8; 3],
    pub point: f64,
    pub lower: f64,
    pub upper: f64,
}

/// rliable-style interval estimates: one row per entry, its interval as a shaded bar and its
/// point estimate as a dark tick, on a shared x axis `[x_min, x_max]` (a dashed vertical line at
/// `reference`, e.g. 0.5 for probabilities of improvement).
pub fn interval_chart(
    path: &Path,
    title: &str,
    x_label: &str,
    rows: &[IntervalRow],
    (x_min, x_max): (f64, f64),
    reference: Option<f64>,
) -> Result<()> {
    const LABEL_W: usize = 200;
    const ROW_H: usize = 34;
    let h = T + B + ROW_H * rows.len().max(1);
    let mut cv = Canvas::new(W, h);
    let (x0, x1) = (LABEL_W as f64, (W - R) as f64);
    let sx = |x: f64| x0 + (x.clamp(x_min, x_max) - x_min) / (x_max - x_min) * (x1 - x0);
    let grey = [200, 200, 200];
    let black = [0, 0, 0];
    for k in 0..=5 {
        let x = x_min + (x_max - x_min) * k as f64 / 5.0;
        cv.line(sx(x), T as f64, sx(x), (h - B) as f64, grey, 1);
        cv.text(
            sx(x) as i64 - 12,
            (h - B + 8) as i64,
            &fmt_tick(x),
            black,
            2,
        );
    }
    if let Some(r) = reference {
        let mut y = T as f64;
        while y < (h - B) as f64 {
            cv.line(sx(r), y, sx(r), (y + 6.0).min((h - B) as f64), black, 1);
            y += 12.0;
        }
    }
    for (i, row) in rows.iter().enumerate() {
        let y = (T + ROW_H * i + 6) as i64;
        cv.text(8, y + 4, &row.label, black, 2);
        if !(row.lower.is_finite() && row.upper.is_finite() && row.point.is_finite()) {
            continue;
        }
        let (a, b) = (sx(row.lower).round() as i64, sx(row.upper).round() as i64);
        for x in a..=b.max(a + 1) {
            for yy in y..y + (ROW_H as i64 - 12) {
                cv.blend(x, yy, row.color, 0.45);
            }
        }
        let p = sx(row.point);
        cv.line(p, y as f64, p, (y + ROW_H as i64 - 13) as f64, black, 3);
    }
    cv.line(x0, (h - B) as f64, x1, (h - B) as f64, black, 2);
    cv.text(L as i64, 8, title, black, 2);
    cv.text((W / 2) as i64 - 40, (h - 20) as i64, x_label, black, 2);
    cv.save(path)
}

impl Canvas {
    fn rect(&mut self, x0: i64, y0: i64, w: i64, h: i64, c: [u8; 3]) {
        for y in y0..y0 + h {
            for x in x0..x0 + w {
                self.blend(x, y, c, 1.0);
            }
        }
    }

    fn save(&self, path: &Path) -> Result<()> {
        let file = std::fs::File::create(path).map_err(|e| TrainerError::io(path, e))?;
        let mut enc =
            png::Encoder::new(std::io::BufWriter::new(file), self.w as u32, self.h as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Best);
        let mut wr = enc
            .write_header()
            .map_err(|e| TrainerError::io(path, std::io::Error::other(e)))?;
        wr.write_image_data(&self.px)
            .map_err(|e| TrainerError::io(path, std::io::Error::other(e)))?;
        Ok(())
    }
}

/// A grid heatmap: `counts[r * cols + c]` shaded from white (0) to `color` (the maximum), each
/// cell labelled with its count; cells where `outline(r, c)` holds get a dark border (e.g. a
/// station), and a title and a caption go above and below.
#[allow(clippy::too_many_arguments)]
pub fn heatmap(
    path: &Path,
    title: &str,
    caption: &str,
    rows: usize,
    cols: usize,
    counts: &[u64],
    color: [u8; 3],
    outline: &dyn Fn(usize, usize) -> bool,
) -> Result<()> {
    if rows == 0 || cols == 0 || counts.len() != rows * cols {
        return Err(TrainerError::Config(format!(
            "heatmap {}: {} counts for a {rows} x {cols} grid",
            path.display(),
            counts.len()
        )));
    }
    const CELL: usize = 44;
    let (top, margin) = (36usize, 12usize);
    let w = (cols * CELL + 2 * margin).max(6 * 2 * title.len() + 2 * margin);
    let h = top + rows * CELL + 40;
    let mut cv = Canvas::new(w, h);
    let max = counts.iter().copied().max().unwrap_or(0).max(1) as f32;
    let black = [0, 0, 0];
    for r in 0..rows {
        for c in 0..cols {
            let n = counts[r * cols + c];
            let (x0, y0) = ((margin + c * CELL) as i64, (top + r * CELL) as i64);
            // Square-root shading so rarely visited cells stay visible next to the hot spots.
            let a = (n as f32 / max).sqrt();
            for y in y0..y0 + CELL as i64 {
                for x in x0..x0 + CELL as i64 {
                    cv.blend(x, y, color, a);
                }
            }
            let border = if outline(r, c) {
                black
            } else {
                [190, 190, 190]
            };
            let bw = if outline(r, c) { 3 } else { 1 };
            cv.rect(x0, y0, CELL as i64, bw, border);
            cv.rect(x0, y0 + CELL as i64 - bw, CELL as i64, bw, border);
            cv.rect(x0, y0, bw, CELL as i64, border);
            cv.rect(x0 + CELL as i64 - bw, y0, bw, CELL as i64, border);
            let label = fmt_tick(n as f64);
            let ink = if a > 0.6 { [255, 255, 255] } else { black };
            let lw = 6 * label.len() as i64 - 1;
            cv.text(
                x0 + (CELL as i64 - lw) / 2,
                y0 + CELL as i64 / 2 - 3,
                &label,
                ink,
                1,
            );
        }
    }
    cv.text(margin as i64, 10, title, black, 2);
    cv.text(
        margin as i64,
        (top + rows * CELL + 14) as i64,
        caption,
        black,
        1,
    );
    cv.save(path)
}

/// One picture of an [`image_sheet`]: RGB8 pixels, row-major.
#[derive(Debug, Clone)]
pub struct Tile {
    pub label: String,
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
}

/// Lays `tiles` out `per_row` to a row, each with its label above it, under a title.
pub fn image_sheet(path: &Path, title: &str, tiles: &[Tile], per_row: usize) -> Result<()> {
    let (Some(first), true) = (tiles.first(), per_row > 0) else {
        return Err(TrainerError::Config(format!(
            "image sheet {}: no tiles",
            path.display()
        )));
    };
    let (tw, th) = (first.width, first.height);
    if tiles
        .iter()
        .any(|t| t.width != tw || t.height != th || t.rgb.len() != tw * th * 3)
    {
        return Err(TrainerError::Config(format!(
            "image sheet {}: tiles differ in size",
            path.display()
        )));
    }
    let (gap, label_h, top) = (8usize, 14usize, 30usize);
    let n_rows = tiles.len().div_ceil(per_row);
    let cols = per_row.min(tiles.len());
    let w = gap + cols * (tw + gap);
    let h = top + n_rows * (label_h + th + gap);
    let mut cv = Canvas::new(w, h);
    let black = [0, 0, 0];
    for (k, t) in tiles.iter().enumerate() {
        let x0 = gap + (k % per_row) * (tw + gap);
        let y0 = top + (k / per_row) * (label_h + th + gap);
        cv.text(x0 as i64, y0 as i64, &t.label, black, 1);
        for y in 0..th {
            let src = &t.rgb[y * tw * 3..(y + 1) * tw * 3];
            let dst = ((y0 + label_h + y) * w + x0) * 3;
            cv.px[dst..dst + tw * 3].copy_from_slice(src);
        }
    }
    cv.text(gap as i64, 8, title, black, 2);
    cv.save(path)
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
        line_chart(
            &p,
            "TEST",
            "FRAMES",
            "RETURN",
            &[s],
            (0.0, 1.0),
            Legend::Inside,
        )
        .unwrap();
        let bytes = std::fs::read(&p).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        assert_eq!(fmt_tick(250000.0), "250K");
        assert_eq!(fmt_tick(1e6), "1M");
        // -4.6..8.1 -> span 12.7, raw step 2.54 -> 2.5 does not reach 8.1 from -5 (7.5), 4 does
        // from -8: -8..12.
        assert_eq!(nice_range([-4.6, 8.1, f64::NAN], (0.0, 1.0)), (-8.0, 12.0));
        assert_eq!(nice_range([0.1, 0.95], (0.0, 1.0)), (0.0, 1.0));
        assert_eq!(nice_range([f64::NAN], (0.0, 1.0)), (0.0, 1.0));
        let p = std::env::temp_dir().join(format!("gmah-plot-r-{}.png", std::process::id()));
        let s = Series {
            name: "A".into(),
            color: PALETTE[1],
            x: vec![0.0, 1.0],
            mean: vec![0.5; 2],
            lo: vec![0.5; 2],
            hi: vec![0.5; 2],
        };
        line_chart(&p, "T", "X", "Y", &[s], (0.0, 1.0), Legend::Right).unwrap();
        let dec = png::Decoder::new(std::fs::File::open(&p).unwrap());
        assert_eq!(dec.read_info().unwrap().info().width as usize, W + LEGEND_W);
        let _ = std::fs::remove_file(&p);
    }

    #[test]
    fn heatmap_and_sheet_pixels() {
        let dir = std::env::temp_dir().join(format!("gmah-plot-h-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("h.png");
        heatmap(
            &p,
            "H",
            "C",
            2,
            3,
            &[0, 1, 4, 0, 0, 0],
            [200, 0, 0],
            &|_, _| false,
        )
        .unwrap();
        let dec = png::Decoder::new(std::fs::File::open(&p).unwrap());
        let mut rd = dec.read_info().unwrap();
        let mut buf = vec![0; rd.output_buffer_size()];
        let info = rd.next_frame(&mut buf).unwrap();
        let px = |x: usize, y: usize| {
            let i = (y * info.width as usize + x) * 3;
            [buf[i], buf[i + 1], buf[i + 2]]
        };
        // Cell (0, 2) holds the maximum: full colour near its corner; cell (0, 0) stays white.
        assert_eq!(px(12 + 2 * 44 + 4, 36 + 4), [200, 0, 0]);
        assert_eq!(px(12 + 4, 36 + 4), [255, 255, 255]);
        assert!(heatmap(&p, "H", "C", 2, 3, &[0; 5], [0; 3], &|_, _| false).is_err());
        let tile = |v: u8| Tile {
            label: "T=1".into(),
            width: 2,
            height: 2,
            rgb: vec![v; 12],
        };
        let q = dir.join("s.png");
        image_sheet(&q, "S", &[tile(7), tile(9), tile(11)], 2).unwrap();
        let dec = png::Decoder::new(std::fs::File::open(&q).unwrap());
        let mut rd = dec.read_info().unwrap();
        let mut buf = vec![0; rd.output_buffer_size()];
        let info = rd.next_frame(&mut buf).unwrap();
        // Tile k sits at x = 8 + (k % 2) * 10, y = 30 + (k / 2) * 24 + 14.
        let at = |x: usize, y: usize| buf[(y * info.width as usize + x) * 3];
        assert_eq!((info.width, info.height), (28, 30 + 2 * 24));
        assert_eq!(at(8, 44), 7);
        assert_eq!(at(18, 45), 9);
        assert_eq!(at(9, 69), 11);
        let bad = Tile {
            width: 3,
            ..tile(0)
        };
        assert!(image_sheet(&q, "S", &[tile(1), bad], 2).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
