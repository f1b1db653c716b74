//! Generalised advantage estimation (Schulman et al. 2016) with terminated and truncated kept
//! apart, and a per-step discount so SMDP transitions (discount gamma^c) use the same code.
//!
//! Buffers are time-major, `[t * n_envs + env]`. For step t of one env:
//! `delta_t = r_t + discount_t * (1 - terminal_t) * next_value_t - value_t` and
//! `A_t = delta_t + discount_t * lambda * (1 - cut_t) * A_{t+1}`,
//! where `next_value_t` is the value of the state actually reached (on truncation: the final
//! observation's value, so truncation bootstraps), `terminal_t` means "no future" (a true
//! termination, or a subgoal achieved for the goal-conditioned low level), and `cut_t` means the
//! trajectory ends here (any episode or sub-episode end). The step after the last one is a cut.

/// One rollout's per-step inputs, each `n_steps * n_envs` long, time-major.
pub struct GaeInput<'a> {
    pub n_envs: usize,
    pub rewards: &'a [f32],
    pub values: &'a [f32],
    pub next_values: &'a [f32],
    pub terminal: &'a [bool],
    pub cut: &'a [bool],
    /// gamma for ordinary steps, gamma^c for an SMDP transition of c steps.
    pub discounts: &'a [f32],
}

/// Writes advantages and returns (`advantage + value`, the critic's target).
pub fn gae(input: &GaeInput, lambda: f32, advantages: &mut [f32], returns: &mut [f32]) {
    let n = input.n_envs;
    let len = input.rewards.len();
    debug_assert!(n > 0 && len.is_multiple_of(n));
    let steps = len / n;
    for env in 0..n {
        let mut next_adv = 0.0f32;
        for t in (0..steps).rev() {
            let i = t * n + env;
            let d = input.discounts[i];
            let bootstrap = if input.terminal[i] {
                0.0
            } else {
                input.next_values[i]
            };
            let delta = input.rewards[i] + d * bootstrap - input.values[i];
            let carry = if input.cut[i] { 0.0 } else { next_adv };
            let adv = delta + d * lambda * carry;
            advantages[i] = adv;
            returns[i] = adv + input.values[i];
            next_adv = adv;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(terminal: [bool; 3], cut: [bool; 3], next_values: [f32; 3]) -> (Vec<f32>, Vec<f32>) {
        let mut a = vec![0.0; 3];
        let mut r = vec![0.0; 3];
        gae(
            &GaeInput {
                n_envs: 1,
                rewards: &[1.0, 0.0, 2.0],
                values: &[0.5, 1.0, 1.5],
                next_values: &next_values,
                terminal: &terminal,
                cut: &cut,
                discounts: &[0.9; 3],
            },
            0.5,
            &mut a,
            &mut r,
        );
        (a, r)
    }

    fn close(a: &[f32], b: &[f32]) {
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() < 1e-5, "{a:?} vs {b:?}");
        }
    }

    // gamma = 0.9, lambda = 0.5, r = [1, 0, 2], V = [0.5, 1.0, 1.5], V(next) = [1.0, 1.5, 2.0].
    // delta2 = 2 + 0.9*2.0 - 1.5 = 2.3; delta1 = 0 + 0.9*1.5 - 1 = 0.35; delta0 = 1 + 0.9 - 0.5 = 1.4
    // A2 = 2.3; A1 = 0.35 + 0.45*2.3 = 1.385; A0 = 1.4 + 0.45*1.385 = 2.02325.
    #[test]
    fn no_episode_end() {
        let (a, r) = run([false; 3], [false; 3], [1.0, 1.5, 2.0]);
        close(&a, &[2.02325, 1.385, 2.3]);
        close(&r, &[2.52325, 2.385, 3.8]);
    }

    // Terminated at step 1: delta1 = 0 - 1 = -1, A1 = -1 (no carry); A0 = 1.4 + 0.45*(-1) = 0.95.
    #[test]
    fn termination_does_not_bootstrap() {
        let (a, _) = run([false, true, false], [false, true, false], [1.0, 99.0, 2.0]);
        close(&a, &[0.95, -1.0, 2.3]);
    }

    // Truncated at step 1 with V(final obs) = 1.5: delta1 = 0.35 (bootstrapped), A1 = 0.35 (cut);
    // A0 = 1.4 + 0.45*0.35 = 1.5575.
    #[test]
    fn truncation_bootstraps_from_the_final_observation() {
        let (a, _) = run([false; 3], [false, true, false], [1.0, 1.5, 2.0]);
        close(&a, &[1.5575, 0.35, 2.3]);
    }

    #[test]
    fn envs_are_independent_in_time_major_layout() {
        // Two envs interleaved; env 1 equals the single-env case above.
        let mut a = vec![0.0; 6];
        let mut r = vec![0.0; 6];
        gae(
            &GaeInput {
                n_envs: 2,
                rewards: &[0.0, 1.0, 0.0, 0.0, 0.0, 2.0],
                values: &[0.0, 0.5, 0.0, 1.0, 0.0, 1.5],
                next_values: &[0.0, 1.0, 0.0, 1.5, 0.0, 2.0],
                terminal: &[false; 6],
                cut: &[false; 6],
                discounts: &[0.9; 6],
            },
            0.5,
            &mut a,
            &mut r,
        );
        close(&[a[1], a[3], a[5]], &[2.02325, 1.385, 2.3]);
        close(&[a[0], a[2], a[4]], &[0.0, 0.0, 0.0]);
    }
}
