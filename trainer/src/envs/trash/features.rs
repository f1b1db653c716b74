//! Trash-Grid's input features for GMAH's networks: the egocentric, distance-sorted transform
//! of a robot's raw observation ([`egocentric`]; a documented deviation, the paper feeds the
//! normalised observation, see [`crate::gmah::trash`]) and the episode's [`SlotKinds`].
//!
//! The egocentric features tell small trash from split pieces, which the raw observation does
//! not (both read type 1). Which slots can hold a split piece is a property of the episode, not
//! of the slot index: [`SlotKinds`] carries it (see its docs for the precise rule).

use gmah_env::trash_grid::TrashGrid;

use crate::error::{Result, TrainerError};

/// Which trash slots of one episode started big (bit `s`: slot `s`), so a slot reading type 1
/// is labelled "small" or "split piece" correctly whatever the slot order.
///
/// Definition: slot `s` is a *big slot* of an episode iff it reads type 2 in the episode's
/// first observation (the one at reset, step 0, before any action; every trash is on the grid
/// then and nothing is split, so each slot reads 1 or 2, and every agent's observation gives
/// the same answer). During the episode a slot reading type 1 is a split piece iff it is a big
/// slot, and small trash otherwise; a slot reading type 2 is big trash and 0 is gone, whatever
/// its kind. This is the env's own `TrashSlot::was_big`, which is how [`SlotKinds::from_env`]
/// reads it when the environment is at hand.
///
/// Seeded layouts (`TrashLayout::generate`) put the K1 small trash in the first slots, so
/// their kinds are [`SlotKinds::seeded`]; explicit layouts (JSON, `gmah-env trash layout`) may
/// list big trash first. A caller that cannot see the first observation of an episode (e.g. a
/// node that joined mid-episode) falls back to [`SlotKinds::seeded`]: exact for seeded
/// layouts, and the features' behaviour of the committed checkpoints.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SlotKinds {
    big: u64,
}

/// Most slots a [`SlotKinds`] (and [`egocentric`]) handles.
pub const MAX_SLOTS: usize = 64;

impl SlotKinds {
    /// The kinds of a seeded layout of `n_trash` slots whose first `n_small` are small.
    pub fn seeded(n_trash: usize, n_small: usize) -> Self {
        let mut big = 0u64;
        for s in n_small..n_trash.min(MAX_SLOTS) {
            big |= 1 << s;
        }
        SlotKinds { big }
    }

    /// The kinds read off an episode's first (reset) observation `raw` of `n_agents` agents
    /// and `n_trash` slots (SPEC §2.1 layout). Refuses an observation that is too short, has
    /// too many slots, or has a slot reading other than 1 or 2 (not a reset observation: at
    /// reset every trash lies on the grid).
    pub fn from_reset_observation(raw: &[f32], n_agents: usize, n_trash: usize) -> Result<Self> {
        if n_trash > MAX_SLOTS {
            return Err(TrainerError::Config(format!(
                "{n_trash} trash slots exceed the {MAX_SLOTS} the features handle"
            )));
        }
        let base = 4 * n_agents;
        if raw.len() < base + 3 * n_trash {
            return Err(TrainerError::Config(format!(
                "observation has {} values, {n_agents} agents and {n_trash} trash slots need at \
                 least {}",
                raw.len(),
                base + 3 * n_trash
            )));
        }
        let mut big = 0u64;
        for s in 0..n_trash {
            let t = raw[base + 3 * s + 2];
            if t == 2.0 {
                big |= 1 << s;
            } else if t != 1.0 {
                return Err(TrainerError::Config(format!(
                    "not an episode's first observation: trash slot {s} reads type {t} (at reset \
                     every slot reads 1 small or 2 big)"
                )));
            }
        }
        Ok(SlotKinds { big })
    }

    /// The kinds of the episode `env` is running (its slots' `was_big`; the same as
    /// [`SlotKinds::from_reset_observation`] on its first observation, at any step).
    pub fn from_env(env: &TrashGrid) -> Self {
        let mut big = 0u64;
        for (s, slot) in env.trash().iter().enumerate().take(MAX_SLOTS) {
            if slot.was_big {
                big |= 1 << s;
            }
        }
        SlotKinds { big }
    }

    /// Whether slot `s` started big (its type-1 reading is a split piece).
    pub fn is_big(&self, s: usize) -> bool {
        s < MAX_SLOTS && self.big & (1 << s) != 0
    }

    /// The bitmask (bit `s`: slot `s` started big).
    pub fn bits(&self) -> u64 {
        self.big
    }
}

/// Width of [`egocentric`]'s output for an observation of `n_agents` agents, `n_trash` slots
/// and `n_station` station cells.
pub fn egocentric_dim(n_agents: usize, n_trash: usize, n_station: usize) -> usize {
    egocentric_dim_with(n_agents, n_trash, n_station, None)
}

/// Width of [`egocentric_with`]'s output: one more value per trash slot with `contest`.
pub fn egocentric_dim_with(
    n_agents: usize,
    n_trash: usize,
    n_station: usize,
    contest: Option<&Contest>,
) -> usize {
    let per_trash = if contest.is_some() { 6 } else { 5 };
    7 + 4 * n_agents.saturating_sub(1) + per_trash * n_trash + 2 * n_station
}

/// The "who is nearer" features of issue 13's allocation variant (ours, beyond the paper):
/// each trash entry of [`egocentric_with`] gets a sixth value, `contested`, saying whether
/// another robot that can still collect (its load below `capacity`) is nearer to that trash
/// than this robot (Manhattan distance): 1 if one is strictly nearer, 0.5 if the nearest other
/// is as near, 0 otherwise. It is read from the robot's own observation (other robots'
/// positions and loads are in it), so a deployed robot computes it as training did; what to do
/// with it is left to the learned levels. The paper's robots see the same facts but would have
/// to learn the comparison; without it two robots often walk to the same trash (the scripted
/// team avoids that by an explicit matching, see `gmah_env::trash_grid::scripted`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Contest {
    /// The robots' carrying capacity (a full robot collects nothing, so it contests nothing).
    pub capacity: u8,
    /// Sort the trash entries uncontested first (then by distance), instead of by distance
    /// alone.
    pub free_first: bool,
}

/// Rotates `(drow, dcol)` into the frame of an agent heading `dir` (0 east, 1 south, 2 west,
/// 3 north): `(ahead, right)`.
pub fn rotate(dr: f32, dc: f32, dir: u8) -> (f32, f32) {
    match dir & 3 {
        0 => (dc, dr),
        1 => (dr, -dc),
        2 => (-dc, -dr),
        _ => (-dr, dc),
    }
}

/// The egocentric, sorted features of a raw Trash-Grid observation (SPEC §2.1 layout:
/// `n_agents` agents, `n_trash` slots, then station cells) of an episode whose slots started
/// as `kinds` says:
/// - self `[row, col, load, one_hot(dir) (4)]`;
/// - each other agent in id order `(ahead, right, load, (dir_other - dir) mod 4)`;
/// - the trash still on the grid, nearest first (Manhattan distance, ties by slot), each
///   `(ahead, right, small, big, split_piece)`, then zeros for the slots that are gone (type 2
///   is big; type 1 is a split piece in a big slot of `kinds`, small trash otherwise);
/// - each station cell `(ahead, right)`.
///
/// Relative vectors are turned into the agent's frame (`ahead` along its heading, `right` to its
/// right), so one behaviour serves all headings, and the sorting puts "the nearest trash" in a
/// fixed place. `out` is [`egocentric_dim`] long.
pub fn egocentric(
    raw: &[f32],
    n_agents: usize,
    n_trash: usize,
    kinds: &SlotKinds,
    out: &mut [f32],
) {
    egocentric_with(raw, n_agents, n_trash, kinds, None, out)
}

/// [`egocentric`], with the [`Contest`] value appended to each trash entry when `contest` is
/// given (out is [`egocentric_dim_with`] long).
pub fn egocentric_with(
    raw: &[f32],
    n_agents: usize,
    n_trash: usize,
    kinds: &SlotKinds,
    contest: Option<&Contest>,
    out: &mut [f32],
) {
    let dir = raw[3].clamp(0.0, 3.0) as u8;
    out[..3].copy_from_slice(&raw[..3]);
    for k in 0..4 {
        out[3 + k] = if usize::from(dir) == k { 1.0 } else { 0.0 };
    }
    let mut o = 7;
    let mut i = 4;
    for _ in 1..n_agents {
        let (a, r) = rotate(raw[i], raw[i + 1], dir);
        out[o] = a;
        out[o + 1] = r;
        out[o + 2] = raw[i + 2];
        out[o + 3] = ((raw[i + 3] as i32 - i32::from(dir)).rem_euclid(4)) as f32;
        o += 4;
        i += 4;
    }
    // (contest rank, distance, slot): the rank is 0 unless `free_first` sorts by it.
    let mut order = [(0u8, 0u32, 0usize); MAX_SLOTS];
    let mut contested = [0.0f32; MAX_SLOTS];
    let mut m = 0;
    for s in 0..n_trash.min(MAX_SLOTS) {
        let t = raw[i + 3 * s + 2];
        if t > 0.0 {
            let (dr, dc) = (raw[i + 3 * s], raw[i + 3 * s + 1]);
            let d = (dr.abs() + dc.abs()) as u32;
            let mut rank = 0u8;
            if let Some(c) = contest {
                contested[s] = contest_value(raw, n_agents, dr, dc, d, c.capacity);
                if c.free_first {
                    rank = (contested[s] * 2.0) as u8;
                }
            }
            order[m] = (rank, d, s);
            m += 1;
        }
    }
    order[..m].sort_unstable();
    let per_trash = if contest.is_some() { 6 } else { 5 };
    for &(_, _, s) in &order[..m] {
        let (dr, dc, t) = (raw[i + 3 * s], raw[i + 3 * s + 1], raw[i + 3 * s + 2]);
        let (a, r) = rotate(dr, dc, dir);
        out[o] = a;
        out[o + 1] = r;
        let split = kinds.is_big(s);
        out[o + 2] = if t == 1.0 && !split { 1.0 } else { 0.0 };
        out[o + 3] = if t == 2.0 { 1.0 } else { 0.0 };
        out[o + 4] = if t == 1.0 && split { 1.0 } else { 0.0 };
        if contest.is_some() {
            out[o + 5] = contested[s];
        }
        o += per_trash;
    }
    for _ in m..n_trash {
        out[o..o + per_trash].fill(0.0);
        o += per_trash;
    }
    i += 3 * n_trash;
    while i + 1 < raw.len() {
        let (a, r) = rotate(raw[i], raw[i + 1], dir);
        out[o] = a;
        out[o + 1] = r;
        o += 2;
        i += 2;
    }
}

/// The [`Contest`] value of the trash at `(dr, dc)` from this robot (distance `d`): the
/// other agents' entries of `raw` (SPEC §2.1: `(drow, dcol, load, dir)` relative to self)
/// give their distance to it, `(dr - drow_j, dc - dcol_j)`.
fn contest_value(raw: &[f32], n_agents: usize, dr: f32, dc: f32, d: u32, capacity: u8) -> f32 {
    let mut best = 0.0f32;
    for j in 1..n_agents {
        let e = &raw[4 * j..4 * j + 4];
        if e[2] >= f32::from(capacity) {
            continue;
        }
        let dj = ((dr - e[0]).abs() + (dc - e[1]).abs()) as u32;
        if dj < d {
            return 1.0;
        }
        if dj == d {
            best = 0.5;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A raw observation for 2 agents, 3 trash slots (first 1 small), 1 station cell.
    fn raw(dir: f32, trash: [[f32; 3]; 3]) -> Vec<f32> {
        let mut v = vec![4.0, 4.0, 1.0, dir, 1.0, -1.0, 0.0, 2.0];
        for t in trash {
            v.extend(t);
        }
        v.extend([4.0, 5.0]);
        v
    }

    #[test]
    fn egocentric_rotates_sorts_and_types() {
        assert_eq!(egocentric_dim(2, 3, 1), 7 + 4 + 15 + 2);
        let mut out = vec![0.0; egocentric_dim(2, 3, 1)];
        // Facing east: trash 2 cols east is 2 ahead; facing south, 2 rows south is 2 ahead.
        let trash = [[0.0, 2.0, 1.0], [0.0, 0.0, 0.0], [1.0, 0.0, 2.0]];
        let seeded = SlotKinds::seeded(3, 1);
        egocentric(&raw(0.0, trash), 2, 3, &seeded, &mut out);
        assert_eq!(&out[..7], &[4.0, 4.0, 1.0, 1.0, 0.0, 0.0, 0.0]);
        // Other agent at (+1, -1) facing north: for an east-facing agent that is 1 behind-left
        // -> ahead -1, right +1; relative heading (3 - 0) mod 4 = 3.
        assert_eq!(&out[7..11], &[-1.0, 1.0, 0.0, 2.0]);
        // Nearest first: the big trash at (+1, 0) (distance 1: right 1), then the small (ahead 2),
        // then the gone slot as zeros.
        assert_eq!(&out[11..16], &[0.0, 1.0, 0.0, 1.0, 0.0]);
        assert_eq!(&out[16..21], &[2.0, 0.0, 1.0, 0.0, 0.0]);
        assert_eq!(&out[21..26], &[0.0; 5]);
        // Station (+4, +5) facing east: ahead 5, right 4.
        assert_eq!(&out[26..28], &[5.0, 4.0]);
        egocentric(
            &raw(1.0, [[2.0, 0.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]),
            2,
            3,
            &seeded,
            &mut out,
        );
        assert_eq!(&out[11..13], &[2.0, 0.0]);
        // A split piece (a big slot of a seeded layout reading type 1).
        egocentric(
            &raw(3.0, [[0.0, 0.0, 0.0], [0.0, 1.0, 1.0], [0.0, 0.0, 0.0]]),
            2,
            3,
            &seeded,
            &mut out,
        );
        // Facing north, (0, +1) is to the right.
        assert_eq!(&out[11..16], &[0.0, 1.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn contest_marks_trash_another_robot_that_can_collect_is_nearer_to() {
        // 3 agents: self at (4, 4) facing east, empty; agent 1 at (+1, +1), empty; agent 2 at
        // (0, -3), full (load 3 = capacity: it contests nothing).
        let mut raw = vec![4.0, 4.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, -3.0, 3.0, 0.0];
        // T0 small at (+1, 0): self 1, agent 1 also 1 -> a tie, 0.5. T1 big at (0, -2): self 2,
        // agent 1 4, agent 2 1 but full -> 0. T2 small at (+2, +1): self 3, agent 1 1 -> 1.
        raw.extend([1.0, 0.0, 1.0, 0.0, -2.0, 2.0, 2.0, 1.0, 1.0]);
        raw.extend([4.0, 5.0]);
        let kinds = SlotKinds::seeded(3, 1);
        let by_distance = Contest {
            capacity: 3,
            free_first: false,
        };
        let dim = egocentric_dim_with(3, 3, 1, Some(&by_distance));
        assert_eq!(dim, 7 + 8 + 18 + 2);
        let mut out = vec![9.0; dim];
        egocentric_with(&raw, 3, 3, &kinds, Some(&by_distance), &mut out);
        // Nearest first (T0, T1, T2), each (ahead, right, small, big, split, contested).
        assert_eq!(&out[15..21], &[0.0, 1.0, 1.0, 0.0, 0.0, 0.5]);
        assert_eq!(&out[21..27], &[-2.0, 0.0, 0.0, 1.0, 0.0, 0.0]);
        assert_eq!(&out[27..33], &[1.0, 2.0, 0.0, 0.0, 1.0, 1.0]);
        assert_eq!(&out[33..35], &[5.0, 4.0]);
        // Uncontested first: T1, then the tie T0, then T2.
        let free_first = Contest {
            free_first: true,
            ..by_distance
        };
        egocentric_with(&raw, 3, 3, &kinds, Some(&free_first), &mut out);
        assert_eq!(&out[15..21], &[-2.0, 0.0, 0.0, 1.0, 0.0, 0.0]);
        assert_eq!(&out[21..27], &[0.0, 1.0, 1.0, 0.0, 0.0, 0.5]);
        assert_eq!(&out[27..33], &[1.0, 2.0, 0.0, 0.0, 1.0, 1.0]);
        // Agent 2 with room again contests T1 (distance 1 < 2).
        raw[10] = 2.0;
        egocentric_with(&raw, 3, 3, &kinds, Some(&by_distance), &mut out);
        assert_eq!(out[26], 1.0);
        // Without contest the features are the plain egocentric ones.
        let mut plain = vec![0.0; egocentric_dim(3, 3, 1)];
        egocentric(&raw, 3, 3, &kinds, &mut plain);
        assert_eq!(&plain[15..20], &out[15..20]);
    }

    /// The small / big / split flags of the trash at (0, +1), the only one on the grid.
    fn flags_of(trash: [[f32; 3]; 3], kinds: &SlotKinds) -> [f32; 3] {
        let mut out = vec![0.0; egocentric_dim(2, 3, 1)];
        egocentric(&raw(0.0, trash), 2, 3, kinds, &mut out);
        [out[13], out[14], out[15]]
    }

    #[test]
    fn slot_kinds_come_from_the_first_observation_not_the_slot_index() {
        // An explicit layout listing the big trash first: slot 0 big, slots 1, 2 small.
        let first = raw(0.0, [[0.0, 1.0, 2.0], [2.0, 2.0, 1.0], [3.0, 3.0, 1.0]]);
        let kinds = SlotKinds::from_reset_observation(&first, 2, 3).unwrap();
        assert_eq!(kinds.bits(), 0b001);
        assert!(kinds.is_big(0) && !kinds.is_big(1) && !kinds.is_big(2));
        // Slot 0 after a Split reads type 1: a split piece, not small trash.
        let split = [[0.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]];
        assert_eq!(flags_of(split, &kinds), [0.0, 0.0, 1.0]);
        // The seeded fallback (first slot small) gets exactly this case wrong.
        assert_eq!(flags_of(split, &SlotKinds::seeded(3, 1)), [1.0, 0.0, 0.0]);
        // Slot 2 (a high index, small in this episode) reading type 1 is small trash.
        let small = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 1.0, 1.0]];
        assert_eq!(flags_of(small, &kinds), [1.0, 0.0, 0.0]);
        assert_eq!(flags_of(small, &SlotKinds::seeded(3, 1)), [0.0, 0.0, 1.0]);
        // Big trash reads big whatever the kinds.
        let big = [[0.0, 1.0, 2.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]];
        assert_eq!(flags_of(big, &kinds), [0.0, 1.0, 0.0]);

        // A seeded reset observation gives the seeded kinds (the committed checkpoints' input).
        let seeded_first = raw(0.0, [[0.0, 1.0, 1.0], [2.0, 2.0, 2.0], [3.0, 3.0, 2.0]]);
        assert_eq!(
            SlotKinds::from_reset_observation(&seeded_first, 2, 3).unwrap(),
            SlotKinds::seeded(3, 1)
        );
        assert_eq!(SlotKinds::seeded(3, 1).bits(), 0b110);
        // Not a reset observation (a slot gone) and too short an observation are refused.
        let gone = raw(0.0, [[0.0, 0.0, 0.0], [2.0, 2.0, 1.0], [3.0, 3.0, 2.0]]);
        let err = SlotKinds::from_reset_observation(&gone, 2, 3).unwrap_err();
        assert!(err.to_string().contains("slot 0 reads type 0"), "{err}");
        let err = SlotKinds::from_reset_observation(&first[..10], 2, 3).unwrap_err();
        assert!(err.to_string().contains("10 values"), "{err}");
    }
}
