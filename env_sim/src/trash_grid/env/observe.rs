//! The allocation-free observation writers of [`TrashGrid`] (SPEC §2.1 layout): the head (the
//! agents), the tail (trash slots and station cells) portable and in AVX blocks with the same
//! bits.

use super::*;

impl TrashGrid {
    /// Writes the head of agent `agent`'s observation (its own `(row, col, load, dir)`, then
    /// the other agents' relative ones, SPEC §2.1 layout) into `out[..4 * n_agents]` and returns
    /// its `(row, col)`. Every entry is a small integer, so each subtraction here and in the
    /// tail is exact. (The agents are converted where they are read: a stack array of them,
    /// made once per env, stalled on store-to-load forwarding.)
    #[inline(always)]
    pub(super) fn write_head(&self, agent: usize, out: &mut [f32]) -> (f32, f32) {
        let n = self.n_agents;
        let agents = &self.agents[..n];
        let f = |a: &AgentState| {
            [
                f32::from(a.row),
                f32::from(a.col),
                f32::from(a.load),
                f32::from(a.dir),
            ]
        };
        let me = f(&agents[agent]);
        let (sr, sc) = (me[0], me[1]);
        let (own, others) = out[..4 * n].split_at_mut(4);
        own.copy_from_slice(&me);
        // The other agents in id order, skipping `agent`: the k-th is agent k, or k + 1 from
        // `agent` on (one loop of n - 1 trips for every agent, so its branch predicts well).
        for (k, o) in others.chunks_exact_mut(4).enumerate() {
            let a = f(&agents[k + usize::from(k >= agent)]);
            o[0] = a[0] - sr;
            o[1] = a[1] - sc;
            o[2] = a[2];
            o[3] = a[3];
        }
        (sr, sc)
    }

    /// Writes the tail (`tail_len` entries) of the observation of an agent at `(sr, sc)`.
    #[inline(always)]
    pub(super) fn write_tail_portable(&self, sr: f32, sc: f32, out: &mut [f32]) {
        let abs = &self.tail_abs[..];
        let (row, col) = (&self.tail_row[..], &self.tail_col[..]);
        for (((o, &a), &r), &c) in out[..self.tail_len].iter_mut().zip(abs).zip(row).zip(col) {
            *o = a - r * sr - c * sc;
        }
    }

    /// [`Self::write_tail_portable`] in 8-wide AVX blocks with the same operations in the same
    /// order (`(abs - row * sr) - col * sc`, no FMA), hence the same bits: the full blocks,
    /// then one block ending exactly at `tail_len`, which overlaps the previous one and
    /// rewrites its entries with the same values.
    ///
    /// # Safety
    /// The CPU must support AVX.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    #[inline]
    pub(super) unsafe fn write_tail_avx(&self, sr: f32, sc: f32, out: &mut [f32]) {
        use std::arch::x86_64::{
            _mm256_loadu_ps, _mm256_mul_ps, _mm256_set1_ps, _mm256_storeu_ps, _mm256_sub_ps,
        };
        let len = self.tail_len;
        if len < W {
            self.write_tail_portable(sr, sc, out);
            return;
        }
        let out = &mut out[..len];
        let (vr, vc) = (_mm256_set1_ps(sr), _mm256_set1_ps(sc));
        let abs = &self.tail_abs[..];
        let (row, col) = (&self.tail_row[..], &self.tail_col[..]);
        let mut block = |s: usize| {
            // Every slice is at least s + W long (s + W <= len <= TAIL), checked here once.
            let (o, a, r, c) = (
                &mut out[s..s + W],
                &abs[s..s + W],
                &row[s..s + W],
                &col[s..s + W],
            );
            // SAFETY: each pointer starts a slice of W = 8 f32s; the loads and the store are
            // unaligned ones, which any address allows.
            unsafe {
                let a = _mm256_loadu_ps(a.as_ptr());
                let r = _mm256_mul_ps(_mm256_loadu_ps(r.as_ptr()), vr);
                let c = _mm256_mul_ps(_mm256_loadu_ps(c.as_ptr()), vc);
                _mm256_storeu_ps(o.as_mut_ptr(), _mm256_sub_ps(_mm256_sub_ps(a, r), c));
            }
        };
        let mut s = 0;
        while s + W <= len {
            block(s);
            s += W;
        }
        if s < len {
            block(len - W);
        }
    }

    /// [`ParallelEnv::write_observations`] compiled with AVX, so that the tail writer inlines.
    ///
    /// # Safety
    /// The CPU must support AVX.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    pub(super) unsafe fn write_observations_avx(&self, out: &mut [f32]) {
        let od = self.spec.observation_dim;
        for (agent, o) in out[..self.n_agents * od].chunks_exact_mut(od).enumerate() {
            let (sr, sc) = self.write_head(agent, o);
            // SAFETY: this function runs only where the CPU has AVX.
            unsafe { self.write_tail_avx(sr, sc, &mut o[4 * self.n_agents..]) };
        }
    }
}
