//! The in-process evaluation the node graph must reproduce (SPEC 4.2): the same environment,
//! policies and subgoal schedule stepped in one loop without DDS. Written independently of the
//! `lockstep` state machines, so agreement checks the graph, not one code path against itself.

use gmah_env::trash_grid::{TrashGrid, TrashGridConfig, TrashInfo, N_SUBGOALS};
use gmah_env::{EnvError, ParallelEnv};
use gmah_msgs::SubgoalStatus;

use crate::lockstep::ActionDigest;
use crate::policy::{decide, RobotPolicy, Schedule, SubgoalPolicy};

/// What one episode did.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeOutcome {
    pub episode: u32,
    pub seed: u64,
    pub steps: u32,
    pub team_return: f32,
    pub agent_returns: Vec<f32>,
    pub trash_delivered: u32,
    pub collisions: u32,
    pub terminated: bool,
    pub truncated: bool,
    pub action_hash: u64,
}

/// Runs episode `episode` (layout seed `seed + episode`, as the sim does) with one low-level
/// policy per robot and the coordinator's high level.
pub fn run_episode(
    config: &TrashGridConfig,
    seed: u64,
    episode: u32,
    schedule: &Schedule,
    robots: &mut [Box<dyn RobotPolicy>],
    high: &mut dyn SubgoalPolicy,
) -> Result<EpisodeOutcome, EnvError> {
    let mut env = TrashGrid::new(config.clone())?;
    let n = env.n_agents();
    let episode_seed = seed.wrapping_add(u64::from(episode));
    env.reset_in_place(episode_seed);
    let mut first = vec![0.0; env.observation_dim()];
    for (i, robot) in robots.iter_mut().enumerate() {
        env.write_observation(i, &mut first);
        robot.begin_episode(episode, Some(&first));
        high.begin_episode(i, episode, Some(&first));
    }
    let mut subgoal: Vec<Option<u8>> = vec![None; n];
    let mut steps_active = vec![0u32; n];
    let mut prev_obs: Vec<Option<Vec<f32>>> = vec![None; n];
    let mut infos = vec![TrashInfo::default(); n];
    let mut rewards = vec![0.0f32; n];
    let mut values = vec![0.0f32; N_SUBGOALS];
    let mut actions = vec![0u8; n];
    let mut out = EpisodeOutcome {
        episode,
        seed: episode_seed,
        steps: 0,
        team_return: 0.0,
        agent_returns: vec![0.0; n],
        trash_delivered: 0,
        collisions: 0,
        terminated: false,
        truncated: false,
        action_hash: 0,
    };
    let mut digest = ActionDigest::default();
    let mut t = 0u32;
    loop {
        for i in 0..n {
            let obs = {
                let mut o = vec![0.0; env.observation_dim()];
                env.write_observation(i, &mut o);
                o
            };
            let status = SubgoalStatus {
                subgoal: subgoal[i].unwrap_or(SubgoalStatus::NO_SUBGOAL),
                achieved: subgoal[i].is_some_and(|g| infos[i].achieved & (1 << g) != 0),
                steps_active: steps_active[i],
                ..Default::default()
            };
            high.values(i, &obs, &mut values);
            let triggered = match &prev_obs[i] {
                Some(prev) if schedule.adaptive => high.adaptive_trigger(i, prev, &obs),
                _ => false,
            };
            let g = match decide(schedule, &status, triggered) {
                Some(_reason) => {
                    // A new decision restarts the count, even for the same subgoal.
                    let g = high.choose(i, &obs, &values);
                    subgoal[i] = Some(g);
                    steps_active[i] = 0;
                    g
                }
                None => status.subgoal,
            };
            actions[i] = robots[i].act(&obs, g);
            steps_active[i] += 1;
            prev_obs[i] = Some(obs);
        }
        digest.push(t, &actions);
        let status = env.step_in_place(&actions, &mut rewards, &mut infos)?;
        t += 1;
        for i in 0..n {
            out.agent_returns[i] += rewards[i];
            out.collisions += u32::from(infos[i].collided);
            out.trash_delivered += u32::from(infos[i].delivered);
        }
        if status.done() {
            out.terminated = status.terminated;
            out.truncated = status.truncated;
            break;
        }
    }
    out.steps = t;
    out.team_return = out.agent_returns.iter().sum();
    out.action_hash = digest.value();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::{RandomRobot, RandomSubgoals};

    fn random_team(seed: u64) -> (Vec<Box<dyn RobotPolicy>>, RandomSubgoals) {
        let robots = (0..3)
            .map(|i| Box::new(RandomRobot::new(seed, i, 6)) as Box<dyn RobotPolicy>)
            .collect();
        (robots, RandomSubgoals::new(seed, 3, 4))
    }

    #[test]
    fn episodes_are_reproducible_and_differ_by_seed() {
        let config = TrashGridConfig::default();
        let schedule = Schedule::default();
        let (mut robots, mut high) = random_team(4);
        let a = run_episode(&config, 4, 2, &schedule, &mut robots, &mut high).expect("runs");
        // A fresh team, after another episode first: the same episode comes out the same.
        let (mut robots, mut high) = random_team(4);
        run_episode(&config, 4, 0, &schedule, &mut robots, &mut high).expect("runs");
        let b = run_episode(&config, 4, 2, &schedule, &mut robots, &mut high).expect("runs");
        assert_eq!(a, b);
        assert_eq!(a.steps, 128, "a random team does not clear the grid");
        assert!(a.truncated && !a.terminated);
        let c = run_episode(&config, 4, 3, &schedule, &mut robots, &mut high).expect("runs");
        assert_ne!(a.action_hash, c.action_hash);
        // Every agent pays -0.01 per step, plus collisions, plus deliveries.
        let floor = -0.01 * 128.0 * 3.0 - 0.1 * a.collisions as f32;
        assert!(a.team_return >= floor - 1e-3, "{} < {floor}", a.team_return);
    }
}
