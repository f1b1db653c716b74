//! The mixer stage's replay buffer: joint transitions recorded from the team's steps, sampled
//! uniformly into [`super::TdBatch`]es (not checkpointed; see [`super`]).

use super::*;
use crate::error::Result;
use crate::gmah::trash::team::StepRecord;
use candle_core::{Device, Tensor};
use gmah_env::trash_grid::N_SUBGOALS;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// One stored joint transition.
#[derive(Debug, Clone)]
pub(super) struct Transition {
    rows: Vec<f32>,
    next_rows: Vec<f32>,
    goals: Vec<u32>,
    state: Vec<f32>,
    next_state: Vec<f32>,
    reward: f32,
    terminal: bool,
    continuing: Vec<f32>,
    /// `[N * 4]` mask bias on `o'`, empty when the team does not mask.
    next_bias: Vec<f32>,
}

/// A ring buffer of joint transitions.
pub(super) struct Replay {
    cap: usize,
    items: Vec<Transition>,
    next: usize,
}

impl Replay {
    /// An empty ring of `cap` transitions.
    pub(super) fn new(cap: usize) -> Self {
        Replay {
            cap,
            items: Vec::new(),
            next: 0,
        }
    }

    pub(super) fn push(&mut self, t: Transition) {
        if self.items.len() < self.cap {
            self.items.push(t);
        } else {
            self.items[self.next] = t;
        }
        self.next = (self.next + 1) % self.cap;
    }

    pub(super) fn sample(
        &self,
        n: usize,
        n_agents: usize,
        persist: bool,
        rng: &mut ChaCha8Rng,
    ) -> Result<TdBatch> {
        let dev = Device::Cpu;
        let pick: Vec<&Transition> = (0..n)
            .map(|_| &self.items[rng.gen_range(0..self.items.len())])
            .collect();
        let w = pick[0].rows.len() / n_agents;
        let sd = pick[0].state.len();
        let cat = |f: &dyn Fn(&Transition) -> &[f32]| -> Vec<f32> {
            pick.iter().flat_map(|t| f(t).iter().copied()).collect()
        };
        Ok(TdBatch {
            rows: Tensor::from_vec(cat(&|t| &t.rows), (n * n_agents, w), &dev)?,
            next_rows: Tensor::from_vec(cat(&|t| &t.next_rows), (n * n_agents, w), &dev)?,
            goals: Tensor::from_vec(
                pick.iter()
                    .flat_map(|t| t.goals.iter().copied())
                    .collect::<Vec<u32>>(),
                n * n_agents,
                &dev,
            )?,
            states: Tensor::from_vec(cat(&|t| &t.state), (n, sd), &dev)?,
            next_states: Tensor::from_vec(cat(&|t| &t.next_state), (n, sd), &dev)?,
            rewards: Tensor::from_vec(pick.iter().map(|t| t.reward).collect::<Vec<_>>(), n, &dev)?,
            terminal: Tensor::from_vec(
                pick.iter()
                    .map(|t| if t.terminal { 1.0f32 } else { 0.0 })
                    .collect::<Vec<_>>(),
                n,
                &dev,
            )?,
            agents: (0..n * n_agents).map(|i| i % n_agents).collect(),
            continuing: if persist {
                Some(Tensor::from_vec(
                    cat(&|t| &t.continuing),
                    n * n_agents,
                    &dev,
                )?)
            } else {
                None
            },
            next_bias: if pick[0].next_bias.is_empty() {
                None
            } else {
                Some(Tensor::from_vec(
                    cat(&|t| &t.next_bias),
                    (n * n_agents, N_SUBGOALS),
                    &dev,
                )?)
            },
        })
    }
}

pub(super) fn transition(r: &StepRecord) -> Transition {
    Transition {
        rows: r.rows.clone(),
        next_rows: r.next_rows.clone(),
        goals: r.goals.iter().map(|&g| g as u32).collect(),
        state: r.state.clone(),
        next_state: r.next_state.clone(),
        reward: r.rewards.iter().sum(),
        terminal: r.status.terminated,
        continuing: r
            .closed
            .iter()
            .map(|&c| if c { 0.0 } else { 1.0 })
            .collect(),
        next_bias: r
            .next_feasible
            .iter()
            .flat_map(|&f| crate::envs::trash::mask_bias(f))
            .collect(),
    }
}
