//! The DoorKey adapter (SPEC §2.2): the env factory every DoorKey trainer builds its pool
//! from, and single-agent evaluation ([`eval`]).

pub mod eval;

use gmah_env::doorkey::{DoorKey, DoorKeyConfig};

/// DoorKey factory for a horizon.
pub fn factory(max_steps: u32) -> impl Fn() -> crate::Result<DoorKey> {
    move || {
        Ok(DoorKey::new(DoorKeyConfig {
            max_steps,
            ..DoorKeyConfig::default()
        })?)
    }
}
