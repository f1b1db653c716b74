//! Trash-Grid layouts: the JSON form (`{"agents":[[row,col,dir],...],"trash":[[row,col,"small"|"big"],...],"max_steps":128}`),
//! its validation, and seeded generation.
//!
//! Seeded generation (deterministic, the same on every platform): a `ChaCha8Rng` seeded with
//! `seed_from_u64(seed)`; the candidate cells are the spawn block (rows 3..=7 x cols 0..=8 by
//! default) minus station cells and agent start cells, in row-major order; slot `i` for
//! `i in 0..K1+K2` is drawn by one step of a partial Fisher–Yates shuffle
//! (`j = rng.gen_range(i as u32..n as u32)`, swap candidates `i` and `j`, take candidate `i`).
//! The first K1 slots are small, the rest big. Agents start at the configured cells and headings.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::config::{TrashGridConfig, MAX_CELLS, MAX_SIDE};
use crate::api::EnvError;

/// What a trash item is now: small (carriable) or big (must be split first).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TrashKind {
    Small,
    Big,
}

impl TrashKind {
    /// The layout-JSON spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            TrashKind::Small => "small",
            TrashKind::Big => "big",
        }
    }
}

/// An agent's place in a layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AgentPlacement {
    pub row: u8,
    pub col: u8,
    /// 0 east, 1 south, 2 west, 3 north.
    pub dir: u8,
}

/// A trash item's place in a layout; its index in [`TrashLayout::trash`] is its slot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrashPlacement {
    pub row: u8,
    pub col: u8,
    pub kind: TrashKind,
}

/// A complete starting configuration of an episode. Serialises to and from the layout JSON;
/// deserialising checks the shape (directions, kinds, non-negative coordinates, unknown keys),
/// [`TrashLayout::validate`] checks it against a configuration (grid, station, counts, overlaps).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "RawLayout", into = "RawLayout")]
pub struct TrashLayout {
    /// One per agent, in agent-id order.
    pub agents: Vec<AgentPlacement>,
    /// One per trash slot, in slot (observation) order.
    pub trash: Vec<TrashPlacement>,
    /// T of the episode this layout starts (128 when the JSON leaves it out).
    pub max_steps: u32,
}

fn default_max_steps() -> i64 {
    128
}

/// The JSON shape, before any checking.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLayout {
    agents: Vec<(i64, i64, i64)>,
    trash: Vec<(i64, i64, String)>,
    #[serde(default = "default_max_steps")]
    max_steps: i64,
}

fn coordinate(what: &str, axis: &str, v: i64) -> Result<u8, String> {
    u8::try_from(v)
        .ok()
        .filter(|&v| usize::from(v) < MAX_SIDE)
        .ok_or_else(|| format!("{what}: {axis} {v} is off the grid"))
}

impl TryFrom<RawLayout> for TrashLayout {
    type Error = String;

    fn try_from(raw: RawLayout) -> Result<Self, String> {
        let mut agents = Vec::with_capacity(raw.agents.len());
        for (i, &(r, c, d)) in raw.agents.iter().enumerate() {
            let what = format!("agents[{i}] = [{r},{c},{d}]");
            let row = coordinate(&what, "row", r)?;
            let col = coordinate(&what, "col", c)?;
            let dir = u8::try_from(d).ok().filter(|&d| d <= 3).ok_or_else(|| {
                format!("{what}: direction {d} is not 0 (east), 1 (south), 2 (west) or 3 (north)")
            })?;
            agents.push(AgentPlacement { row, col, dir });
        }
        let mut trash = Vec::with_capacity(raw.trash.len());
        for (i, (r, c, k)) in raw.trash.iter().enumerate() {
            let what = format!("trash[{i}] = [{r},{c},{k:?}]");
            let row = coordinate(&what, "row", *r)?;
            let col = coordinate(&what, "col", *c)?;
            let kind = match k.as_str() {
                "small" => TrashKind::Small,
                "big" => TrashKind::Big,
                _ => return Err(format!("{what}: kind {k:?} is not \"small\" or \"big\"")),
            };
            trash.push(TrashPlacement { row, col, kind });
        }
        let max_steps = u32::try_from(raw.max_steps)
            .ok()
            .filter(|&t| t >= 1)
            .ok_or_else(|| format!("max_steps = {} must be in 1..={}", raw.max_steps, u32::MAX))?;
        Ok(TrashLayout {
            agents,
            trash,
            max_steps,
        })
    }
}

impl From<TrashLayout> for RawLayout {
    fn from(l: TrashLayout) -> Self {
        RawLayout {
            agents: l
                .agents
                .iter()
                .map(|a| (a.row.into(), a.col.into(), a.dir.into()))
                .collect(),
            trash: l
                .trash
                .iter()
                .map(|t| (t.row.into(), t.col.into(), t.kind.as_str().to_owned()))
                .collect(),
            max_steps: l.max_steps.into(),
        }
    }
}

impl TrashLayout {
    /// Parses layout JSON and validates it against `config`; the error says what is wrong.
    pub fn from_json(json: &str, config: &TrashGridConfig) -> Result<Self, EnvError> {
        let layout: TrashLayout =
            serde_json::from_str(json).map_err(|e| EnvError::InvalidLayout(e.to_string()))?;
        layout.validate(config)?;
        Ok(layout)
    }

    /// The layout as one line of JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("a layout always serialises (plain numbers and strings)")
    }

    /// Checks the layout against `config`: N agents, K1 small and K2 big trash, every cell on
    /// the grid, no trash in the station, no two things on one cell, directions 0..=3,
    /// `max_steps >= 1`. The error names the offending entry.
    pub fn validate(&self, config: &TrashGridConfig) -> Result<(), EnvError> {
        let bad = |msg: String| Err(EnvError::InvalidLayout(msg));
        if self.agents.len() != config.n_agents() {
            return bad(format!(
                "expected {} agents, got {}",
                config.n_agents(),
                self.agents.len()
            ));
        }
        let smalls = self
            .trash
            .iter()
            .filter(|t| t.kind == TrashKind::Small)
            .count();
        let bigs = self.trash.len() - smalls;
        if smalls != usize::from(config.n_small) || bigs != usize::from(config.n_big) {
            return bad(format!(
                "expected {} small and {} big trash, got {smalls} small and {bigs} big",
                config.n_small, config.n_big
            ));
        }
        if self.max_steps == 0 {
            return bad("max_steps must be at least 1".into());
        }
        // Who occupies each cell so far, to name both sides of an overlap.
        let mut owner: [Option<(&str, usize)>; MAX_CELLS] = [None; MAX_CELLS];
        let things = self
            .agents
            .iter()
            .enumerate()
            .map(|(i, a)| ("agents", i, a.row, a.col, Some(a.dir)))
            .chain(
                self.trash
                    .iter()
                    .enumerate()
                    .map(|(i, t)| ("trash", i, t.row, t.col, None)),
            );
        for (what, i, row, col, dir) in things {
            if row >= config.rows || col >= config.cols {
                return bad(format!(
                    "{what}[{i}] at ({row},{col}) is off the {}x{} grid",
                    config.rows, config.cols
                ));
            }
            if let Some(d) = dir.filter(|&d| d > 3) {
                return bad(format!(
                    "{what}[{i}] has direction {d}; directions are 0 east, 1 south, 2 west, 3 north"
                ));
            }
            if what == "trash" && config.is_station(row, col) {
                return bad(format!(
                    "{what}[{i}] at ({row},{col}) is in the recycling station (rows {}..={}, cols {}..={})",
                    config.station_rows[0],
                    config.station_rows[1],
                    config.station_cols[0],
                    config.station_cols[1]
                ));
            }
            let cell = &mut owner[usize::from(row) * MAX_SIDE + usize::from(col)];
            if let Some((other, j)) = *cell {
                return bad(format!(
                    "{what}[{i}] at ({row},{col}) overlaps {other}[{j}]"
                ));
            }
            *cell = Some((what, i));
        }
        Ok(())
    }

    /// The layout seed `seed` generates under `config` (see the module docs for the procedure);
    /// an invalid `config` is refused.
    pub fn generate(seed: u64, config: &TrashGridConfig) -> Result<Self, EnvError> {
        config.validate()?;
        let mut agents = [AgentPlacement {
            row: 0,
            col: 0,
            dir: 0,
        }; super::config::MAX_AGENTS];
        let mut trash = [TrashPlacement {
            row: 0,
            col: 0,
            kind: TrashKind::Small,
        }; super::config::MAX_TRASH];
        let mut candidates = [0u8; MAX_CELLS];
        let n_candidates = spawn_candidates(config, &mut candidates);
        generate_into(
            seed,
            config,
            &candidates[..n_candidates],
            &mut agents,
            &mut trash,
        );
        Ok(TrashLayout {
            agents: agents[..config.n_agents()].to_vec(),
            trash: trash[..config.n_trash()].to_vec(),
            max_steps: config.max_steps,
        })
    }
}

/// Writes the spawn candidate cells (`row * 16 + col`, row-major) and returns their number.
pub(crate) fn spawn_candidates(config: &TrashGridConfig, out: &mut [u8; MAX_CELLS]) -> usize {
    let mut n = 0;
    for (r, c) in config.spawn_cells() {
        out[n] = (usize::from(r) * MAX_SIDE + usize::from(c)) as u8;
        n += 1;
    }
    n
}

/// The allocation-free core of seeded generation, used by `reset_in_place`.
pub(crate) fn generate_into(
    seed: u64,
    config: &TrashGridConfig,
    candidates: &[u8],
    agents: &mut [AgentPlacement],
    trash: &mut [TrashPlacement],
) {
    for (slot, &[row, col, dir]) in agents.iter_mut().zip(&config.agent_starts) {
        *slot = AgentPlacement { row, col, dir };
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut cells = [0u8; MAX_CELLS];
    let n = candidates.len();
    cells[..n].copy_from_slice(candidates);
    let n_small = usize::from(config.n_small);
    for i in 0..config.n_trash() {
        let j = rng.gen_range(i as u32..n as u32) as usize;
        cells.swap(i, j);
        let cell = usize::from(cells[i]);
        trash[i] = TrashPlacement {
            row: (cell / MAX_SIDE) as u8,
            col: (cell % MAX_SIDE) as u8,
            kind: if i < n_small {
                TrashKind::Small
            } else {
                TrashKind::Big
            },
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(json: &str) -> Result<TrashLayout, EnvError> {
        TrashLayout::from_json(json, &TrashGridConfig::default())
    }

    const GOOD: &str = r#"{"agents":[[0,0,1],[0,2,1],[0,4,1]],
        "trash":[[3,0,"small"],[3,1,"small"],[3,2,"small"],[3,3,"small"],[3,4,"small"],
                 [4,0,"big"],[4,1,"big"],[4,2,"big"],[4,3,"big"],[4,4,"big"]],"max_steps":64}"#;

    fn err_of(json: &str) -> String {
        match parse(json) {
            Err(EnvError::InvalidLayout(msg)) => msg,
            other => panic!("{json} gave {other:?}"),
        }
    }

    #[test]
    fn good_layout_round_trips() {
        let l = parse(GOOD).unwrap();
        assert_eq!(l.max_steps, 64);
        assert_eq!(
            l.trash[5],
            TrashPlacement {
                row: 4,
                col: 0,
                kind: TrashKind::Big
            }
        );
        assert_eq!(parse(&l.to_json()).unwrap(), l);
        assert!(l
            .to_json()
            .starts_with(r#"{"agents":[[0,0,1],[0,2,1],[0,4,1]],"trash":[[3,0,"small"]"#));
    }

    #[test]
    fn missing_max_steps_means_128_and_any_kind_order_is_allowed() {
        let json = GOOD
            .replace(r#","max_steps":64"#, "")
            .replace(
                r#"[3,0,"small"],[3,1,"small"]"#,
                r#"[3,0,"big"],[3,1,"small"]"#,
            )
            .replace(r#"[4,0,"big"]"#, r#"[4,0,"small"]"#);
        let l = parse(&json).unwrap();
        assert_eq!(l.max_steps, 128);
        assert_eq!(l.trash[0].kind, TrashKind::Big);
        // Trash may be anywhere outside the station, also outside the seeded spawn block.
        let json = GOOD.replace(r#"[3,0,"small"]"#, r#"[9,0,"small"]"#);
        assert_eq!(parse(&json).unwrap().trash[0].row, 9);
    }

    #[test]
    fn malformed_layouts_say_what_is_wrong() {
        let cases = [
            (
                GOOD.replace("[0,2,1]", "[0,0,1]"),
                "agents[1] at (0,0) overlaps agents[0]",
            ),
            (
                GOOD.replace(r#"[3,1,"small"]"#, r#"[0,2,"small"]"#),
                "trash[1] at (0,2) overlaps agents[1]",
            ),
            (
                GOOD.replace(r#"[3,1,"small"]"#, r#"[3,0,"small"]"#),
                "trash[1] at (3,0) overlaps trash[0]",
            ),
            (
                GOOD.replace(r#"[3,1,"small"]"#, r#"[10,1,"small"]"#),
                "trash[1] at (10,1) is off the 10x10 grid",
            ),
            (
                GOOD.replace(r#"[3,1,"small"]"#, r#"[-1,1,"small"]"#),
                "row -1 is off the grid",
            ),
            (
                GOOD.replace(r#"[3,1,"small"]"#, r#"[8,7,"small"]"#),
                "trash[1] at (8,7) is in the recycling station",
            ),
            (
                GOOD.replace(r#"[3,1,"small"]"#, r#"[3,1,"huge"]"#),
                "kind \"huge\" is not \"small\" or \"big\"",
            ),
            (GOOD.replace("[0,4,1]", "[0,4,7]"), "direction 7"),
            (GOOD.replace(",[0,4,1]", ""), "expected 3 agents, got 2"),
            (
                GOOD.replace(r#"[3,1,"small"]"#, r#"[3,1,"big"]"#),
                "expected 5 small and 5 big trash, got 4 small and 6 big",
            ),
            (GOOD.replace(r#",[4,4,"big"]"#, ""), "got 5 small and 4 big"),
            (
                GOOD.replace("\"max_steps\"", "\"max_step\""),
                "unknown field `max_step`",
            ),
            (GOOD.replace("64", "0"), "max_steps = 0"),
            (
                GOOD.replace(r#"[3,1,"small"]"#, r#"[3,1]"#),
                "invalid length",
            ),
            ("not json".to_string(), "expected"),
        ];
        for (json, needle) in cases {
            let msg = err_of(&json);
            assert!(msg.contains(needle), "{msg:?} should contain {needle:?}");
        }
    }

    #[test]
    fn seeded_layouts_follow_rule_9() {
        let config = TrashGridConfig::default();
        for seed in 0..200 {
            let l = TrashLayout::generate(seed, &config).unwrap();
            l.validate(&config).unwrap();
            assert_eq!(
                l,
                TrashLayout::generate(seed, &config).unwrap(),
                "deterministic"
            );
            assert_eq!(l.max_steps, 128);
            let starts: Vec<_> = l.agents.iter().map(|a| (a.row, a.col, a.dir)).collect();
            assert_eq!(starts, vec![(0, 0, 1), (0, 2, 1), (0, 4, 1)]);
            for (i, t) in l.trash.iter().enumerate() {
                assert!((3..=7).contains(&t.row) && t.col <= 8, "{t:?}");
                assert_eq!(t.kind == TrashKind::Small, i < 5);
            }
        }
        assert_ne!(
            TrashLayout::generate(1, &config).unwrap(),
            TrashLayout::generate(2, &config).unwrap()
        );
    }

    #[test]
    fn generating_from_an_invalid_config_is_refused() {
        let config = TrashGridConfig {
            spawn_rows: [3, 3],
            ..Default::default()
        };
        assert!(matches!(
            TrashLayout::generate(0, &config),
            Err(EnvError::InvalidConfig(_))
        ));
    }

    #[test]
    fn seeded_cells_are_uniform_over_the_spawn_block() {
        // 45 cells, 10 drawn per layout: every cell should be used about 2000 * 10 / 45 = 444
        // times; a 5-sigma band (sigma ~ 19) catches a biased draw.
        let config = TrashGridConfig::default();
        let mut counts = [0u32; MAX_CELLS];
        for seed in 0..2000 {
            for t in TrashLayout::generate(seed, &config).unwrap().trash {
                counts[usize::from(t.row) * MAX_SIDE + usize::from(t.col)] += 1;
            }
        }
        for (r, c) in config.spawn_cells() {
            let n = counts[usize::from(r) * MAX_SIDE + usize::from(c)];
            assert!((350..=540).contains(&n), "cell ({r},{c}) drawn {n} times");
        }
    }
}
