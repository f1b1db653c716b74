//! Evaluation of trained policies: run fresh episodes (seeds disjoint from training's) and report
//! mean / median return, success rate and mean episode length.
//!
//! JSON keys of [`EvalReport`] (`gmah-train eval --json`): `run` (folder), `algorithm`,
//! `episodes`, `mean_return`, `median_return`, `min_return`, `success_rate` (fraction of
//! episodes that terminated, i.e. for DoorKey toggled the box), `mean_length` (steps),
//! `greedy` (argmax actions instead of sampling).

use gmah_env::{Action, ParallelEnv};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::core::rng::derive;
use crate::error::Result;

/// Something that picks actions for a single-agent env, episode by episode.
pub trait Controller<E: ParallelEnv> {
    /// A new episode starts in `env`.
    fn reset(&mut self, env: &E) -> Result<()>;
    /// The action for the current observation `obs` of `env`.
    fn act(&mut self, env: &E, obs: &[f32]) -> Result<Action>;
    /// What the last step did (its info and the new observation), for hierarchical controllers.
    fn observe(&mut self, _env: &E, _info: &E::Info, _next_obs: &[f32]) -> Result<()> {
        Ok(())
    }
}

/// Uniformly random actions: the baseline every learning test must beat.
pub struct RandomController {
    pub rng: ChaCha8Rng,
    pub n_actions: usize,
}

impl<E: ParallelEnv> Controller<E> for RandomController {
    fn reset(&mut self, _env: &E) -> Result<()> {
        Ok(())
    }

    fn act(&mut self, _env: &E, _obs: &[f32]) -> Result<Action> {
        use rand::Rng;
        Ok(self.rng.gen_range(0..self.n_actions) as Action)
    }
}

/// The outcome of an evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    pub run: String,
    pub algorithm: String,
    pub episodes: usize,
    pub mean_return: f64,
    pub median_return: f64,
    pub min_return: f64,
    pub success_rate: f64,
    pub mean_length: f64,
    pub greedy: bool,
}

/// Runs `episodes` episodes of `env` (episode k seeded `derive(seed, [k])`).
pub fn evaluate<E: ParallelEnv, C: Controller<E>>(
    env: &mut E,
    ctrl: &mut C,
    episodes: usize,
    seed: u64,
) -> Result<(Vec<f32>, Vec<u32>, Vec<bool>)> {
    let spec = env.spec();
    let mut obs = vec![0.0; spec.observation_dim];
    let mut rewards = vec![0.0; spec.n_agents];
    let mut infos = vec![E::Info::default(); spec.n_agents];
    let (mut rets, mut lens, mut succ) = (Vec::new(), Vec::new(), Vec::new());
    for k in 0..episodes {
        env.reset_in_place(derive(seed, &[k as u64]));
        ctrl.reset(env)?;
        let (mut ret, mut len) = (0.0f32, 0u32);
        loop {
            env.write_observation(0, &mut obs);
            let a = ctrl.act(env, &obs)?;
            let st = env.step_in_place(&[a], &mut rewards, &mut infos)?;
            env.write_observation(0, &mut obs);
            ctrl.observe(env, &infos[0], &obs)?;
            ret += rewards.iter().sum::<f32>();
            len += 1;
            if st.done() {
                succ.push(st.terminated);
                break;
            }
        }
        rets.push(ret);
        lens.push(len);
    }
    Ok((rets, lens, succ))
}

/// Summarises per-episode results.
pub fn report(
    run: &str,
    algorithm: &str,
    greedy: bool,
    rets: &[f32],
    lens: &[u32],
    succ: &[bool],
) -> EvalReport {
    let n = rets.len().max(1) as f64;
    let mut sorted: Vec<f64> = rets.iter().map(|&r| r as f64).collect();
    sorted.sort_by(|a, b| a.total_cmp(b));
    let median = if sorted.is_empty() {
        f64::NAN
    } else if sorted.len() % 2 == 1 {
        sorted[sorted.len() / 2]
    } else {
        (sorted[sorted.len() / 2 - 1] + sorted[sorted.len() / 2]) / 2.0
    };
    EvalReport {
        run: run.into(),
        algorithm: algorithm.into(),
        episodes: rets.len(),
        mean_return: sorted.iter().sum::<f64>() / n,
        median_return: median,
        min_return: sorted.first().copied().unwrap_or(f64::NAN),
        success_rate: succ.iter().filter(|&&s| s).count() as f64 / n,
        mean_length: lens.iter().map(|&l| l as f64).sum::<f64>() / n,
        greedy,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn report_statistics() {
        let r = report(
            "r",
            "ppo",
            false,
            &[1.0, 0.0, 0.5, 0.25],
            &[10, 20, 30, 40],
            &[true, false, true, true],
        );
        assert_eq!(r.mean_return, 0.4375);
        assert_eq!(r.median_return, 0.375);
        assert_eq!(r.min_return, 0.0);
        assert_eq!(r.success_rate, 0.75);
        assert_eq!(r.mean_length, 25.0);
    }
}
