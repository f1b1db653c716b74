//! Multi-agent baselines on Trash-Grid (SPEC §3.5, issue 6): MAPPO, QMIX, COMA and IPPO.
//!
//! | algorithm | file | actor | critic / value | data |
//! |---|---|---|---|---|
//! | MAPPO | [`mappo`](crate::algos::mappo) | shared MLP on `[obs_i / 9 | agent one-hot]` | V(s) on the global state, value normalisation | on-policy rollouts, GAE |
//! | IPPO | [`ippo`](crate::algos::ippo) | as MAPPO | V(o_i, i) on the local observation | as MAPPO ([`crate::algos::mappo::train_with`]) |
//! | COMA | [`coma`](crate::algos::coma) | as MAPPO | Q(s, o_i, i, u_-i) -> one value per own action, counterfactual baseline | whole episodes, TD(lambda) |
//! | QMIX | [`qmix`](crate::algos::qmix) | GRU agent on `[obs_i | last action | agent id]` -> Q_i | monotonic mixer, hypernetworks on s | episode replay, double Q, target nets |
//!
//! This file holds what the four share: the Trash-Grid batch stepper [`TeamEnvs`] (raw
//! observations, global state, action masks, per-episode team statistics with the keys of
//! [`crate::envs::trash::eval`]), the input scaling, the shared actor and its evaluation policy, and the
//! run-folder plumbing [`MarlRun`] (config, `metrics.csv` with CleanRL names, `team.csv`,
//! checkpoints and resuming, below).
//!
//! Input scaling is fixed, not learned: observations are small integers (|x| <= 9) and the state
//! holds cell codes 0..=4 and loads/directions 0..=3, so `obs / 9` and `state / 4` keep every input
//! in [-1, 1] with nothing to checkpoint. Frame counting follows [`crate::envs::trash`]: one step is one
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

pub mod policy;
mod run;

pub use crate::envs::trash::{Dims, TeamEnvs};
pub use run::*;

use std::collections::VecDeque;
use std::io::Write;
use std::path::Path;

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{VarBuilder, VarMap};
use gmah_env::trash_grid::TrashGridConfig;
use gmah_env::Action;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::core::dist::{argmax_row, sample_row};
use crate::core::nn::Mlp;
use crate::core::optim::Adam;
use crate::envs::trash::eval::{report, TeamEpisode, TrashReport};
use crate::error::{Result, TrainerError};
use crate::harness::checkpoint::{RunDir, META_FILE, MODEL_FILE};
use crate::harness::logger::Row;
use crate::harness::{
    Blob, Extra, Net, Opened as Opened2, Optim, Run, RunOpts, RunSpec, TrainState, Window,
};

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

/// How a baseline's networks see an agent's observation (issue 14: every baseline runs with
/// both, as separate rows, so that the effect of the encoding and of the method can be told
/// apart).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Encoding {
    /// The raw observation (SPEC §2.1 layout) times [`OBS_SCALE`]: the baselines' own input.
    #[default]
    Raw,
    /// GMAH's low-level features of the same observation: egocentric, trash sorted uncontested
    /// and nearest first, with the "who is nearer" values
    /// ([`crate::envs::trash::features::egocentric_with`] with the default
    /// [`Contest`](crate::envs::trash::features::Contest) at the env's capacity), times
    /// [`OBS_SCALE`]. GMAH also normalises them by running statistics; the baselines keep their
    /// fixed scale (nothing to checkpoint), so the encoding is the only change.
    Features,
}

/// Writes one agent's encoded observation ([`Encoding`]).
#[derive(Debug, Clone)]
pub struct ObsEncoder {
    pub encoding: Encoding,
    raw_dim: usize,
    n_agents: usize,
    n_trash: usize,
    width: usize,
    kinds: crate::envs::trash::features::SlotKinds,
    contest: crate::envs::trash::features::Contest,
}

impl ObsEncoder {
    /// The encoder for observations of environments configured as `env`. The features read the
    /// trash kinds of a seeded layout ([`crate::envs::trash::features::SlotKinds::seeded`]),
    /// exact for every layout the baselines train and are evaluated on.
    pub fn new(encoding: Encoding, env: &TrashGridConfig, dims: Dims) -> Self {
        use crate::envs::trash::features::{egocentric_dim_with, Contest, SlotKinds};
        let contest = Contest {
            capacity: env.capacity,
            free_first: true,
        };
        let n_trash = env.n_trash();
        let width = match encoding {
            Encoding::Raw => dims.obs_dim,
            Encoding::Features => egocentric_dim_with(
                dims.n_agents,
                n_trash,
                env.n_station_cells(),
                Some(&contest),
            ),
        };
        ObsEncoder {
            encoding,
            raw_dim: dims.obs_dim,
            n_agents: dims.n_agents,
            n_trash,
            width,
            kinds: SlotKinds::seeded(n_trash, usize::from(env.n_small)),
            contest,
        }
    }

    /// Width of an encoded observation.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Encodes the raw observation `raw` (`obs_dim` long) into `out` (`width` long).
    pub fn write(&self, raw: &[f32], out: &mut [f32]) {
        let out = &mut out[..self.width];
        match self.encoding {
            Encoding::Raw => {
                for (o, &x) in out.iter_mut().zip(&raw[..self.raw_dim]) {
                    *o = x * OBS_SCALE;
                }
            }
            Encoding::Features => {
                crate::envs::trash::features::egocentric_with(
                    &raw[..self.raw_dim],
                    self.n_agents,
                    self.n_trash,
                    &self.kinds,
                    Some(&self.contest),
                    out,
                );
                out.iter_mut().for_each(|x| *x *= OBS_SCALE);
            }
        }
    }

    /// Writes `[encoded obs | one_hot(agent)]` into `row` (`width + n_agents` long): the input
    /// row of the shared actor and of IPPO's local critic.
    pub fn write_row(&self, row: &mut [f32], raw: &[f32], agent: usize) {
        self.write(raw, row);
        let ids = &mut row[self.width..self.width + self.n_agents];
        ids.iter_mut().for_each(|x| *x = 0.0);
        ids[agent] = 1.0;
    }
}

/// The shared decentralised actor of MAPPO, IPPO and COMA: an MLP on
/// `[encoded obs | agent one-hot]` ([`ObsEncoder`]; the raw encoding is `obs / 9`) under
/// `actor.*` (orthogonal init, gain sqrt 2 hidden and 0.01 output, as the MAPPO code).
#[derive(Debug, Clone)]
pub struct Actor {
    pub net: Mlp,
    pub dims: Dims,
    pub encoder: ObsEncoder,
}

impl Actor {
    pub fn new(
        dims: Dims,
        encoder: ObsEncoder,
        hidden: &[usize],
        varmap: &VarMap,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        let vb = VarBuilder::from_varmap(varmap, DType::F32, &Device::Cpu);
        let mut sizes = vec![encoder.width() + dims.n_agents];
        sizes.extend(hidden);
        sizes.push(dims.n_actions);
        let net = Mlp::new(vb.pp("actor"), &sizes)?;
        net.init_orthogonal(varmap, 2f64.sqrt(), 0.01, rng)?;
        Ok(Actor { net, dims, encoder })
    }

    /// Width of an input row.
    pub fn in_dim(&self) -> usize {
        self.encoder.width() + self.dims.n_agents
    }

    /// Actor input rows `[n_envs * n_agents, in_dim]` for raw observations `[env][agent][obs]`.
    pub fn rows(&self, raw_obs: &[f32], out: &mut Vec<f32>) {
        let d = self.dims;
        let w = self.in_dim();
        let n = raw_obs.len() / d.obs_dim;
        out.resize(n * w, 0.0);
        for r in 0..n {
            self.encoder.write_row(
                &mut out[r * w..(r + 1) * w],
                &raw_obs[r * d.obs_dim..(r + 1) * d.obs_dim],
                r % d.n_agents,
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
        let (w, na) = (self.in_dim(), self.dims.n_actions);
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actor_row_scales_and_tags_the_agent() {
        let d = Dims {
            n_agents: 3,
            obs_dim: 2,
            state_dim: 1,
            n_actions: 2,
        };
        let enc = ObsEncoder::new(Encoding::Raw, &TrashGridConfig::default(), d);
        let mut row = vec![9.0; 5];
        enc.write_row(&mut row, &[9.0, -4.5], 1);
        assert_eq!(row, vec![1.0, -0.5, 0.0, 1.0, 0.0]);
    }

    /// The raw encoding is `obs / 9` and the agent one-hot; the features are GMAH's (the low
    /// level's `egocentric_with` with the contest values at the env's capacity) scaled by 1/9.
    #[test]
    fn encoder_rows_are_the_raw_or_gmahs_features() {
        use crate::envs::trash::features::{egocentric_with, Contest, SlotKinds};
        use gmah_env::ParallelEnv;
        let cfg = TrashGridConfig::default();
        let mut env = crate::envs::trash::make_env(&cfg).unwrap();
        env.reset_in_place(4);
        let dims = Dims::of(&env);
        let mut raw = vec![0.0; dims.obs_dim];
        env.write_observation(1, &mut raw);
        let enc = ObsEncoder::new(Encoding::Raw, &cfg, dims);
        let mut row = vec![0.0; enc.width() + 3];
        enc.write_row(&mut row, &raw, 1);
        let mut want: Vec<f32> = raw.iter().map(|x| x * OBS_SCALE).collect();
        want.extend([0.0, 1.0, 0.0]);
        assert_eq!(row, want);

        let enc = ObsEncoder::new(Encoding::Features, &cfg, dims);
        let contest = Contest {
            capacity: cfg.capacity,
            free_first: true,
        };
        let kinds = SlotKinds::seeded(cfg.n_trash(), usize::from(cfg.n_small));
        let mut f = vec![0.0; enc.width()];
        egocentric_with(&raw, 3, cfg.n_trash(), &kinds, Some(&contest), &mut f);
        assert_ne!(enc.width(), dims.obs_dim);
        let mut row = vec![7.0; enc.width() + 3];
        enc.write_row(&mut row, &raw, 2);
        for (a, b) in row.iter().zip(&f) {
            assert_eq!(*a, b * OBS_SCALE);
        }
        assert_eq!(&row[enc.width()..], &[0.0, 0.0, 1.0]);
        // Both encodings give every baseline actor a network of the matching width.
        let vm = VarMap::new();
        let mut rng = crate::core::rng::rng_for(0, 0);
        let actor = Actor::new(dims, enc, &[8], &vm, &mut rng).unwrap();
        assert_eq!(actor.net.in_dim(), actor.in_dim());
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
