//! Stage 2, the Trash-Grid high level `pi_h(g | o_i, agent)` (SPEC §3.2-3.3), read top to
//! bottom: config, trigger pre-training, SMDP transitions, training loop, loading.
//!
//! - PPO over the 4 subgoals per agent (shared network with an agent-id one-hot by default, one
//!   network per agent as an option), the low level frozen (loaded from `low/`).
//! - Rollouts are whole episodes of the batched team ([`crate::gmah::trash::team::Team`]): a subgoal
//!   stays until it is achieved, `C` steps pass, or (GMAH-adapt) the adaptive trigger fires;
//!   every closed segment of agent i is one SMDP transition
//!   `<o_t, g_t, sum of r_i over the segment, o_{t+c}>` with discount `gamma^c`
//!   ([`crate::gmah::her::smdp`]); truncation bootstraps from `V(o_final)`.
//! - Reward: each agent's individual environment reward (the paper's setting: agents only see
//!   their own rewards), or the team reward (`reward: "team"`).
//! - The high level reads observations through the low level's frozen normaliser.
//! - GMAH-adapt pre-trains the trigger's autoencoder ([`crate::gmah::trigger`]) on
//!   `trigger.pretrain_frames` joint steps of the frozen low level under uniformly random
//!   subgoals (R_h = the agent's reward); those frames are reported in `meta.json`
//!   (`extra.trigger_pretrain_frames`) and not counted as high-level frames. The autoencoder is
//!   saved with the high level (`trigger.*` tensors in `model.safetensors`).

use std::path::Path;
use std::time::Instant;

use gmah_env::trash_grid::{TrashGridConfig, N_SUBGOALS};
use gmah_env::ParallelEnv;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::algos::ppo::PpoConfig;
use crate::core::gae::{gae, GaeInput};
use crate::core::optim::{linear_lr, Adam};
use crate::core::rng::{derive, rng_for};
use crate::envs::trash::{make_env, ENV_NAME};
use crate::error::{Result, TrainerError};
use crate::gmah::her::smdp;
use crate::gmah::scheduler::SchedulerConfig;
use crate::gmah::trash::low::update_nets;
use crate::gmah::trash::nets::{AgentNets, NetsSpec};
use crate::gmah::trash::team::{DecisionMode, StepRecord, SwitchCounts, Team};
use crate::gmah::trigger::{Autoencoder, TriggerConfig};
use crate::harness::checkpoint::{load_into_varmap, Meta, RunDir, MODEL_FILE};
use crate::harness::logger::EpisodeWindow;
use crate::harness::{Extra, Net, Opened, Parts, Run, RunOpts, RunSpec, RunSummary, TrainState};
use crate::pool::Episode;
use crate::rollout::{Rollout, Timing};

/// Algorithm name in `meta.json`.
pub const ALGORITHM: &str = "gmah-trash-high";

/// Which reward the high level maximises.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HighReward {
    /// The agent's own environment reward (paper).
    Individual,
    /// The sum over agents.
    Team,
}

/// High-level hyper-parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HighConfig {
    /// PPO settings; `total_frames` counts joint env steps, `n_envs` is episodes per update
    /// (`n_steps`, `n_minibatches` unused). Ours: lr 5e-4, 4 epochs, clip 0.2, entropy 0.01.
    pub ppo: PpoConfig,
    /// Decisions per PPO minibatch.
    pub minibatch_size: usize,
    /// Switching rule: C = 16 (SPEC) and adaptive on (GMAH-adapt); `adaptive: false` is GMAH-no.
    pub scheduler: SchedulerConfig,
    /// The adaptive trigger (autoencoder and eps1 / eps2).
    pub trigger: TriggerConfig,
    /// Shared network with agent id (default) or one per agent.
    pub shared: bool,
    pub reward: HighReward,
    /// The frozen low level acts greedily (argmax) instead of sampling.
    pub low_greedy: bool,
    /// Feasibility masks on the subgoal choice, at training and at deployment (ours, issue 13):
    /// no PutTrash with empty hands, no pickup when full or when no such trash is left
    /// ([`crate::envs::trash::feasible_goals`]). Run folders written before it existed read `false`.
    #[serde(default = "legacy_false")]
    pub mask: bool,
    /// Temperature of the frozen low level's sampled actions, at training and at deployment
    /// (ours, issue 13; 1 = the trained policy as is, smaller = closer to greedy, which
    /// deadlocks robots that face each other). Old folders read 1.
    #[serde(default = "legacy_one")]
    pub low_temperature: f32,
}

fn legacy_one() -> f32 {
    1.0
}

/// The value a key added after a run folder was written takes when that folder is read back.
fn legacy_false() -> bool {
    false
}

impl Default for HighConfig {
    fn default() -> Self {
        HighConfig {
            ppo: PpoConfig {
                total_frames: 600_000,
                n_envs: 16,
                n_steps: 128,
                lr: 5e-4,
                epochs: 4,
                n_minibatches: 1,
                clip_coef: 0.2,
                checkpoint_every: 10,
                hidden: vec![64, 64],
                ..PpoConfig::default()
            },
            minibatch_size: 64,
            scheduler: SchedulerConfig::default(),
            // Thresholds pinned to the values the committed pipeline was trained with (the
            // DoorKey sweep's eps1 = 0.5, eps2 = 0.3); see checkpoints/gmah_trash/RECIPE.md for
            // the Trash-Grid evaluation sweep.
            trigger: TriggerConfig {
                pretrain_frames: 8_192,
                thresholds: crate::gmah::scheduler::AdaptiveThresholds {
                    eps1: 0.5,
                    eps2: 0.3,
                },
                ..TriggerConfig::default()
            },
            shared: true,
            // Team reward (ours, issue 13): measured on the same low level, 7.51 against 7.45
            // team return and 41.3 against 42.5 steps per cleared episode (RECIPE.md).
            reward: HighReward::Team,
            low_greedy: false,
            mask: true,
            // Measured in RECIPE.md: 0.5 clears in fewer steps than 1 at the same collisions.
            low_temperature: 0.5,
        }
    }
}

/// One agent's SMDP transitions from recorded steps: for each `(env, agent)` stream, the list of
/// `(row, goal, log_prob, value, reward, discount, next_value, terminal)` in time order.
pub struct Smdp {
    pub rows: Vec<f32>,
    pub agent: Vec<usize>,
    pub goals: Vec<u32>,
    pub log_probs: Vec<f32>,
    pub values: Vec<f32>,
    pub rewards: Vec<f32>,
    pub discounts: Vec<f32>,
    pub next_values: Vec<f32>,
    pub terminal: Vec<bool>,
    /// Transition indices per stream, in time order.
    pub streams: Vec<Vec<usize>>,
    /// `[transitions, 4]` feasibility-mask logit bias of each decision, or empty when the team
    /// did not mask ([`crate::envs::trash::mask_bias`]).
    pub bias: Vec<f32>,
}

/// Builds the SMDP transitions of `records` (one batch of whole episodes of `n_envs` envs with
/// `n_agents` agents; high-level input width `w`).
pub fn smdp_transitions(
    records: &[StepRecord],
    n_envs: usize,
    n_agents: usize,
    w: usize,
    reward: HighReward,
    gamma: f32,
) -> Smdp {
    let mut out = Smdp {
        rows: Vec::new(),
        agent: Vec::new(),
        goals: Vec::new(),
        log_probs: Vec::new(),
        values: Vec::new(),
        rewards: Vec::new(),
        discounts: Vec::new(),
        next_values: Vec::new(),
        terminal: Vec::new(),
        streams: vec![Vec::new(); n_envs * n_agents],
        bias: Vec::new(),
    };
    let masked = records
        .iter()
        .any(|r| r.feasible.iter().any(|&f| f != 0b1111));
    // Open segment per stream: (row, goal, log_prob, value, rewards so far).
    type Open = (Vec<f32>, usize, f32, f32, Vec<f32>, u8);
    let mut open: Vec<Option<Open>> = vec![None; n_envs * n_agents];
    for r in records {
        let team: f32 = r.rewards.iter().sum();
        for ag in 0..n_agents {
            let k = r.env * n_agents + ag;
            if let Some((lp, v)) = r.decided[ag] {
                open[k] = Some((
                    r.rows[ag * w..(ag + 1) * w].to_vec(),
                    r.goals[ag],
                    lp,
                    v,
                    Vec::new(),
                    r.feasible[ag],
                ));
            }
            let Some(seg) = open[k].as_mut() else {
                continue;
            };
            seg.4.push(match reward {
                HighReward::Individual => r.rewards[ag],
                HighReward::Team => team,
            });
            if r.closed[ag] {
                let (row, g, lp, v, rs, feasible) = open[k].take().expect("checked above");
                if masked {
                    out.bias.extend(crate::envs::trash::mask_bias(feasible));
                }
                let (sum, disc) = smdp(&rs, gamma);
                out.streams[k].push(out.goals.len());
                out.rows.extend_from_slice(&row);
                out.agent.push(ag);
                out.goals.push(g as u32);
                out.log_probs.push(lp);
                out.values.push(v);
                out.rewards.push(sum);
                out.discounts.push(disc);
                out.next_values.push(r.next_values[ag]);
                out.terminal.push(r.status.terminated);
            }
        }
    }
    out
}

/// PPO rows of the SMDP transitions (GAE with per-transition discounts `gamma^c`).
pub fn smdp_rollout(t: &Smdp, w: usize, lambda: f32) -> Rollout {
    let n = t.goals.len();
    let mut adv = vec![0.0; n];
    let mut ret = vec![0.0; n];
    for s in &t.streams {
        if s.is_empty() {
            continue;
        }
        let g = |v: &[f32]| s.iter().map(|&i| v[i]).collect::<Vec<f32>>();
        let term: Vec<bool> = s.iter().map(|&i| t.terminal[i]).collect();
        let cut: Vec<bool> = (0..s.len()).map(|j| j + 1 == s.len()).collect();
        let mut a = vec![0.0; s.len()];
        let mut rt = vec![0.0; s.len()];
        gae(
            &GaeInput {
                n_envs: 1,
                rewards: &g(&t.rewards),
                values: &g(&t.values),
                next_values: &g(&t.next_values),
                terminal: &term,
                cut: &cut,
                discounts: &g(&t.discounts),
            },
            lambda,
            &mut a,
            &mut rt,
        );
        for (j, &i) in s.iter().enumerate() {
            adv[i] = a[j];
            ret[i] = rt[j];
        }
    }
    Rollout {
        input_dim: w,
        inputs: t.rows.clone(),
        actions: t.goals.clone(),
        log_probs: t.log_probs.clone(),
        values: t.values.clone(),
        rewards: t.rewards.clone(),
        advantages: adv,
        returns: ret,
        logit_bias: t.bias.clone(),
    }
}

/// The high level's network bundle for `low`'s environment, sharing its normaliser.
pub fn high_nets(low: &AgentNets, hidden: &[usize], shared: bool, seed: u64) -> Result<AgentNets> {
    let spec = NetsSpec {
        n_goals: 0,
        n_actions: N_SUBGOALS,
        n_agents: low.spec.n_agents,
        hidden: hidden.to_vec(),
        shared,
        action_mask: false,
        ..low.spec.clone()
    };
    let mut n = AgentNets::new(&spec, seed)?;
    n.norm = low.norm.clone();
    Ok(n)
}

/// Pre-trains the trigger on the frozen low level under uniformly random subgoals. Returns the
/// autoencoder, the joint steps used and the final (reconstruction, reward) losses.
pub fn pretrain_trigger(
    low: &AgentNets,
    high: &AgentNets,
    cfg: &HighConfig,
    env_cfg: &TrashGridConfig,
    rng: &mut ChaCha8Rng,
) -> Result<(Autoencoder, u64, (f64, f64))> {
    let d = low.spec.obs_dim;
    let ae = Autoencoder::new(d, &cfg.trigger, &mut rng_for(cfg.ppo.seed, 30))?;
    let mut envs = (0..cfg.ppo.n_envs)
        .map(|_| make_env(env_cfg))
        .collect::<Result<Vec<_>>>()?;
    let team = Team {
        low,
        low_greedy: cfg.low_greedy,
        mask: cfg.mask,
        low_temperature: cfg.low_temperature,
        high,
        trigger: None,
        thresholds: cfg.trigger.thresholds,
        sched: SchedulerConfig {
            adaptive: false,
            ..cfg.scheduler
        },
        record: true,
    };
    let w = high.input_dim();
    let (mut obs, mut rh) = (Vec::new(), Vec::new());
    let mut frames = 0u64;
    let mut round = 0u64;
    let mut timing = Timing::default();
    while frames < cfg.trigger.pretrain_frames {
        let seeds: Vec<u64> = (0..envs.len())
            .map(|e| derive(cfg.ppo.seed, &[31, round, e as u64]))
            .collect();
        let (recs, _, _) = team.run(&mut envs, &seeds, DecisionMode::Uniform, rng, &mut timing)?;
        frames += recs.len() as u64;
        for r in &recs {
            for ag in 0..low.spec.n_agents {
                obs.extend_from_slice(&r.rows[ag * w..ag * w + d]);
                rh.push(r.rewards[ag]);
            }
        }
        round += 1;
    }
    let losses = ae.train(&obs, &rh, &cfg.trigger, rng)?;
    Ok((ae, frames, losses))
}

/// A loaded high level: networks, trigger, and the settings it was trained with.
pub struct LoadedHigh {
    pub nets: AgentNets,
    pub trigger: Option<Autoencoder>,
    pub cfg: HighConfig,
    pub meta: Meta,
}

/// Loads the high level of a `high/` run folder (the low level's normaliser comes with it).
pub fn load(run: &RunDir) -> Result<LoadedHigh> {
    let meta = run.meta_of(ALGORITHM, "a Trash-Grid high level")?;
    let spec: NetsSpec = meta.extra_as("nets", run)?;
    let cfg: HighConfig = meta.extra_as("config", run)?;
    let mut nets = AgentNets::new(&spec, 0)?;
    let model = run.load_checked(MODEL_FILE, &meta)?;
    nets.load(&model, "", &run.file(MODEL_FILE))?;
    nets.norm = meta.obs_norm_for(spec.obs_dim, run)?;
    let trigger = if model.keys().any(|k| k.starts_with("trigger.")) {
        let ae = Autoencoder::new(spec.obs_dim, &cfg.trigger, &mut rng_for(0, 0))?;
        load_into_varmap(&ae.varmap, &model, &run.file(MODEL_FILE), true)?;
        Some(ae)
    } else {
        None
    };
    Ok(LoadedHigh {
        nets,
        trigger,
        cfg,
        meta,
    })
}

/// The high level's training state (the frozen low level lives beside it).
struct HighState<'c> {
    nets: AgentNets,
    optims: Vec<Adam>,
    rng: ChaCha8Rng,
    window: EpisodeWindow,
    counts: SwitchCounts,
    /// The frozen adaptive trigger, saved with the high level (`trigger.*` tensors).
    trigger: Option<Autoencoder>,
    pretrain: serde_json::Value,
    cfg: &'c HighConfig,
    low_run: String,
}

impl TrainState for HighState<'_> {
    fn parts(&mut self) -> Parts<'_> {
        let (mut nets, optims, norm) = self.nets.parts("", &mut self.optims);
        if let Some(ae) = &self.trigger {
            nets.push(Net::plain(&ae.varmap));
        }
        Parts::stage(nets, optims, &mut self.rng, norm, &mut self.window)
    }

    fn extra(&self) -> serde_json::Value {
        serde_json::json!({
            "nets": self.nets.spec,
            "config": self.cfg,
            "low_run": self.low_run,
            "switches": self.counts,
            "trigger_pretrain": self.pretrain,
        })
    }

    fn restore_extra(&mut self, extra: &Extra) -> Result<()> {
        self.counts = extra.get("switches")?;
        self.pretrain = extra.raw("trigger_pretrain");
        Ok(())
    }
}

/// Trains the high level into `out` on top of the finished low level in `low_dir` (resuming a
/// checkpoint in `out`).
pub fn train(
    cfg: &HighConfig,
    env_cfg: &TrashGridConfig,
    low_dir: &Path,
    out: &Path,
    opts: &RunOpts,
) -> Result<RunSummary> {
    let p = &cfg.ppo;
    if p.n_envs == 0 || cfg.minibatch_size == 0 || p.epochs == 0 {
        return Err(TrainerError::Config(
            "high: n_envs, epochs and minibatch_size must be at least 1".into(),
        ));
    }
    if !(cfg.low_temperature > 0.0 && cfg.low_temperature.is_finite()) {
        return Err(TrainerError::Config(format!(
            "high: low_temperature must be a positive number, got {}",
            cfg.low_temperature
        )));
    }
    let (low, low_meta) = crate::gmah::trash::low::load(&RunDir::open(low_dir)?)?;
    if !low_meta.finished {
        return Err(TrainerError::BadRun {
            path: low_dir.to_path_buf(),
            msg: "the low level has not finished training (run `trash low` first)".into(),
        });
    }
    let spec = RunSpec::new(
        ALGORITHM,
        ENV_NAME,
        p.seed,
        p.total_frames,
        serde_json::to_value(env_cfg).unwrap_or_default(),
    );
    let mut run = match Run::open(out, cfg, spec, opts)? {
        Opened::Done(meta) => return Ok(RunSummary::of_finished(&meta, p.log_window)),
        Opened::Train(run) => *run,
    };
    let mut envs = (0..p.n_envs)
        .map(|_| make_env(env_cfg))
        .collect::<Result<Vec<_>>>()?;
    let spec = envs[0].spec();
    if spec.observation_dim != low.spec.raw_obs_dim || spec.n_agents != low.spec.n_agents {
        return Err(TrainerError::Config(format!(
            "high: the env ({} agents, obs {}) does not match the low level ({} agents, obs {})",
            spec.n_agents, spec.observation_dim, low.spec.n_agents, low.spec.raw_obs_dim
        )));
    }
    let nets = high_nets(&low, &p.hidden, cfg.shared, p.seed)?;
    let optims = nets.optimizers(p.max_grad_norm)?;
    let mut st = HighState {
        nets,
        optims,
        rng: rng_for(p.seed, 2),
        window: EpisodeWindow::new(p.log_window),
        counts: SwitchCounts::default(),
        trigger: None,
        pretrain: serde_json::Value::Null,
        cfg,
        low_run: low_dir.display().to_string(),
    };
    if cfg.scheduler.adaptive {
        if run.is_resume() {
            // Declared here, loaded with the rest of the checkpoint by `restore`.
            st.trigger = Some(Autoencoder::new(
                low.spec.obs_dim,
                &cfg.trigger,
                &mut rng_for(0, 0),
            )?);
        } else {
            let t0 = Instant::now();
            let (ae, frames, losses) = pretrain_trigger(&low, &st.nets, cfg, env_cfg, &mut st.rng)?;
            st.pretrain = serde_json::json!({
                "frames": frames, "reconstruction_loss": losses.0, "reward_loss": losses.1,
                "seconds": t0.elapsed().as_secs_f64(),
            });
            st.trigger = Some(ae);
        }
    }
    run.restore(&mut st)?;
    let w = st.nets.input_dim();
    while run.global_step < p.total_frames && !run.stop_requested() {
        let t_update = Instant::now();
        let lr = linear_lr(p.lr, run.global_step, p.total_frames, p.anneal_lr);
        let seeds: Vec<u64> = (0..envs.len())
            .map(|e| derive(p.seed, &[20, run.update, e as u64]))
            .collect();
        let team = Team {
            low: &low,
            low_greedy: cfg.low_greedy,
            mask: cfg.mask,
            low_temperature: cfg.low_temperature,
            high: &st.nets,
            trigger: st.trigger.as_ref(),
            thresholds: cfg.trigger.thresholds,
            sched: cfg.scheduler,
            record: true,
        };
        let (recs, eps, c) = team.run(
            &mut envs,
            &seeds,
            DecisionMode::Sample,
            &mut st.rng,
            &mut run.timing,
        )?;
        st.counts.add(&c);
        let frames = recs.len() as u64;
        for (e, ep) in eps.iter().enumerate() {
            st.window.push(Episode {
                env: e,
                ret: ep.team_return as f32,
                len: ep.length,
                success: ep.cleared,
            });
        }
        let tr = smdp_transitions(&recs, envs.len(), spec.n_agents, w, cfg.reward, p.gamma);
        let ro = smdp_rollout(&tr, w, p.gae_lambda);
        let t0 = Instant::now();
        let stats = update_nets(
            &st.nets,
            &mut st.optims,
            &ro,
            &tr.agent,
            p,
            cfg.minibatch_size,
            lr,
            &mut st.rng,
        )?;
        run.timing.update += t0.elapsed().as_secs_f64();
        run.end_update(frames, t_update, &st.window, &stats, lr, false)?;
        let (ret, len, succ) = st.window.stats();
        if opts.quiet && run.update % 10 == 0 {
            let delivered = eps.iter().map(|e| e.delivered as f64).sum::<f64>() / eps.len() as f64;
            log::info!(
                "high update {} step {}: team return {ret:.3}, clear {succ:.2}, len {len:.1}, delivered(last) {delivered:.2}, switches {:?}",
                run.update, run.global_step, st.counts
            );
        }
        if run.due(p.checkpoint_every) && run.global_step < p.total_frames {
            run.checkpoint(&mut st, false)?;
        }
    }
    let finished = run.global_step >= p.total_frames;
    run.finish(&mut st, finished)?;
    Ok(run.summary(&st.window, finished))
}
