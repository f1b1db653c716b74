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
//! run-folder plumbing [`MarlRun`] (config, `metrics.csv` with CleanRL names, `team.csv`,
//! checkpoints and resuming, below).
//!
//! Input scaling is fixed, not learned: observations are small integers (|x| <= 9) and the state
//! holds cell codes 0..=4 and loads/directions 0..=3, so `obs / 9` and `state / 4` keep every input
//! in [-1, 1] with nothing to checkpoint. Frame counting follows [`crate::trash`]: one step is one
//! joint environment step (N agent samples).
//!
//! ## Checkpoints and resuming
//!
//! [`MarlRun`] is the shared [`crate::harness::Run`] plus `team.csv` and the team-episode
//! window; the files follow the harness's one key convention ([`crate::harness::state`]):
//! online networks under their names (`actor.*`, `critic.*`, `agent.*`, `mixer.*`), target
//! networks (COMA critic, QMIX agent + mixer) as `target.<name>`, the env batch's positions in
//! `pool` (each env's episode index and the joint actions of its current episode, replayed on
//! resume), the algorithm's counters in `extra` (`ret_norm`; `episodes_done`,
//! `last_target_update`), and QMIX's replay buffer in `replay.bin`. QMIX's epsilon schedule is
//! a function of the step count, so nothing else is stored. A resumed run continues
//! bit-identically (`tests/resume.rs`); a finished folder returns its summary without building
//! anything, so `gmah-train experiment` can skip it.
//!
//! `replay.bin` stores the buffer as it is held in memory: observations and states as i8
//! (their values are the env's small integers), action masks 8 per byte, actions as u8, team
//! rewards as f32, so it is exact (about 37 KB per T = 128 episode).

pub mod cli;
pub mod coma;
pub mod ippo;
pub mod mappo;
pub mod qmix;

use std::collections::VecDeque;
use std::io::Write;
use std::path::Path;

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{VarBuilder, VarMap};
use gmah_env::trash_grid::{TrashGrid, TrashGridConfig, TrashInfo};
use gmah_env::{Action, ParallelEnv, Status};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::checkpoint::{RunDir, META_FILE, MODEL_FILE};
use crate::core::dist::{argmax_row, sample_row};
use crate::core::nn::Mlp;
use crate::core::optim::Adam;
use crate::core::rng::derive;
use crate::error::{Result, TrainerError};
use crate::harness::{
    Blob, Extra, Net, Opened as Opened2, Optim, Pool, Run, RunOpts, RunSpec, TrainState, Window,
};
use crate::logger::Row;
use crate::pool::PoolState;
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
    /// Joint actions of each env's current episode (`[step][agent]`), replayed by
    /// [`TeamEnvs::restore`] to put a resumed run's envs back mid-episode.
    record: Vec<Vec<Action>>,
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
            record: vec![Vec::new(); n],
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
            self.record[i].clear();
            self.write_views(i);
        }
    }

    /// Where every env is: its episode index and the joint actions taken in it so far.
    pub fn state(&self) -> PoolState {
        PoolState {
            envs: self
                .episode
                .iter()
                .copied()
                .zip(self.record.clone())
                .collect(),
        }
    }

    /// Puts every env back where [`TeamEnvs::state`] found it: resets it to the saved episode's
    /// seed and replays the saved actions (the env is deterministic given its seed), which also
    /// rebuilds the episode's running team statistics.
    pub fn restore(&mut self, saved: &PoolState) -> Result<()> {
        if saved.envs.len() != self.envs.len() {
            return Err(TrainerError::Config(format!(
                "saved env batch has {} envs, this run has {}",
                saved.envs.len(),
                self.envs.len()
            )));
        }
        let a = self.dims.n_agents;
        for (i, (episode, actions)) in saved.envs.iter().enumerate() {
            self.episode[i] = *episode;
            self.envs[i].reset_in_place(derive(self.seed, &[i as u64, *episode]));
            self.tracks[i] = TeamEpisode::default();
            self.status[i] = Status::default();
            self.record[i].clear();
            self.write_views(i);
            let steps = actions.len() / a;
            for (k, joint) in actions.chunks(a).enumerate() {
                // A waiting env (no auto-reset) may have ended on its last recorded step.
                if !self.envs[i].is_running()
                    || (self.step_env(i, joint)?.done() && (self.auto_reset || k + 1 < steps))
                {
                    return Err(TrainerError::Config(format!(
                        "saved env batch: env {i}'s replay ends its episode early"
                    )));
                }
            }
        }
        Ok(())
    }

    /// Steps env `i` with its joint action: rewards, status, running statistics, action record
    /// and the views of the reached state.
    fn step_env(&mut self, i: usize, joint: &[Action]) -> Result<Status> {
        let a = self.dims.n_agents;
        let st = self.envs[i].step_in_place(
            joint,
            &mut self.rewards[i * a..(i + 1) * a],
            &mut self.infos,
        )?;
        self.status[i] = st;
        self.record[i].extend_from_slice(joint);
        let tr = &mut self.tracks[i];
        tr.length += 1;
        tr.team_return += self.rewards[i * a..(i + 1) * a].iter().sum::<f32>() as f64;
        for inf in &self.infos {
            tr.delivered += u32::from(inf.delivered);
            tr.collisions += u32::from(inf.collided);
        }
        tr.cleared = st.terminated;
        self.write_views(i);
        Ok(st)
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
            let st = self.step_env(i, &actions[i * a..(i + 1) * a])?;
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
                    self.record[i].clear();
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

/// What a finished (or stopped) MARL run reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MarlSummary {
    pub algorithm: String,
    pub env_steps: u64,
    pub updates: u64,
    pub wall_time_s: f64,
    pub steps_per_s: f64,
    /// Means over the last training window of episodes.
    pub final_window: TrashReport,
    /// Whether the run reached its step budget (false after `RunOpts::stop_after_updates`).
    #[serde(default)]
    pub finished: bool,
}

/// Name of QMIX's replay-buffer file in a run folder (see [`qmix`]).
pub const REPLAY_FILE: &str = "replay.bin";

impl Window for TeamWindow {
    fn key(&self) -> &'static str {
        "team_window"
    }
    fn save(&self) -> serde_json::Value {
        serde_json::to_value(&self.eps).unwrap_or_default()
    }
    fn restore(&mut self, saved: &serde_json::Value) -> std::result::Result<(), String> {
        let eps: Vec<TeamEpisode> =
            serde_json::from_value(saved.clone()).map_err(|e| e.to_string())?;
        self.extend(&eps);
        Ok(())
    }
}

impl Pool for TeamEnvs {
    fn state(&self) -> PoolState {
        TeamEnvs::state(self)
    }
    fn restore(&mut self, saved: &PoolState) -> Result<()> {
        TeamEnvs::restore(self, saved)
    }
}

/// An algorithm's training state, lent by its training loop for a checkpoint (the baselines
/// keep their state in locals; each builds this with a `parts!()` macro).
pub struct Parts<'a> {
    /// Online networks, saved under their own names (`actor.*`, `critic.*`, `agent.*`, ...).
    pub nets: Vec<&'a VarMap>,
    /// Target networks, saved as `target.<name>` in the same file.
    pub targets: Vec<&'a VarMap>,
    pub optims: Vec<&'a mut Adam>,
    pub rng: &'a mut ChaCha8Rng,
    pub envs: &'a mut TeamEnvs,
    /// Algorithm-specific counters and normalisers (`meta.json` `extra.<key>`).
    pub extra: serde_json::Value,
    /// Algorithm-specific binary state and the file it goes to (QMIX's replay buffer).
    pub blob: Option<(&'static str, Vec<u8>)>,
}

/// [`Parts`] with the run's episode window: the harness's [`TrainState`].
struct Lent<'a, 'w> {
    parts: Parts<'a>,
    window: &'w mut TeamWindow,
    /// On restore: the saved `extra` object.
    restored: serde_json::Value,
}

impl TrainState for Lent<'_, '_> {
    fn parts(&mut self) -> crate::harness::Parts<'_> {
        let p = &mut self.parts;
        crate::harness::Parts {
            nets: p.nets.iter().map(|v| Net::plain(v)).collect(),
            targets: p.targets.iter().map(|v| Net::plain(v)).collect(),
            optims: p.optims.iter_mut().map(|o| Optim::plain(o)).collect(),
            rng: p.rng,
            obs_norm: None,
            pool: Some(p.envs),
            window: Some(self.window),
        }
    }
    fn extra(&self) -> serde_json::Value {
        self.parts.extra.clone()
    }
    fn restore_extra(&mut self, extra: &Extra) -> Result<()> {
        self.restored = extra.value.clone();
        Ok(())
    }
    fn blob(&self) -> Option<Blob> {
        self.parts.blob.as_ref().map(|(file, bytes)| Blob {
            file,
            bytes: bytes.clone(),
        })
    }
}

/// What [`MarlRun::open`] found in the output folder.
pub enum Opened {
    /// A finished run: its summary, nothing retrained.
    Done(MarlSummary),
    /// A fresh run, or a checkpoint to continue (call [`MarlRun::restore`]).
    Train(Box<MarlRun>),
}

/// A MARL run folder being written: the shared [`Run`] (config, `metrics.csv`, progress,
/// checkpoints) plus `team.csv` and the team-episode window. Derefs to the [`Run`], whose
/// `global_step` counts joint env steps.
pub struct MarlRun {
    run: Run,
    algorithm: String,
    team: std::fs::File,
    pub window: TeamWindow,
}

impl std::ops::Deref for MarlRun {
    type Target = Run;
    fn deref(&self) -> &Run {
        &self.run
    }
}

impl std::ops::DerefMut for MarlRun {
    fn deref_mut(&mut self) -> &mut Run {
        &mut self.run
    }
}

impl MarlRun {
    /// Opens `out` as a run folder through [`Run::open`] (which refuses a folder of another
    /// algorithm or a different config, naming the differing field; `total_steps` may be
    /// raised). A finished run's summary comes back as [`Opened::Done`].
    pub fn open<C: Serialize + serde::de::DeserializeOwned>(
        out: &Path,
        cfg: &C,
        algorithm: &str,
        seed: u64,
        env_config: &TrashGridConfig,
        total: u64,
        opts: &RunOpts,
    ) -> Result<Opened> {
        let spec = RunSpec {
            algorithm,
            env: crate::trash::ENV_NAME,
            seed,
            total,
            env_config: serde_json::to_value(env_config).unwrap_or_default(),
        };
        let mut window = TeamWindow::new(100);
        let run = match Run::open(out, cfg, spec, opts)? {
            Opened2::Done(m) => {
                window
                    .restore(&m.extra["team_window"])
                    .map_err(|e| TrainerError::BadRun {
                        path: out.join(META_FILE),
                        msg: format!("extra.team_window: {e}"),
                    })?;
                return Ok(Opened::Done(MarlSummary {
                    algorithm: algorithm.into(),
                    env_steps: m.global_step,
                    updates: m.update,
                    wall_time_s: m.wall_time_s,
                    steps_per_s: m.global_step as f64 / m.wall_time_s.max(1e-9),
                    final_window: window.report(algorithm),
                    finished: true,
                }));
            }
            Opened2::Train(run) => *run,
        };
        let team = open_team_csv(
            &run.dir.file(TEAM_FILE),
            run.resumed().map(|m| m.global_step),
        )?;
        Ok(Opened::Train(Box::new(MarlRun {
            run,
            algorithm: algorithm.into(),
            team,
            window,
        })))
    }

    /// On a resumed run, loads the checkpoint into the networks, optimisers and envs (every
    /// tensor must be present with its shape; errors name file and tensor) and returns the
    /// RNG and the saved `extra` (the algorithm's own keys); on a fresh run, `None`.
    pub fn restore(
        &mut self,
        nets: &[&VarMap],
        targets: &[&VarMap],
        optims: &mut [&mut Adam],
        envs: &mut TeamEnvs,
    ) -> Result<Option<(ChaCha8Rng, serde_json::Value)>> {
        let mut rng = crate::core::rng::rng_for(0, 0);
        let mut lent = Lent {
            parts: Parts {
                nets: nets.to_vec(),
                targets: targets.to_vec(),
                optims: optims.iter_mut().map(|o| &mut **o).collect(),
                rng: &mut rng,
                envs,
                extra: serde_json::Value::Null,
                blob: None,
            },
            window: &mut self.window,
            restored: serde_json::Value::Null,
        };
        if !self.run.restore(&mut lent)? {
            return Ok(None);
        }
        let extra = lent.restored;
        Ok(Some((rng, extra)))
    }

    /// Reads the blob `name` of the checkpoint being resumed (its step tag must match).
    pub fn read_blob(&self, name: &str) -> Result<Vec<u8>> {
        self.run.read_blob(name)
    }

    /// Logs one update (`metrics.csv`, `team.csv`, progress bar).
    pub fn log(&mut self, s: &UpdateStats) -> Result<()> {
        let r = self.window.report(&self.algorithm);
        let row = Row {
            global_step: self.run.global_step,
            episodic_return: r.team_return,
            episodic_length: r.episode_length,
            success_rate: r.full_clear_rate,
            value_loss: s.value_loss,
            policy_loss: s.policy_loss,
            entropy: s.entropy,
            approx_kl: s.approx_kl,
            learning_rate: s.learning_rate,
            steps_per_s: self.run.global_step as f64 / self.run.elapsed().max(1e-9),
        };
        self.run.log(&row, f64::NAN)?;
        let p = self.run.dir.file(TEAM_FILE);
        writeln!(
            self.team,
            "{},{},{},{},{},{},{}",
            self.run.global_step,
            r.team_return,
            r.trash_delivered,
            r.full_clear_rate,
            r.collisions,
            r.episode_length,
            s.epsilon
        )
        .map_err(|e| TrainerError::io(&p, e))
    }

    /// Writes a whole checkpoint (see [`Run::checkpoint`]).
    pub fn checkpoint(&mut self, parts: Parts, finished: bool) -> Result<()> {
        let mut lent = Lent {
            parts,
            window: &mut self.window,
            restored: serde_json::Value::Null,
        };
        self.run.checkpoint(&mut lent, finished)
    }

    /// Final checkpoint (also when stopped early) and summary.
    pub fn finish(mut self, parts: Parts) -> Result<MarlSummary> {
        let finished = self.run.global_step >= self.run.total();
        let mut lent = Lent {
            parts,
            window: &mut self.window,
            restored: serde_json::Value::Null,
        };
        self.run.finish(&mut lent, finished)?;
        let wall = self.run.elapsed();
        Ok(MarlSummary {
            algorithm: self.algorithm.clone(),
            env_steps: self.run.global_step,
            updates: self.run.update,
            wall_time_s: wall,
            steps_per_s: self.run.global_step as f64 / wall.max(1e-9),
            final_window: self.window.report(&self.algorithm),
            finished,
        })
    }
}

/// `(episodes_done, last_target_update)` of COMA's and QMIX's `extra` (the target networks'
/// update schedule).
pub fn episode_counters(run: &MarlRun, extra: &serde_json::Value) -> Result<(u64, u64)> {
    let e = Extra {
        value: extra,
        path: &run.dir.file(META_FILE),
    };
    Ok((e.get("episodes_done")?, e.get("last_target_update")?))
}

/// Opens `team.csv` for appending: a fresh file with its header, or (resuming at `resume_step`)
/// the rows up to that step, so the continued file matches an uninterrupted run's.
fn open_team_csv(path: &Path, resume_step: Option<u64>) -> Result<std::fs::File> {
    let io = |e| TrainerError::io(path, e);
    let mut keep = String::from(
        "global_step,team_return,trash_delivered,full_clear_rate,collisions,episode_length,epsilon\n",
    );
    if let (Some(step), true) = (resume_step, path.is_file()) {
        let text = std::fs::read_to_string(path).map_err(io)?;
        for line in text.lines().skip(1) {
            if line
                .split(',')
                .next()
                .and_then(|v| v.parse::<u64>().ok())
                .is_some_and(|s| s <= step)
            {
                keep.push_str(line);
                keep.push('\n');
            }
        }
    }
    crate::checkpoint::write_atomic(path, keep.as_bytes())?;
    std::fs::OpenOptions::new()
        .append(true)
        .open(path)
        .map_err(io)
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
