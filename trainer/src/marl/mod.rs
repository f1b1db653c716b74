//! Multi-agent baselines on Trash-Grid (SPEC §3.5, issue 6): MAPPO, QMIX, COMA and IPPO.
//!
//! | algorithm | file | actor | critic / value | data |
//! |---|---|---|---|---|
//! | MAPPO | [`mappo`] | shared MLP on `[obs_i / 9 | agent one-hot]` | V(s) on the global state, value normalisation | on-policy rollouts, GAE |
//! | IPPO | [`ippo`] | as MAPPO | V(o_i, i) on the local observation | as MAPPO ([`mappo::train_with`]) |
//! | COMA | [`coma`] | as MAPPO | Q(s, o_i, i, u_-i) -> one value per own action, counterfactual baseline | whole episodes, TD(lambda) |
//! | QMIX | [`qmix`] | GRU agent on `[obs_i | last action | agent id]` -> Q_i | monotonic mixer, hypernetworks on s | episode replay, double Q, target nets |
//!
//! This file holds what the four share: the Trash-Grid batch stepper [`TeamEnvs`] (raw
//! observations, global state, action masks, per-episode team statistics with the keys of
//! [`crate::trash::eval`]), the input scaling, the shared actor and its evaluation policy, and the
//! run-folder plumbing (config, `metrics.csv` with CleanRL names, `team.csv`, checkpoints).
//!
//! Input scaling is fixed, not learned: observations are small integers (|x| <= 9) and the state
//! holds cell codes 0..=4 and loads/directions 0..=3, so `obs / 9` and `state / 4` keep every input
//! in [-1, 1] with nothing to checkpoint. Frame counting follows [`crate::trash`]: one step is one
//! joint environment step (N agent samples).
//!
//! Resuming a killed MARL run is not implemented: a folder that already holds a checkpoint is
//! refused. Checkpoints are still written atomically (for `gmah-train eval` on a partial run).

pub mod cli;
pub mod coma;
pub mod ippo;
pub mod mappo;
pub mod qmix;

use std::collections::VecDeque;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{VarBuilder, VarMap};
use gmah_env::trash_grid::{TrashGrid, TrashGridConfig, TrashInfo};
use gmah_env::{Action, ParallelEnv, Status};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::checkpoint::{write_json, Meta, RunDir, CONFIG_FILE, METRICS_FILE, MODEL_FILE};
use crate::core::dist::{argmax_row, sample_row};
use crate::core::nn::Mlp;
use crate::core::rng::{derive, RngState};
use crate::error::{Result, TrainerError};
use crate::logger::{CsvLog, Progress, Row};
use crate::trash::eval::{report, TeamEpisode, TrashReport};

/// Scale of the raw observation values (|x| <= 9 on the default grid).
pub const OBS_SCALE: f32 = 1.0 / 9.0;
/// Scale of the raw global-state values (cell codes 0..=4, loads and directions 0..=3).
pub const STATE_SCALE: f32 = 1.0 / 4.0;
/// Logit added to unavailable actions (finite, so `0 * log p` stays 0 in the entropy).
pub const MASKED_LOGIT: f32 = -1e8;
/// Name of the per-update team-metrics file in a MARL run folder.
pub const TEAM_FILE: &str = "team.csv";
/// Algorithm names written to `meta.json`.
pub const ALGORITHMS: [&str; 4] = ["mappo", "ippo", "coma", "qmix"];

/// Sizes every network here is built from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Dims {
    pub n_agents: usize,
    pub obs_dim: usize,
    pub state_dim: usize,
    pub n_actions: usize,
}

impl Dims {
    pub fn of(env: &TrashGrid) -> Self {
        let s = env.spec();
        Dims {
            n_agents: s.n_agents,
            obs_dim: s.observation_dim,
            state_dim: s.state_dim,
            n_actions: s.n_actions,
        }
    }

    /// Width of the shared actor's input, `[obs | agent one-hot]`.
    pub fn actor_in(&self) -> usize {
        self.obs_dim + self.n_agents
    }
}

/// Writes `[raw_obs * OBS_SCALE | one_hot(agent)]` into `row` (`obs_dim + n_agents` long).
pub fn write_actor_row(row: &mut [f32], raw_obs: &[f32], agent: usize, n_agents: usize) {
    let d = raw_obs.len();
    for (o, &x) in row[..d].iter_mut().zip(raw_obs) {
        *o = x * OBS_SCALE;
    }
    row[d..d + n_agents].iter_mut().for_each(|x| *x = 0.0);
    row[d + agent] = 1.0;
}

/// Writes `raw_state * STATE_SCALE` into `row`.
pub fn write_state_row(row: &mut [f32], raw_state: &[f32]) {
    for (o, &x) in row.iter_mut().zip(raw_state) {
        *o = x * STATE_SCALE;
    }
}

/// Adds [`MASKED_LOGIT`] to the logits of unavailable actions (in place).
pub fn mask_logits(logits: &mut [f32], avail: &[bool]) {
    for (l, &ok) in logits.iter_mut().zip(avail) {
        if !ok {
            *l += MASKED_LOGIT;
        }
    }
}

/// Many Trash-Grid copies stepped together, keeping raw observations, the global state and the
/// action masks, and each episode's team statistics.
///
/// With `auto_reset` a finished env starts its next episode at once (PPO rollouts); without it a
/// finished env waits (its actions are ignored) until [`TeamEnvs::reset_all`] (whole-episode
/// batches for COMA and QMIX). Env `i`'s k-th episode is seeded `derive(seed, [i, k])`.
pub struct TeamEnvs {
    envs: Vec<TrashGrid>,
    seed: u64,
    episode: Vec<u64>,
    auto_reset: bool,
    pub dims: Dims,
    /// Raw observations `[env][agent][obs_dim]` (after an auto-reset: the new episode's first).
    pub obs: Vec<f32>,
    /// Raw global states `[env][state_dim]`.
    pub state: Vec<f32>,
    /// Available actions `[env][agent][n_actions]`.
    pub avail: Vec<bool>,
    /// Rewards of the last step `[env][agent]`.
    pub rewards: Vec<f32>,
    /// Status of the last step per env (a waiting env keeps its final status).
    pub status: Vec<Status>,
    /// Whether env `i` took part in the last step (false while it waits for `reset_all`).
    pub stepped: Vec<bool>,
    /// State reached by the last step, before any auto-reset `[env][state_dim]`.
    pub final_state: Vec<f32>,
    /// Observations reached by the last step, before any auto-reset.
    pub final_obs: Vec<f32>,
    /// Available actions reached by the last step, before any auto-reset.
    pub final_avail: Vec<bool>,
    tracks: Vec<TeamEpisode>,
    infos: Vec<TrashInfo>,
    /// Episodes finished by the last step.
    pub finished: Vec<TeamEpisode>,
}

impl TeamEnvs {
    pub fn new(cfg: &TrashGridConfig, n_envs: usize, seed: u64, auto_reset: bool) -> Result<Self> {
        if n_envs == 0 {
            return Err(TrainerError::Config("n_envs must be at least 1".into()));
        }
        let envs: Vec<TrashGrid> = (0..n_envs)
            .map(|_| crate::trash::make_env(cfg))
            .collect::<Result<_>>()?;
        let dims = Dims::of(&envs[0]);
        let (n, a) = (n_envs, dims.n_agents);
        let mut t = TeamEnvs {
            envs,
            seed,
            episode: vec![0; n],
            auto_reset,
            dims,
            obs: vec![0.0; n * a * dims.obs_dim],
            state: vec![0.0; n * dims.state_dim],
            avail: vec![false; n * a * dims.n_actions],
            rewards: vec![0.0; n * a],
            status: vec![Status::default(); n],
            stepped: vec![true; n],
            final_state: vec![0.0; n * dims.state_dim],
            final_obs: vec![0.0; n * a * dims.obs_dim],
            final_avail: vec![false; n * a * dims.n_actions],
            tracks: vec![TeamEpisode::default(); n],
            infos: vec![TrashInfo::default(); a],
            finished: Vec::new(),
        };
        for i in 0..n {
            t.envs[i].reset_in_place(derive(seed, &[i as u64, 0]));
            t.write_views(i);
        }
        Ok(t)
    }

    pub fn len(&self) -> usize {
        self.envs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// Whether env `i`'s current episode is still running.
    pub fn running(&self, i: usize) -> bool {
        self.envs[i].is_running()
    }

    fn write_views(&mut self, i: usize) {
        let d = self.dims;
        let env = &self.envs[i];
        for a in 0..d.n_agents {
            let o = (i * d.n_agents + a) * d.obs_dim;
            env.write_observation(a, &mut self.obs[o..o + d.obs_dim]);
            let m = (i * d.n_agents + a) * d.n_actions;
            env.write_action_mask(a, &mut self.avail[m..m + d.n_actions]);
        }
        env.write_state(&mut self.state[i * d.state_dim..(i + 1) * d.state_dim]);
    }

    /// Starts the next episode in every env (for whole-episode batches).
    pub fn reset_all(&mut self) {
        for i in 0..self.envs.len() {
            self.episode[i] += 1;
            self.envs[i].reset_in_place(derive(self.seed, &[i as u64, self.episode[i]]));
            self.tracks[i] = TeamEpisode::default();
            self.status[i] = Status::default();
            self.write_views(i);
        }
    }

    /// Whether every env's episode has ended.
    pub fn all_done(&self) -> bool {
        self.envs.iter().all(|e| !e.is_running())
    }

    /// Steps every running env with `actions` (`[env][agent]`).
    pub fn step(&mut self, actions: &[Action]) -> Result<()> {
        let d = self.dims;
        let a = d.n_agents;
        if actions.len() != self.envs.len() * a {
            return Err(TrainerError::Config(format!(
                "team step: {} actions for {} envs x {a} agents",
                actions.len(),
                self.envs.len()
            )));
        }
        self.finished.clear();
        for i in 0..self.envs.len() {
            if !self.envs[i].is_running() {
                self.stepped[i] = false;
                self.rewards[i * a..(i + 1) * a]
                    .iter_mut()
                    .for_each(|r| *r = 0.0);
                continue;
            }
            self.stepped[i] = true;
            let st = self.envs[i].step_in_place(
                &actions[i * a..(i + 1) * a],
                &mut self.rewards[i * a..(i + 1) * a],
                &mut self.infos,
            )?;
            self.status[i] = st;
            let tr = &mut self.tracks[i];
            tr.length += 1;
            tr.team_return += self.rewards[i * a..(i + 1) * a].iter().sum::<f32>() as f64;
            for inf in &self.infos {
                tr.delivered += u32::from(inf.delivered);
                tr.collisions += u32::from(inf.collided);
            }
            tr.cleared = st.terminated;
            self.write_views(i);
            let (s, o, m) = (
                i * d.state_dim..(i + 1) * d.state_dim,
                i * a * d.obs_dim..(i + 1) * a * d.obs_dim,
                i * a * d.n_actions..(i + 1) * a * d.n_actions,
            );
            self.final_state[s.clone()].copy_from_slice(&self.state[s]);
            self.final_obs[o.clone()].copy_from_slice(&self.obs[o]);
            self.final_avail[m.clone()].copy_from_slice(&self.avail[m]);
            if st.done() {
                self.finished.push(self.tracks[i]);
                if self.auto_reset {
                    self.episode[i] += 1;
                    self.envs[i].reset_in_place(derive(self.seed, &[i as u64, self.episode[i]]));
                    self.tracks[i] = TeamEpisode::default();
                    self.write_views(i);
                }
            }
        }
        Ok(())
    }
}

/// The shared decentralised actor of MAPPO, IPPO and COMA: an MLP on `[obs / 9 | agent one-hot]`
/// under `actor.*` (orthogonal init, gain sqrt 2 hidden and 0.01 output, as the MAPPO code).
#[derive(Debug, Clone)]
pub struct Actor {
    pub net: Mlp,
    pub dims: Dims,
}

impl Actor {
    pub fn new(
        dims: Dims,
        hidden: &[usize],
        varmap: &VarMap,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        let vb = VarBuilder::from_varmap(varmap, DType::F32, &Device::Cpu);
        let mut sizes = vec![dims.actor_in()];
        sizes.extend(hidden);
        sizes.push(dims.n_actions);
        let net = Mlp::new(vb.pp("actor"), &sizes)?;
        net.init_orthogonal(varmap, 2f64.sqrt(), 0.01, rng)?;
        Ok(Actor { net, dims })
    }

    /// Actor input rows `[n_envs * n_agents, actor_in]` for raw observations `[env][agent][obs]`.
    pub fn rows(&self, raw_obs: &[f32], out: &mut Vec<f32>) {
        let d = self.dims;
        let w = d.actor_in();
        let n = raw_obs.len() / d.obs_dim;
        out.resize(n * w, 0.0);
        for r in 0..n {
            write_actor_row(
                &mut out[r * w..(r + 1) * w],
                &raw_obs[r * d.obs_dim..(r + 1) * d.obs_dim],
                r % d.n_agents,
                d.n_agents,
            );
        }
    }

    /// Samples (or, `greedy`, takes the argmax of) each row's masked policy. Writes actions and
    /// their log-probs; `avail` is `[row][n_actions]` (ignored unless `use_mask`).
    #[allow(clippy::too_many_arguments)]
    pub fn act(
        &self,
        rows: &[f32],
        avail: &[bool],
        use_mask: bool,
        greedy: bool,
        rng: &mut ChaCha8Rng,
        actions: &mut [Action],
        logps: &mut [f32],
    ) -> Result<()> {
        let (w, na) = (self.dims.actor_in(), self.dims.n_actions);
        let n = rows.len() / w;
        let x = Tensor::from_slice(rows, (n, w), &Device::Cpu)?;
        let mut logits = self.net.forward(&x)?.flatten_all()?.to_vec1::<f32>()?;
        let mut scratch = vec![0.0; na];
        for r in 0..n {
            let l = &mut logits[r * na..(r + 1) * na];
            if use_mask {
                mask_logits(l, &avail[r * na..(r + 1) * na]);
            }
            let (a, lp) = if greedy {
                let a = argmax_row(l);
                crate::core::dist::log_softmax_row(l, &mut scratch);
                (a, scratch[a])
            } else {
                sample_row(l, &mut scratch, rng)
            };
            actions[r] = a as Action;
            logps[r] = lp;
        }
        Ok(())
    }
}

/// Additive mask tensor `[rows, n_actions]`: 0 where available, [`MASKED_LOGIT`] elsewhere.
pub fn mask_tensor(
    avail: &[bool],
    rows: usize,
    n_actions: usize,
    use_mask: bool,
) -> Result<Tensor> {
    let v: Vec<f32> = avail
        .iter()
        .map(|&ok| if ok || !use_mask { 0.0 } else { MASKED_LOGIT })
        .collect();
    Ok(Tensor::from_vec(v, (rows, n_actions), &Device::Cpu)?)
}

/// The last `cap` finished episodes and their Trash-Grid means.
#[derive(Debug, Clone)]
pub struct TeamWindow {
    cap: usize,
    eps: VecDeque<TeamEpisode>,
}

impl TeamWindow {
    pub fn new(cap: usize) -> Self {
        TeamWindow {
            cap: cap.max(1),
            eps: VecDeque::new(),
        }
    }

    pub fn extend(&mut self, eps: &[TeamEpisode]) {
        for &e in eps {
            if self.eps.len() == self.cap {
                self.eps.pop_front();
            }
            self.eps.push_back(e);
        }
    }

    /// Means over the window (NaN fields while it is empty).
    pub fn report(&self, policy: &str) -> TrashReport {
        let eps: Vec<TeamEpisode> = self.eps.iter().copied().collect();
        let mut r = report(policy, 0, &eps);
        if eps.is_empty() {
            r.team_return = f64::NAN;
            r.trash_delivered = f64::NAN;
            r.full_clear_rate = f64::NAN;
            r.episode_length = f64::NAN;
            r.collisions = f64::NAN;
        }
        r
    }
}

/// Losses and statistics of one update, for the logs.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct UpdateStats {
    pub value_loss: f64,
    pub policy_loss: f64,
    pub entropy: f64,
    pub approx_kl: f64,
    pub learning_rate: f64,
    /// QMIX: the exploration epsilon; others: NaN.
    pub epsilon: f64,
}

/// What a finished MARL run reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MarlSummary {
    pub algorithm: String,
    pub env_steps: u64,
    pub updates: u64,
    pub wall_time_s: f64,
    pub steps_per_s: f64,
    /// Means over the last training window of episodes.
    pub final_window: TrashReport,
}

/// A run folder being written: config, logs, progress bar, checkpoints.
pub struct MarlRun {
    pub dir: RunDir,
    algorithm: String,
    seed: u64,
    env_config: TrashGridConfig,
    log: CsvLog,
    team: std::fs::File,
    progress: Progress,
    pub window: TeamWindow,
    start: Instant,
    pub env_steps: u64,
    pub updates: u64,
}

impl MarlRun {
    /// Creates `out` as a fresh run folder and writes `config.json` (the whole resolved config).
    pub fn start<C: Serialize>(
        out: &Path,
        cfg: &C,
        algorithm: &str,
        seed: u64,
        env_config: &TrashGridConfig,
        total: u64,
        quiet: bool,
    ) -> Result<Self> {
        let dir = RunDir::create(out)?;
        if dir.has_checkpoint() {
            return Err(TrainerError::BadRun {
                path: out.to_path_buf(),
                msg: "already holds a run; resuming the MARL baselines is not implemented, use a \
                      new --out folder"
                    .into(),
            });
        }
        write_json(&dir.file(CONFIG_FILE), cfg)?;
        let log = CsvLog::open(&dir.file(METRICS_FILE), None)?;
        let team_path: PathBuf = dir.file(TEAM_FILE);
        let mut team =
            std::fs::File::create(&team_path).map_err(|e| TrainerError::io(&team_path, e))?;
        writeln!(
            team,
            "global_step,team_return,trash_delivered,full_clear_rate,collisions,episode_length,epsilon"
        )
        .map_err(|e| TrainerError::io(&team_path, e))?;
        Ok(MarlRun {
            dir,
            algorithm: algorithm.into(),
            seed,
            env_config: env_config.clone(),
            log,
            team,
            progress: Progress::new(total, algorithm, quiet),
            window: TeamWindow::new(100),
            start: Instant::now(),
            env_steps: 0,
            updates: 0,
        })
    }

    pub fn elapsed(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    /// Logs one update (`metrics.csv`, `team.csv`, progress bar).
    pub fn log(&mut self, s: &UpdateStats) -> Result<()> {
        let r = self.window.report(&self.algorithm);
        let row = Row {
            global_step: self.env_steps,
            episodic_return: r.team_return,
            episodic_length: r.episode_length,
            success_rate: r.full_clear_rate,
            value_loss: s.value_loss,
            policy_loss: s.policy_loss,
            entropy: s.entropy,
            approx_kl: s.approx_kl,
            learning_rate: s.learning_rate,
            steps_per_s: self.env_steps as f64 / self.elapsed().max(1e-9),
        };
        self.log.write(&row)?;
        let p = self.dir.file(TEAM_FILE);
        writeln!(
            self.team,
            "{},{},{},{},{},{},{}",
            self.env_steps,
            r.team_return,
            r.trash_delivered,
            r.full_clear_rate,
            r.collisions,
            r.episode_length,
            s.epsilon
        )
        .map_err(|e| TrainerError::io(&p, e))?;
        self.progress.update(&row);
        Ok(())
    }

    /// Writes `model.safetensors` and `meta.json` (atomically).
    pub fn checkpoint(
        &self,
        varmaps: &[&VarMap],
        opt_step: u64,
        rng: &ChaCha8Rng,
        finished: bool,
    ) -> Result<()> {
        let meta = Meta {
            algorithm: self.algorithm.clone(),
            env: crate::trash::ENV_NAME.into(),
            global_step: self.env_steps,
            update: self.updates,
            seed: self.seed,
            obs_norm: None,
            optimizer_step: opt_step,
            rng: RngState::of(rng),
            pool: None,
            wall_time_s: self.elapsed(),
            finished,
            recent: Vec::new(),
            extra: serde_json::json!({ "env_config": self.env_config }),
        };
        self.dir
            .save(&crate::checkpoint::varmap_tensors(varmaps), None, &meta)
    }

    /// Final checkpoint and summary.
    pub fn finish(
        self,
        varmaps: &[&VarMap],
        opt_step: u64,
        rng: &ChaCha8Rng,
    ) -> Result<MarlSummary> {
        self.checkpoint(varmaps, opt_step, rng, true)?;
        self.progress.finish();
        let wall = self.elapsed();
        Ok(MarlSummary {
            algorithm: self.algorithm.clone(),
            env_steps: self.env_steps,
            updates: self.updates,
            wall_time_s: wall,
            steps_per_s: self.env_steps as f64 / wall.max(1e-9),
            final_window: self.window.report(&self.algorithm),
        })
    }
}

/// Loads a MARL run's model file into `varmap` (every parameter must match).
pub fn load_model(dir: &RunDir, varmap: &VarMap) -> Result<()> {
    let meta = dir.meta()?;
    let tensors = dir.load_checked(MODEL_FILE, &meta)?;
    crate::checkpoint::load_into_varmap(varmap, &tensors, &dir.file(MODEL_FILE), true)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actor_row_scales_and_tags_the_agent() {
        let mut row = vec![9.0; 5];
        write_actor_row(&mut row, &[9.0, -4.5], 1, 3);
        assert_eq!(row, vec![1.0, -0.5, 0.0, 1.0, 0.0]);
    }

    #[test]
    fn team_envs_count_episodes_like_the_evaluator() {
        // Constant "Left" turns: no reward but the step penalty, episodes end at T = 128.
        let cfg = TrashGridConfig::default();
        let mut t = TeamEnvs::new(&cfg, 2, 3, false).unwrap();
        let acts = vec![1u8; 6];
        let mut done = Vec::new();
        while !t.all_done() {
            t.step(&acts).unwrap();
            done.extend(t.finished.iter().copied());
        }
        assert_eq!(done.len(), 2);
        for e in done {
            assert_eq!(e.length, 128);
            assert!((e.team_return + 3.84).abs() < 1e-4, "{e:?}");
            assert_eq!(e.collisions, 0);
        }
        t.step(&acts).unwrap();
        assert!(t.stepped.iter().all(|s| !s));
        t.reset_all();
        assert!(!t.all_done());
    }
}
