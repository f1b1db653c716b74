//! `uint8[100] cells`: a fixed-size array, which CDR writes without a length prefix (as a serde
//! tuple). serde only derives arrays up to 32 elements, hence this newtype.

use serde::de::{Error as _, SeqAccess, Visitor};
use serde::ser::SerializeTuple;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// Number of cells of the 10 x 10 Trash-Grid (`GridState.cells`).
pub const N_CELLS: usize = 100;

/// Cell codes in row-major order (0 empty, 1 agent, 2 small, 3 big, 4 station).
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct Cells(pub [u8; N_CELLS]);

impl Default for Cells {
    fn default() -> Self {
        Cells([0; N_CELLS])
    }
}

impl std::fmt::Debug for Cells {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // One row per line reads like the grid.
        let rows: Vec<String> = self
            .0
            .chunks(10)
            .map(|row| row.iter().map(|c| char::from(b'0' + c % 10)).collect())
            .collect();
        f.debug_tuple("Cells").field(&rows).finish()
    }
}

impl Serialize for Cells {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let mut tuple = serializer.serialize_tuple(N_CELLS)?;
        for cell in &self.0 {
            tuple.serialize_element(cell)?;
        }
        tuple.end()
    }
}

impl<'de> Deserialize<'de> for Cells {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct CellsVisitor;
        impl<'de> Visitor<'de> for CellsVisitor {
            type Value = Cells;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                write!(f, "{N_CELLS} uint8 cell codes")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Cells, A::Error> {
                let mut cells = [0u8; N_CELLS];
                for (i, cell) in cells.iter_mut().enumerate() {
                    *cell = seq
                        .next_element()?
                        .ok_or_else(|| A::Error::invalid_length(i, &self))?;
                }
                Ok(Cells(cells))
            }
        }
        deserializer.deserialize_tuple(N_CELLS, CellsVisitor)
    }
}
