//! Checkpoints: a run stopped after k updates and resumed ends bit-identical to an uninterrupted
//! run (weights, optimiser, metrics); corrupt and wrong-shape checkpoints give clear errors.

mod common;

use std::path::Path;

use gmah_trainer::algos::{a2c, ppo};
use gmah_trainer::checkpoint::{load_tensors, save_tensors, RunDir, MODEL_FILE, OPTIM_FILE};
use gmah_trainer::cli::doorkey_factory;
use gmah_trainer::gmah::{high, low};
use gmah_trainer::harness::RunOpts;

const T: u32 = 64;

fn small_ppo() -> ppo::PpoConfig {
    ppo::PpoConfig {
        total_frames: 6 * 4 * 32,
        n_envs: 4,
        n_steps: 32,
        checkpoint_every: 1000,
        ..Default::default()
    }
}

fn assert_same_run(a: &Path, b: &Path) {
    for f in [MODEL_FILE, OPTIM_FILE] {
        let (ta, _) = load_tensors(&a.join(f)).unwrap();
        let (tb, _) = load_tensors(&b.join(f)).unwrap();
        assert_eq!(ta.len(), tb.len());
        for (k, v) in &ta {
            let x = v.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let y = tb[k].flatten_all().unwrap().to_vec1::<f32>().unwrap();
            assert_eq!(x, y, "{f}: tensor {k} differs after resume");
        }
    }
    assert_eq!(common::learning_columns(a), common::learning_columns(b));
    let (ma, mb) = (
        RunDir::open(a).unwrap().meta().unwrap(),
        RunDir::open(b).unwrap().meta().unwrap(),
    );
    assert_eq!(ma.global_step, mb.global_step);
    assert_eq!(ma.rng, mb.rng);
    assert_eq!(ma.obs_norm, mb.obs_norm);
    assert_eq!(ma.pool, mb.pool);
    assert!(ma.finished && mb.finished);
}

fn stopped(k: u64) -> RunOpts {
    RunOpts {
        stop_after_updates: Some(k),
        ..common::opts(T)
    }
}

#[test]
fn ppo_resume_after_kill_is_identical() {
    let (a, b) = (common::tmp("ppo-a"), common::tmp("ppo-b"));
    let make = doorkey_factory(T);
    let cfg = small_ppo();
    ppo::train(&cfg, "doorkey", &make, &a, &common::opts(T)).unwrap();
    let s = ppo::train(&cfg, "doorkey", &make, &b, &stopped(3)).unwrap();
    assert_eq!(s.updates, 3);
    assert!(!s.finished);
    let s = ppo::train(&cfg, "doorkey", &make, &b, &common::opts(T)).unwrap();
    assert!(s.finished && s.updates == 6);
    assert_same_run(&a, &b);
    // The finished folder evaluates through the CLI's entry point.
    assert!(gmah_trainer::cli::is_doorkey_run(&b));
    let rep = gmah_trainer::cli::eval_run(&b, 3, false, 1).unwrap();
    assert_eq!((rep.algorithm.as_str(), rep.episodes), ("ppo", 3));
}

#[test]
fn a2c_resume_after_kill_is_identical() {
    let (a, b) = (common::tmp("a2c-a"), common::tmp("a2c-b"));
    let make = doorkey_factory(T);
    let cfg = a2c::A2cConfig {
        total_frames: 20 * 4 * 8,
        n_envs: 4,
        n_steps: 8,
        checkpoint_every: 1000,
        ..Default::default()
    };
    a2c::train(&cfg, "doorkey", &make, &a, &common::opts(T)).unwrap();
    a2c::train(&cfg, "doorkey", &make, &b, &stopped(7)).unwrap();
    a2c::train(&cfg, "doorkey", &make, &b, &common::opts(T)).unwrap();
    assert_same_run(&a, &b);
}

#[test]
fn gmah_low_and_high_resume_after_kill_are_identical() {
    let make = doorkey_factory(T);
    let lc = low::LowConfig {
        ppo: ppo::PpoConfig {
            n_minibatches: 4,
            epochs: 2,
            ..small_ppo()
        },
        ..Default::default()
    };
    let (a, b) = (common::tmp("low-a"), common::tmp("low-b"));
    low::train(&lc, "doorkey", &make, &a, &common::opts(T)).unwrap();
    low::train(&lc, "doorkey", &make, &b, &stopped(2)).unwrap();
    low::train(&lc, "doorkey", &make, &b, &common::opts(T)).unwrap();
    assert_same_run(&a, &b);

    let mut hc = high::HighConfig {
        ppo: small_ppo(),
        ..Default::default()
    };
    hc.trigger.pretrain_frames = 512;
    hc.trigger.epochs = 2;
    let (ha, hb) = (common::tmp("high-a"), common::tmp("high-b"));
    high::train(&hc, "doorkey", &make, &a, &ha, &common::opts(T)).unwrap();
    high::train(&hc, "doorkey", &make, &a, &hb, &stopped(4)).unwrap();
    high::train(&hc, "doorkey", &make, &a, &hb, &common::opts(T)).unwrap();
    assert_same_run(&ha, &hb);
}

#[test]
fn corrupt_and_wrong_shape_checkpoints_are_refused_with_names() {
    let make = doorkey_factory(T);
    let cfg = small_ppo();
    let d = common::tmp("corrupt");
    ppo::train(&cfg, "doorkey", &make, &d, &stopped(1)).unwrap();
    let model = d.join(MODEL_FILE);
    let good = std::fs::read(&model).unwrap();

    // Truncated file: the error names the file.
    std::fs::write(&model, &good[..good.len() / 2]).unwrap();
    let e = format!(
        "{:#}",
        ppo::train(&cfg, "doorkey", &make, &d, &common::opts(T)).unwrap_err()
    );
    assert!(
        e.contains("model.safetensors") && e.contains("corrupt"),
        "{e}"
    );

    // A tensor of the wrong shape (same step metadata): the error names file and tensor.
    std::fs::write(&model, &good).unwrap();
    let (mut t, md) = load_tensors(&model).unwrap();
    let w = candle_core::Tensor::zeros(
        (32, 148),
        candle_core::DType::F32,
        &candle_core::Device::Cpu,
    )
    .unwrap();
    t.insert("actor.0.weight".into(), w);
    save_tensors(&model, &t, md).unwrap();
    let e = format!(
        "{:#}",
        ppo::train(&cfg, "doorkey", &make, &d, &common::opts(T)).unwrap_err()
    );
    assert!(
        e.contains("model.safetensors") && e.contains("actor.0.weight"),
        "{e}"
    );
    assert!(e.contains("[32, 148]") && e.contains("[64, 148]"), "{e}");
    let e = format!(
        "{:#}",
        ppo::load_flat_policy(&RunDir::open(&d).unwrap())
            .err()
            .unwrap()
    );
    assert!(e.contains("actor.0.weight"), "{e}");

    // A different config in the same folder is refused, not silently mixed.
    std::fs::write(&model, &good).unwrap();
    let other = ppo::PpoConfig {
        lr: 1e-3,
        ..small_ppo()
    };
    let e = format!(
        "{:#}",
        ppo::train(&other, "doorkey", &make, &d, &common::opts(T)).unwrap_err()
    );
    assert!(e.contains("different configuration"), "{e}");
}
