//! The adaptive trigger on synthetic features: the two-stage test of Algorithm 1 through the
//! deployable [`Trigger`], and an autoencoder trained on two synthetic "situations" that fires
//! across them but not within one, driving the shared scheduler's `adaptive` switch.

use gmah_trainer::core::rng::rng_for;
use gmah_trainer::gmah::scheduler::{
    cosine, AdaptiveThresholds, SchedulerConfig, SubgoalScheduler, SwitchReason,
};
use gmah_trainer::gmah::trash::deploy::Trigger;
use gmah_trainer::gmah::trigger::{Autoencoder, TriggerConfig};

fn logp(p: [f32; 4]) -> [f32; 4] {
    p.map(f32::ln)
}

#[test]
fn two_stage_test_on_hand_features() {
    let cfg = TriggerConfig::default();
    let ae = Autoencoder::new(4, &cfg, &mut rng_for(0, 0)).unwrap();
    let tr = Trigger {
        ae,
        thresholds: AdaptiveThresholds {
            eps1: 0.9,
            eps2: 0.05,
        },
    };
    let a = logp([0.7, 0.1, 0.1, 0.1]);
    let b = logp([0.1, 0.7, 0.1, 0.1]);
    // Orthogonal features and a changed goal distribution: fires.
    assert!(tr.fires(&[1.0, 0.0], &[0.0, 1.0], &a, &b));
    // Same direction: stage 1 does not fire.
    assert!(!tr.fires(&[1.0, 0.0], &[3.0, 0.0], &a, &b));
    // Stage 1 fires but the goal distribution did not move: stage 2 does not.
    assert!(!tr.fires(&[1.0, 0.0], &[0.0, 1.0], &a, &a));
}

#[test]
fn trained_autoencoder_separates_situations_and_switches_the_subgoal() {
    // Situation A: agent far from trash (reward -0.01); situation B: next to it (reward 1).
    let cfg = TriggerConfig {
        hidden: 16,
        features: 4,
        epochs: 80,
        batch_size: 32,
        ..Default::default()
    };
    let mut rng = rng_for(3, 1);
    let ae = Autoencoder::new(8, &cfg, &mut rng).unwrap();
    let (mut obs, mut r) = (Vec::new(), Vec::new());
    for i in 0..256 {
        let b = (i % 2) as f32;
        let jitter = (i % 7) as f32 * 0.01;
        obs.extend([
            1.0 - b,
            b,
            0.5 + jitter,
            -b,
            b * 2.0 - 1.0,
            0.2,
            1.0 - jitter,
            b,
        ]);
        r.push(if b > 0.5 { 1.0 } else { -0.01 });
    }
    ae.train(&obs, &r, &cfg, &mut rng).unwrap();
    let phi = ae.encode_host(&obs[..4 * 8], 4).unwrap(); // A, B, A, B
    let f = |k: usize| &phi[k * 4..(k + 1) * 4];
    let within = cosine(f(0), f(2)).min(cosine(f(1), f(3)));
    let across = cosine(f(0), f(1));
    assert!(within > across + 0.2, "within {within}, across {across}");
    let th = AdaptiveThresholds {
        eps1: (within + across) / 2.0,
        eps2: 0.05,
    };
    let tr = Trigger { ae, thresholds: th };
    let (pa, pb) = (logp([0.1, 0.7, 0.1, 0.1]), logp([0.1, 0.1, 0.1, 0.7]));
    let sched = SchedulerConfig {
        max_interval: 16,
        adaptive: true,
    };
    let mut s = SubgoalScheduler::new();
    s.assign(1);
    // Within a situation: no switch.
    let fired = tr.fires(f(0), f(2), &pa, &pa);
    assert_eq!(s.after_step(&sched, 0, fired), None);
    // Across: the trigger fires and the scheduler switches for the adaptive reason.
    let fired = tr.fires(f(0), f(1), &pa, &pb);
    assert_eq!(s.after_step(&sched, 0, fired), Some(SwitchReason::Adaptive));
}
