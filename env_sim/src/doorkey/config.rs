//! `DoorKeyConfig`: the few numbers DoorKey is built from (SPEC §2.2), serde + `Default`.

use serde::{Deserialize, Serialize};

use super::{MAX_SIZE, MIN_SIZE};
use crate::EnvError;

/// DoorKey's configuration. `Default` is the paper's DoorKey-8x8 with T = 256.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DoorKeyConfig {
    /// Grid side including the outer wall. 8 (MiniGrid-DoorKey-8x8, the paper); 5..=16 accepted.
    pub size: usize,
    /// Truncation horizon T. 256 (SPEC §2.2); the paper also runs T = 64.
    pub max_steps: u32,
    /// Probability that the box is placed in the agent's (left) room rather than the right room.
    /// 0.2 (the paper: 20% / 80%).
    pub box_in_agent_room_prob: f64,
}

impl Default for DoorKeyConfig {
    fn default() -> Self {
        Self {
            size: 8,
            max_steps: 256,
            box_in_agent_room_prob: 0.2,
        }
    }
}

impl DoorKeyConfig {
    /// Checks the ranges; every constructor calls it.
    pub fn validate(&self) -> Result<(), EnvError> {
        if !(MIN_SIZE..=MAX_SIZE).contains(&self.size) {
            return Err(EnvError::InvalidConfig(format!(
                "size {} is outside {MIN_SIZE}..={MAX_SIZE}",
                self.size
            )));
        }
        if self.max_steps == 0 {
            return Err(EnvError::InvalidConfig(
                "max_steps must be at least 1".into(),
            ));
        }
        if !(0.0..=1.0).contains(&self.box_in_agent_room_prob) {
            return Err(EnvError::InvalidConfig(format!(
                "box_in_agent_room_prob {} is outside 0..=1",
                self.box_in_agent_room_prob
            )));
        }
        Ok(())
    }
}
