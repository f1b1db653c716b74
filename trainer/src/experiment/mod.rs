//! The paper's experiments as commands: [`doorkey`] (GMAH-adapt, GMAH-no, PPO and A2C on
//! DoorKey, `gmah-train experiment doorkey`) and [`trash`] (GMAH against the MARL baselines,
//! `gmah-train experiment trash`). They train through the algorithms' own entry points as
//! child runs and evaluate through [`crate::registry`]; nothing below imports them.

pub mod doorkey;
pub mod trash;
