//! The per-step decisions of the GMAH team with the committed checkpoint
//! (`checkpoints/gmah_trash`), exactly as the nodes run them and time them
//! (`gmah_nodes::decision_stats`):
//! - `robot decision`: `RobotCore::act` with `GmahRobot` (features from the observation,
//!   low-level forward, action mask, sampling), the region `robot_node` times;
//! - `coordinator decision`: every `CoordinatorCore` call of one step with `GmahSubgoals` and
//!   `GmahMixer` (the state, then each robot's observation and status: 3 high-level policies,
//!   the adaptive trigger, feasibility masks, the choices; then the mixer), the region
//!   `coordinator_node` times.
//!
//! The inputs are the messages of real episodes: the team first plays them in-process through
//! the same state machines, then the bench replays them (episodes renumbered each pass, so every
//! sample is fresh to the state machines).
//!
//! Each is also measured on the candle path (`... (candle)`, `*_candle` in the JSON): the same
//! decisions with every forward through candle and without the coordinator's memo, which is
//! what the nodes ran before issue 18 (the "before" figures in nodes/README.md).
//!
//! `cargo bench -p gmah_nodes --bench decision` prints criterion's figures, then one JSON line
//! per decision with the median and p99 of single calls (`median_us`, `p99_us`).

use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, Criterion};
use gmah_env::trash_grid::{TrashGrid, TrashInfo};
use gmah_env::ParallelEnv;
use gmah_msgs::{GridState, Limits, Observation, Stamp, SubgoalCommand, SubgoalStatus};
use gmah_nodes::gmah::{self, GmahMixer, GmahRobot, GmahSubgoals};
use gmah_nodes::lockstep::{grid_state, observation_msg, CoordinatorCore, RobotCore, RobotStep};
use gmah_nodes::node::median_p99;
use gmah_nodes::policy::{GoalMixer, RobotPolicy, SubgoalPolicy};
use gmah_trainer::gmah::trash::deploy::{agent_rngs, ActMode, Pipeline, SlotKinds};
use rand_chacha::ChaCha8Rng;

const SEED: u64 = 0;

/// One step's samples, as the nodes receive them.
#[derive(Clone)]
struct StepMsgs {
    state: GridState,
    obs: Vec<Observation>,
    status: Vec<SubgoalStatus>,
    commands: Vec<SubgoalCommand>,
}

fn setup() -> (Arc<Pipeline>, Limits) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../checkpoints/gmah_trash");
    let spec_limits = |p: &Pipeline| Limits {
        n_agents: p.low.nets.spec.n_agents as u8,
        n_actions: p.low.nets.spec.n_actions as u8,
        n_subgoals: 4,
        observation_dim: p.low.nets.spec.raw_obs_dim,
    };
    let p = Pipeline::load(&path).expect("checkpoints/gmah_trash loads");
    let limits = spec_limits(&p);
    (
        gmah::load_pipeline(&path, &limits).expect("the checkpoint fits"),
        limits,
    )
}

/// Plays `episodes` episodes through the robot and coordinator state machines (as the graph
/// does, minus DDS) and returns every non-terminal step's samples.
fn play(p: &Arc<Pipeline>, limits: Limits, episodes: u32) -> Vec<StepMsgs> {
    let n = usize::from(limits.n_agents);
    let mut env = TrashGrid::new(p.env.clone()).expect("env");
    let mut robots: Vec<(RobotCore, GmahRobot)> = (0..n)
        .map(|i| {
            (
                RobotCore::new(i as u8, limits),
                GmahRobot::new(p.clone(), SEED, i),
            )
        })
        .collect();
    let mut coord = CoordinatorCore::new(limits, gmah::schedule_of(p));
    let mut high = GmahSubgoals::new(p.clone(), SEED);
    let mut mixer = GmahMixer::new(p.clone());
    let mut state = vec![0.0; env.spec().state_dim];
    let (mut rewards, mut infos) = (vec![0.0; n], vec![TrashInfo::default(); n]);
    let mut out = Vec::new();
    for episode in 0..episodes {
        env.reset_in_place(SEED + u64::from(episode));
        let mut step = 0;
        loop {
            let stamp = Stamp::new(episode, step);
            let msgs = StepMsgs {
                state: grid_state(&env, stamp, &mut state),
                obs: (0..n)
                    .map(|i| observation_msg(&env, stamp, i, rewards[i], &infos[i]))
                    .collect(),
                status: Vec::new(),
                commands: Vec::new(),
            };
            let done = msgs.obs[0].done();
            let mut msgs = msgs;
            coord.on_state(&msgs.state).expect("state");
            let mut actions = vec![0u8; n];
            for (i, (core, policy)) in robots.iter_mut().enumerate() {
                let (report, _) = core.on_observation(&msgs.obs[i], policy).expect("obs");
                let cmd = coord
                    .on_observation(i as u8, &msgs.obs[i], &mut high)
                    .expect("obs");
                assert!(cmd.is_none(), "no status yet");
                let RobotStep::Report(status) = report else {
                    continue;
                };
                let cmd = coord
                    .on_status(i as u8, &status, &mut high)
                    .expect("status")
                    .expect("decided");
                core.on_command(&cmd).expect("command");
                actions[i] = core.act(policy).expect("pending").action;
                msgs.status.push(status);
                msgs.commands.push(cmd);
            }
            if done {
                break;
            }
            coord.joint_value(&mut mixer).expect("every robot decided");
            out.push(msgs);
            env.step_in_place(&actions, &mut rewards, &mut infos)
                .expect("step");
            step += 1;
        }
        rewards.iter_mut().for_each(|r| *r = 0.0);
        infos.iter_mut().for_each(|i| *i = TrashInfo::default());
    }
    out
}

/// The slot kinds of an episode from its step-0 observation (the seeded ones otherwise).
fn kinds_of(p: &Pipeline, first_obs: Option<&[f32]>) -> SlotKinds {
    first_obs
        .and_then(|o| p.kinds_from_first_observation(o).ok())
        .unwrap_or_else(|| p.seeded_kinds())
}

/// `GmahRobot` as it was before the host forwards: every step through candle.
struct CandleRobot {
    p: Arc<Pipeline>,
    mode: ActMode,
    agent: usize,
    rng: ChaCha8Rng,
    kinds: SlotKinds,
}

impl RobotPolicy for CandleRobot {
    fn begin_episode(&mut self, episode: u32, first_obs: Option<&[f32]>) {
        self.rng = agent_rngs(self.mode.seed, u64::from(episode), self.agent).1;
        self.kinds = kinds_of(&self.p, first_obs);
    }
    fn act(&mut self, obs: &[f32], subgoal: u8) -> u8 {
        let (low, g) = (&self.p.low, usize::from(subgoal));
        let a = if self.mode.low_sampled {
            low.sample_candle(self.agent, obs, &self.kinds, g, &mut self.rng)
        } else {
            low.act_candle(self.agent, obs, &self.kinds, g)
        };
        a.expect("a valid observation")
    }
}

/// `GmahSubgoals` as it was before: candle forwards, the trigger recomputing both
/// observations' features and values.
struct CandleSubgoals {
    p: Arc<Pipeline>,
    kinds: Vec<SlotKinds>,
}

impl SubgoalPolicy for CandleSubgoals {
    fn begin_episode(&mut self, agent: usize, _episode: u32, first_obs: Option<&[f32]>) {
        self.kinds[agent] = kinds_of(&self.p, first_obs);
    }
    fn values(&mut self, agent: usize, obs: &[f32], values: &mut [f32]) {
        let q = self
            .p
            .high
            .goal_values_candle(agent, obs, &self.kinds[agent]);
        values.copy_from_slice(&q.expect("a valid observation")[..values.len()]);
    }
    fn choose(&mut self, agent: usize, obs: &[f32], values: &[f32]) -> u8 {
        // The default mode's high level is greedy: no stream to draw from.
        self.p.choose_subgoal(obs, &self.kinds[agent], values, None) as u8
    }
    fn adaptive_trigger(&mut self, agent: usize, prev_obs: &[f32], obs: &[f32]) -> bool {
        let (p, kinds) = (&self.p, &self.kinds[agent]);
        let tr = p
            .trigger
            .as_ref()
            .expect("the committed pipeline has a trigger");
        let phi_t = tr.features(&p.low, prev_obs, kinds).expect("features");
        let phi_next = tr.features(&p.low, obs, kinds).expect("features");
        let q_t = p
            .high
            .goal_values_candle(agent, prev_obs, kinds)
            .expect("values");
        let q_next = p
            .high
            .goal_values_candle(agent, obs, kinds)
            .expect("values");
        tr.fires(&phi_t, &phi_next, &q_t, &q_next)
    }
}

/// `GmahMixer` as it was before: the candle mixer.
struct CandleMixer(Arc<Pipeline>);

impl GoalMixer for CandleMixer {
    fn q_tot(&mut self, state: &[f32], agent_q: &[f32]) -> f32 {
        let m = self
            .0
            .mixer
            .as_ref()
            .expect("the committed pipeline has a mixer");
        m.q_tot(state, agent_q).expect("q_tot")
    }
}

/// The trace's steps over and over, episodes renumbered on every pass.
struct Replay {
    steps: Vec<StepMsgs>,
    next: usize,
    pass: u32,
    span: u32,
}

impl Replay {
    fn new(steps: Vec<StepMsgs>) -> Self {
        let span = steps.last().map_or(0, |s| s.state.episode) + 1;
        Replay {
            steps,
            next: 0,
            pass: 0,
            span,
        }
    }

    fn next(&mut self) -> StepMsgs {
        if self.next == self.steps.len() {
            self.next = 0;
            self.pass += 1;
        }
        let mut s = self.steps[self.next].clone();
        self.next += 1;
        let e = self.pass * self.span + s.state.episode;
        s.state.episode = e;
        s.obs.iter_mut().for_each(|o| o.episode = e);
        s.status.iter_mut().for_each(|o| o.episode = e);
        s.commands.iter_mut().for_each(|o| o.episode = e);
        s
    }
}

/// A robot fed the replay: each call readies one step (untimed) and returns the time of
/// `RobotCore::act` on it.
struct RobotBench<P: RobotPolicy> {
    core: RobotCore,
    policy: P,
    replay: Replay,
    agent: usize,
}

impl<P: RobotPolicy> RobotBench<P> {
    fn decide(&mut self) -> Duration {
        let s = self.replay.next();
        let i = self.agent;
        self.core
            .on_observation(&s.obs[i], &mut self.policy)
            .expect("obs");
        self.core.on_command(&s.commands[i]).expect("command");
        let t = Instant::now();
        let action = self.core.act(&mut self.policy);
        let d = t.elapsed();
        criterion::black_box(action.expect("pending"));
        d
    }
}

/// The coordinator fed the replay: each call is one step's core calls, timed together.
struct CoordinatorBench<S: SubgoalPolicy, M: GoalMixer> {
    core: CoordinatorCore,
    high: S,
    mixer: M,
    replay: Replay,
}

impl<S: SubgoalPolicy, M: GoalMixer> CoordinatorBench<S, M> {
    fn decide(&mut self) -> Duration {
        let s = self.replay.next();
        let t = Instant::now();
        self.core.on_state(&s.state).expect("state");
        for i in 0..s.obs.len() {
            let a = i as u8;
            self.core
                .on_observation(a, &s.obs[i], &mut self.high)
                .expect("obs");
            let cmd = self.core.on_status(a, &s.status[i], &mut self.high);
            criterion::black_box(cmd.expect("status").expect("decided"));
        }
        let joint = self.core.joint_value(&mut self.mixer);
        let d = t.elapsed();
        criterion::black_box(joint.expect("every robot decided"));
        d
    }
}

fn json_line(name: &str, mut us: Vec<f32>) {
    let calls = us.len();
    let (median, p99) = median_p99(&mut us);
    let mean = us.iter().map(|&v| f64::from(v)).sum::<f64>() / calls.max(1) as f64;
    println!(
        "{}",
        serde_json::json!({
            "bench": name,
            "calls": calls,
            "median_us": median,
            "p99_us": p99,
            "mean_us": mean,
        })
    );
}

fn decisions(c: &mut Criterion) {
    // As every node does (`node::node_main`): candle's batch-1 ops on one thread. Set before
    // candle's pool exists; a RAYON_NUM_THREADS in the environment still wins.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    let (p, limits) = setup();
    let steps = play(&p, limits, 20);
    let n = usize::from(limits.n_agents);
    let mut robot = RobotBench {
        core: RobotCore::new(0, limits),
        policy: GmahRobot::new(p.clone(), SEED, 0),
        replay: Replay::new(steps.clone()),
        agent: 0,
    };
    let mut coord = CoordinatorBench {
        core: CoordinatorCore::new(limits, gmah::schedule_of(&p)),
        high: GmahSubgoals::new(p.clone(), SEED),
        mixer: GmahMixer::new(p.clone()),
        replay: Replay::new(steps.clone()),
    };
    let mode = p.default_mode(SEED);
    assert!(!mode.high_sampled, "CandleSubgoals chooses greedily");
    let mut robot_candle = RobotBench {
        core: RobotCore::new(0, limits),
        policy: CandleRobot {
            p: p.clone(),
            mode,
            agent: 0,
            rng: agent_rngs(SEED, 0, 0).1,
            kinds: p.seeded_kinds(),
        },
        replay: Replay::new(steps.clone()),
        agent: 0,
    };
    let mut coord_candle = CoordinatorBench {
        core: CoordinatorCore::new(limits, gmah::schedule_of(&p)),
        high: CandleSubgoals {
            p: p.clone(),
            kinds: vec![p.seeded_kinds(); n],
        },
        mixer: CandleMixer(p.clone()),
        replay: Replay::new(steps),
    };
    c.bench_function("robot decision", |b| {
        b.iter_custom(|iters| (0..iters).map(|_| robot.decide()).sum())
    });
    c.bench_function("robot decision (candle)", |b| {
        b.iter_custom(|iters| (0..iters).map(|_| robot_candle.decide()).sum())
    });
    c.bench_function("coordinator decision", |b| {
        b.iter_custom(|iters| (0..iters).map(|_| coord.decide()).sum())
    });
    c.bench_function("coordinator decision (candle)", |b| {
        b.iter_custom(|iters| (0..iters).map(|_| coord_candle.decide()).sum())
    });
    // Single calls, for the median and the tail; the two paths alternate in blocks so a
    // change of load on the shared machine hits both.
    let us = |d: Duration| d.as_secs_f32() * 1e6;
    let (mut r, mut rc, mut k, mut kc) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for _ in 0..10 {
        r.extend((0..2_000).map(|_| us(robot.decide())));
        rc.extend((0..2_000).map(|_| us(robot_candle.decide())));
        k.extend((0..500).map(|_| us(coord.decide())));
        kc.extend((0..500).map(|_| us(coord_candle.decide())));
    }
    json_line("robot_decision", r);
    json_line("robot_decision_candle", rc);
    json_line("coordinator_decision", k);
    json_line("coordinator_decision_candle", kc);
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .sample_size(20)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    targets = decisions
}
criterion_main!(benches);
