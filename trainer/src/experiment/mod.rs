//! The paper's experiments as commands: [`doorkey`] (GMAH-adapt, GMAH-no, PPO and A2C on
//! DoorKey, `gmah-train experiment doorkey`) and [`trash`] (GMAH against the MARL baselines,
//! `gmah-train experiment trash`). They train through the algorithms' own entry points as
//! child runs and evaluate through [`crate::registry`]; nothing below imports them.

pub mod doorkey;
pub mod trash;

use crate::plot::Series;
use crate::stats::MeanCi;

/// The mean curve of a method over `xs` with its 95% band (`points`: the mean and the number
/// of seeds at each x), also appended to `csv` as rows `method,x,mean,lo,hi,n`.
pub fn band_series(
    method: &str,
    color: [u8; 3],
    xs: &[f64],
    points: &[(MeanCi, usize)],
    csv: &mut String,
) -> Series {
    let mut s = Series {
        name: method.to_uppercase(),
        color,
        x: xs.to_vec(),
        mean: Vec::with_capacity(xs.len()),
        lo: Vec::with_capacity(xs.len()),
        hi: Vec::with_capacity(xs.len()),
    };
    for (x, (mc, n)) in xs.iter().zip(points) {
        let (lo, hi) = (mc.mean - mc.ci95, mc.mean + mc.ci95);
        csv.push_str(&format!(
            "{method},{x},{:.6},{lo:.6},{hi:.6},{n}\n",
            mc.mean
        ));
        s.mean.push(mc.mean);
        s.lo.push(lo);
        s.hi.push(hi);
    }
    s
}
