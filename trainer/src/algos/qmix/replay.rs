//! QMIX's episode replay buffer ([`super`]): whole episodes in a ring, stored as the
//! env's small integers (i8 observations and states, bit-packed masks), sampled in batches, and
//! written to `replay.bin` with every checkpoint so a resume is exact.

#[allow(unused_imports)]
use super::*;
#[allow(unused_imports)]
use super::*;

/// One stored episode of length `len` (observations, states and masks have `len + 1` steps).
pub(super) struct StoredEpisode {
    pub(super) len: usize,
    pub(super) obs: Vec<i8>,
    pub(super) state: Vec<i8>,
    pub(super) avail: Vec<bool>,
    pub(super) actions: Vec<Action>,
    pub(super) reward: Vec<f32>,
    pub(super) terminated: bool,
}

/// A ring buffer of episodes.
pub(super) struct Replay {
    pub(super) eps: Vec<StoredEpisode>,
    pub(super) cap: usize,
    pub(super) next: usize,
}

impl Replay {
    pub(super) fn push(&mut self, e: StoredEpisode) {
        if self.eps.len() < self.cap {
            self.eps.push(e);
        } else {
            self.eps[self.next] = e;
        }
        self.next = (self.next + 1) % self.cap;
    }
}

impl Replay {
    /// The buffer as bytes (what [`REPLAY_FILE`] holds after its step tag): `cap`, `next`, the
    /// episode count (u32 LE each), then per episode its length, `terminated`, the i8
    /// observations and states, the action masks packed 8 per byte, the actions and the f32
    /// rewards, each array preceded by its element count (u32 LE). About 37 KB per episode of
    /// T = 128 with the default grid (22.4 KB observations, 13.7 KB states).
    pub(super) fn encode(&self) -> Vec<u8> {
        let mut b = Vec::new();
        let u32le = |b: &mut Vec<u8>, x: usize| b.extend_from_slice(&(x as u32).to_le_bytes());
        u32le(&mut b, self.cap);
        u32le(&mut b, self.next);
        u32le(&mut b, self.eps.len());
        for e in &self.eps {
            u32le(&mut b, e.len);
            b.push(u8::from(e.terminated));
            for bytes in [
                e.obs.iter().map(|&v| v as u8).collect::<Vec<u8>>(),
                e.state.iter().map(|&v| v as u8).collect(),
            ] {
                u32le(&mut b, bytes.len());
                b.extend_from_slice(&bytes);
            }
            u32le(&mut b, e.avail.len());
            for chunk in e.avail.chunks(8) {
                b.push(
                    chunk
                        .iter()
                        .enumerate()
                        .fold(0u8, |acc, (k, &ok)| acc | (u8::from(ok) << k)),
                );
            }
            u32le(&mut b, e.actions.len());
            b.extend_from_slice(&e.actions);
            u32le(&mut b, e.reward.len());
            for r in &e.reward {
                b.extend_from_slice(&r.to_le_bytes());
            }
        }
        b
    }

    /// Inverse of [`Replay::encode`]; a truncated buffer, or one whose arrays do not fit `d`,
    /// is an error naming `path`.
    pub(super) fn decode(bytes: &[u8], cap: usize, d: Dims, path: &Path) -> Result<Self> {
        let bad = |msg: &str| TrainerError::BadRun {
            path: path.to_path_buf(),
            msg: format!("replay buffer: {msg}"),
        };
        let mut at = 0usize;
        let mut take = |n: usize| -> Result<&[u8]> {
            let s = bytes.get(at..at + n).ok_or_else(|| bad("truncated"))?;
            at += n;
            Ok(s)
        };
        macro_rules! u32le {
            () => {
                u32::from_le_bytes(take(4)?.try_into().expect("4 bytes")) as usize
            };
        }
        let (saved_cap, next, n) = (u32le!(), u32le!(), u32le!());
        if saved_cap != cap || n > cap || next >= cap.max(1) {
            return Err(bad(&format!(
                "capacity {saved_cap}, next {next}, {n} episodes; this run's capacity is {cap}"
            )));
        }
        let mut eps = Vec::with_capacity(n);
        for _ in 0..n {
            let len = u32le!();
            let terminated = take(1)?[0] != 0;
            let k = u32le!();
            let obs: Vec<i8> = take(k)?.iter().map(|&v| v as i8).collect();
            let k = u32le!();
            let state: Vec<i8> = take(k)?.iter().map(|&v| v as i8).collect();
            let k = u32le!();
            let packed = take(k.div_ceil(8))?;
            let avail: Vec<bool> = (0..k).map(|i| packed[i / 8] >> (i % 8) & 1 == 1).collect();
            let k = u32le!();
            let actions = take(k)?.to_vec();
            let k = u32le!();
            let reward: Vec<f32> = take(4 * k)?
                .chunks(4)
                .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
                .collect();
            let (n, steps) = (d.n_agents, len + 1);
            if obs.len() != steps * n * d.obs_dim
                || state.len() != steps * d.state_dim
                || avail.len() != steps * n * d.n_actions
                || actions.len() != len * n
                || reward.len() != len
            {
                return Err(bad(&format!(
                    "an episode's arrays do not match its length {len} and this run's sizes"
                )));
            }
            eps.push(StoredEpisode {
                len,
                obs,
                state,
                avail,
                actions,
                reward,
                terminated,
            });
        }
        if at != bytes.len() {
            return Err(bad("trailing bytes"));
        }
        Ok(Replay { eps, cap, next })
    }
}

pub(super) fn to_i8(x: &[f32]) -> impl Iterator<Item = i8> + '_ {
    x.iter().map(|&v| v.round().clamp(-128.0, 127.0) as i8)
}
