//! Trash-Grid evaluation: per-episode outcomes and their report (`gmah-train eval` on a
//! Trash-Grid pipeline folder, or on a reference policy: `--policy scripted|random --env trash`).
//!
//! JSON keys of [`TrashReport`] (each a mean over episodes unless noted): `team_return` (sum over
//! steps and agents of the rewards), `trash_delivered`, `full_clear_rate` (share of episodes with
//! every trash delivered), `episode_length`, `collisions`, `cleared_episode_length` (mean length
//! of the cleared episodes; NaN if none), plus `policy`, `episodes`, `seed`.
//! Episode k is seeded `derive(seed, [k])` (the `gmah-train eval` convention), so every policy
//! sees the same layouts.

use gmah_env::trash_grid::{ScriptedTeam, TrashGrid, TrashGridConfig};
use gmah_env::{Action, ParallelEnv};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::core::rng::{derive, rng_for};
use crate::error::Result;

/// One evaluated episode.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct TeamEpisode {
    pub team_return: f64,
    pub delivered: u32,
    pub length: u32,
    pub collisions: u32,
    pub cleared: bool,
}

/// Means over episodes (see the module docs for the keys).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrashReport {
    pub policy: String,
    pub episodes: usize,
    pub seed: u64,
    pub team_return: f64,
    pub trash_delivered: f64,
    pub full_clear_rate: f64,
    pub episode_length: f64,
    pub collisions: f64,
    /// NaN when no episode was cleared.
    #[serde(deserialize_with = "crate::stats::nan_if_null")]
    pub cleared_episode_length: f64,
}

/// Summarises episodes.
pub fn report(policy: &str, seed: u64, eps: &[TeamEpisode]) -> TrashReport {
    let n = eps.len().max(1) as f64;
    let mean = |f: &dyn Fn(&TeamEpisode) -> f64| eps.iter().map(f).sum::<f64>() / n;
    let cleared: Vec<f64> = eps
        .iter()
        .filter(|e| e.cleared)
        .map(|e| e.length as f64)
        .collect();
    TrashReport {
        policy: policy.into(),
        episodes: eps.len(),
        seed,
        team_return: mean(&|e| e.team_return),
        trash_delivered: mean(&|e| e.delivered as f64),
        full_clear_rate: mean(&|e| if e.cleared { 1.0 } else { 0.0 }),
        episode_length: mean(&|e| e.length as f64),
        collisions: mean(&|e| e.collisions as f64),
        cleared_episode_length: if cleared.is_empty() {
            f64::NAN
        } else {
            cleared.iter().sum::<f64>() / cleared.len() as f64
        },
    }
}

impl TrashReport {
    /// One human-readable line.
    pub fn line(&self) -> String {
        format!(
            "{} over {} episodes: team return {:.3}, delivered {:.2}, full clear {:.1}%, length {:.1} (cleared: {:.1}), collisions {:.2}",
            self.policy,
            self.episodes,
            self.team_return,
            self.trash_delivered,
            100.0 * self.full_clear_rate,
            self.episode_length,
            self.cleared_episode_length,
            self.collisions
        )
    }
}

/// Plays one episode of `env` (already reset) with `act` choosing the joint action.
pub fn play(
    env: &mut TrashGrid,
    act: &mut dyn FnMut(&TrashGrid, &mut [Action]) -> Result<()>,
) -> Result<TeamEpisode> {
    let n = env.n_agents();
    let mut actions = vec![0; n];
    let mut rewards = vec![0.0; n];
    let mut infos = vec![Default::default(); n];
    let mut ep = TeamEpisode::default();
    while env.is_running() {
        act(env, &mut actions)?;
        let st = env.step_in_place(&actions, &mut rewards, &mut infos)?;
        ep.length += 1;
        ep.team_return += rewards.iter().sum::<f32>() as f64;
        for i in &infos[..n] {
            let i: &gmah_env::trash_grid::TrashInfo = i;
            ep.delivered += u32::from(i.delivered);
            ep.collisions += u32::from(i.collided);
        }
        ep.cleared = st.terminated;
    }
    Ok(ep)
}

/// The scripted reference team (a yardstick, never part of GMAH) on `episodes` seeded episodes.
pub fn eval_scripted(cfg: &TrashGridConfig, episodes: usize, seed: u64) -> Result<TrashReport> {
    let mut env = TrashGrid::new(cfg.clone())?;
    let mut team = ScriptedTeam::new(cfg);
    let mut eps = Vec::new();
    for k in 0..episodes {
        env.reset_in_place(derive(seed, &[k as u64]));
        team.reset();
        eps.push(play(&mut env, &mut |e, a| {
            team.act(e, a);
            Ok(())
        })?);
    }
    Ok(report("scripted", seed, &eps))
}

/// Uniformly random actions (per-agent streams `derive(seed, [k, agent])`).
pub fn eval_random(cfg: &TrashGridConfig, episodes: usize, seed: u64) -> Result<TrashReport> {
    let mut env = TrashGrid::new(cfg.clone())?;
    let n_act = env.n_actions();
    let mut eps = Vec::new();
    for k in 0..episodes {
        env.reset_in_place(derive(seed, &[k as u64]));
        let mut rngs: Vec<_> = (0..env.n_agents())
            .map(|a| rng_for(seed, derive(k as u64, &[a as u64])))
            .collect();
        eps.push(play(&mut env, &mut |_, a| {
            for (x, r) in a.iter_mut().zip(rngs.iter_mut()) {
                *x = r.gen_range(0..n_act) as Action;
            }
            Ok(())
        })?);
    }
    Ok(report("random", seed, &eps))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn report_means_and_cleared_length() {
        let e = |r: f64, d: u32, l: u32, c: u32, ok: bool| TeamEpisode {
            team_return: r,
            delivered: d,
            length: l,
            collisions: c,
            cleared: ok,
        };
        let r = report(
            "x",
            1,
            &[e(8.0, 10, 30, 0, true), e(-2.0, 4, 128, 3, false)],
        );
        assert_eq!(r.team_return, 3.0);
        assert_eq!(r.trash_delivered, 7.0);
        assert_eq!(r.full_clear_rate, 0.5);
        assert_eq!(r.episode_length, 79.0);
        assert_eq!(r.collisions, 1.5);
        assert_eq!(r.cleared_episode_length, 30.0);
    }

    #[test]
    fn random_policy_matches_the_spec_figure() {
        // SPEC §3.5: a random policy gets about -4.46.
        let r = eval_random(&TrashGridConfig::default(), 200, 7).unwrap();
        assert!((r.team_return + 4.46).abs() < 0.35, "{}", r.line());
        let s = eval_scripted(&TrashGridConfig::default(), 20, 7).unwrap();
        assert!(s.full_clear_rate > 0.8, "{}", s.line());
    }
}
