//! Short learning tests: every algorithm, trained with a small budget on DoorKey, must clearly
//! beat a uniformly random policy on fresh evaluation episodes (same episodes for both).

mod common;

use gmah_trainer::algos::flat::FlatController;
use gmah_trainer::algos::{a2c, ppo};
use gmah_trainer::core::rng::rng_for;
use gmah_trainer::envs::doorkey::factory;
use gmah_trainer::gmah::doorkey::{high, low};
use gmah_trainer::harness::checkpoint::RunDir;

const T: u32 = 256;
const EPISODES: usize = 200;

fn flat_eval(dir: &std::path::Path) -> f64 {
    let (policy, _) = ppo::load_flat_policy(&RunDir::open(dir).unwrap()).unwrap();
    let mut c = FlatController::new(&policy, rng_for(1, 1), false);
    common::eval_with(&mut c, T, EPISODES).mean_return
}

#[test]
fn ppo_beats_random() {
    let d = common::tmp("learn-ppo");
    // A short budget anneals the learning rate early; lr 1e-3 learns DoorKey in ~250k frames.
    let cfg = ppo::PpoConfig {
        total_frames: 245_760,
        lr: 1e-3,
        ..Default::default()
    };
    ppo::train(&cfg, "doorkey", &factory(T), &d, &common::opts(T)).unwrap();
    let (trained, random) = (
        flat_eval(&d),
        common::random_baseline(T, EPISODES).mean_return,
    );
    assert!(
        trained > random + 0.3,
        "ppo {trained:.3} vs random {random:.3}"
    );
}

#[test]
fn a2c_beats_random() {
    let d = common::tmp("learn-a2c");
    let cfg = a2c::A2cConfig {
        total_frames: 400_000,
        lr: 2e-3,
        ..Default::default()
    };
    a2c::train(&cfg, "doorkey", &factory(T), &d, &common::opts(T)).unwrap();
    let (trained, random) = (
        flat_eval(&d),
        common::random_baseline(T, EPISODES).mean_return,
    );
    assert!(
        trained > random + 0.2,
        "a2c {trained:.3} vs random {random:.3}"
    );
}

/// Fraction of episodes (goal = episode % 3) in which the subgoal is achieved before the
/// episode ends, with the low level (sampling) or uniformly random actions.
fn subgoal_rate(policy: Option<&low::GoalPolicy>) -> f64 {
    use gmah_env::{ParallelEnv, StepInfo};
    use rand::Rng;
    let mut env = common::env(T);
    let mut rng = rng_for(5, 5);
    let mut obs = vec![0.0; 148];
    let mut hits = 0;
    let n = 150;
    for k in 0..n {
        env.reset_in_place(gmah_trainer::core::rng::derive(99, &[k]));
        let goal = (k % 3) as usize;
        loop {
            env.write_observation(0, &mut obs);
            let a = match policy {
                Some(p) => {
                    let mut row = vec![0.0; p.net.input_dim()];
                    let mut scratch = vec![0.0; 148];
                    p.write_row(&obs, Some(goal), &mut row, &mut scratch);
                    let (logits, _) = gmah_trainer::rollout::forward_host(&p.net, &row, 1).unwrap();
                    let mut s = vec![0.0; 7];
                    gmah_trainer::core::dist::sample_row(&logits, &mut s, &mut rng).0 as u8
                }
                None => rng.gen_range(0..7),
            };
            let (mut r, mut inf) = ([0.0], [Default::default()]);
            let st = env.step_in_place(&[a], &mut r, &mut inf).unwrap();
            if inf[0].achieved() & (1 << goal) != 0 {
                hits += 1;
                break;
            }
            if st.done() {
                break;
            }
        }
    }
    hits as f64 / n as f64
}

#[test]
fn gmah_low_learns_subgoals_and_high_beats_random() {
    let make = factory(T);
    let low_dir = common::tmp("learn-low");
    // Fewer, larger minibatches than SPEC's defaults (10 epochs x 64) keep the test short.
    let mut lc = low::LowConfig::default();
    lc.ppo.total_frames = 163_840;
    lc.ppo.epochs = 4;
    lc.ppo.n_minibatches = 8;
    let s = low::train(&lc, "doorkey", &make, &low_dir, &common::opts(T)).unwrap();
    assert!(s.finished);
    let (policy, _) = low::load_low(&RunDir::open(&low_dir).unwrap()).unwrap();
    let trained = subgoal_rate(Some(&policy));
    let random = subgoal_rate(None);
    eprintln!("subgoal success: trained {trained:.3} vs random {random:.3}");
    assert!(
        trained > random + 0.3,
        "subgoal success: trained {trained:.3} vs random {random:.3}"
    );

    let high_dir = common::tmp("learn-high");
    let mut hc = high::HighConfig::default();
    hc.ppo.total_frames = 40_960;
    hc.trigger.pretrain_frames = 8_192;
    high::train(&hc, "doorkey", &make, &low_dir, &high_dir, &common::opts(T)).unwrap();
    let mut ctrl = high::GmahController::load(&RunDir::open(&high_dir).unwrap(), 3, false).unwrap();
    let trained = common::eval_with(&mut ctrl, T, EPISODES).mean_return;
    let random = common::random_baseline(T, EPISODES).mean_return;
    assert!(
        trained > random + 0.3,
        "gmah {trained:.3} vs random {random:.3}"
    );
}
