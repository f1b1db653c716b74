//! The baselines, one algorithm per file. Single-agent DoorKey: [`ppo`] (also the update
//! GMAH's levels train with) and [`a2c`], on the flat policy of [`flat`]. Trash-Grid MARL: [`mappo`], [`ippo`], [`coma`] and
//! [`qmix`], sharing the actor, input scaling and run plumbing of [`marl`].

pub mod a2c;
pub mod coma;
pub mod flat;
pub mod ippo;
pub mod mappo;
pub mod marl;
pub mod ppo;
pub mod qmix;
