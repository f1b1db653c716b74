//! Checkpoints of the multi-agent baselines (MAPPO, IPPO, COMA, QMIX; their exact resume is in
//! the table of `resume.rs`): a finished folder returns its summary without retraining, a
//! changed config is refused naming the field, QMIX's target networks and replay buffer are
//! stored, and corrupt or wrong-shape files are refused naming the file and the tensor, on
//! resume and in `gmah-train eval --run`.

mod common;

use common::{small_mappo, small_qmix};

use std::path::{Path, PathBuf};

use gmah_trainer::algos::marl::policy::eval_run;
use gmah_trainer::algos::marl::REPLAY_FILE;
use gmah_trainer::algos::qmix::QmixConfig;
use gmah_trainer::algos::{mappo, qmix};
use gmah_trainer::harness::checkpoint::{
    load_tensors, save_tensors, METRICS_FILE, MODEL_FILE, OPTIM_FILE,
};
use gmah_trainer::harness::RunOpts;

fn tmp(name: &str) -> PathBuf {
    common::tmp(&format!("marl-resume-{name}"))
}

fn opts(stop: Option<u64>) -> RunOpts {
    RunOpts {
        quiet: true,
        stop_after_updates: stop,
        ..RunOpts::default()
    }
}

#[test]
fn finished_folders_return_their_summary_and_changed_configs_name_the_field() {
    let d = tmp("finished");
    let cfg = small_qmix();
    let first = qmix::train(&cfg, &d, &RunOpts::quiet(true)).unwrap();
    assert!(first.finished);
    let before = std::fs::read(d.join(MODEL_FILE)).unwrap();
    let metrics = std::fs::read_to_string(d.join(METRICS_FILE)).unwrap();
    let again = qmix::train(&cfg, &d, &RunOpts::quiet(true)).unwrap();
    assert!(again.finished);
    assert_eq!(
        (again.env_steps, again.updates),
        (first.env_steps, first.updates)
    );
    assert_eq!(
        serde_json::to_value(&again.final_window).unwrap(),
        serde_json::to_value(&first.final_window).unwrap()
    );
    assert_eq!(
        std::fs::read(d.join(MODEL_FILE)).unwrap(),
        before,
        "retrained"
    );
    assert_eq!(
        std::fs::read_to_string(d.join(METRICS_FILE)).unwrap(),
        metrics
    );

    let e = qmix::train(
        &QmixConfig {
            lr: 1e-3,
            ..small_qmix()
        },
        &d,
        &RunOpts::quiet(true),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("config.json") && e.contains("`lr`"), "{e}");
    let mut other = small_qmix();
    other.env.max_steps = 20;
    let e = qmix::train(&other, &d, &RunOpts::quiet(true))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("`env.max_steps`") && e.contains("16") && e.contains("20"),
        "{e}"
    );
    // Another algorithm in the same folder is refused too.
    let e = mappo::train(&small_mappo(), &d, &RunOpts::quiet(true))
        .unwrap_err()
        .to_string();
    assert!(e.contains("qmix") && e.contains("mappo"), "{e}");
    // A larger budget continues the finished run.
    let more = qmix::train(
        &QmixConfig {
            total_steps: 8 * 2 * 16,
            ..small_qmix()
        },
        &d,
        &RunOpts::quiet(true),
    )
    .unwrap();
    assert!(more.finished && more.updates > first.updates, "{more:?}");
    let _ = std::fs::remove_dir_all(&d);
}

/// Rewrites tensor `name` of `file` with a `[3, 5]` zero tensor (same step metadata).
fn wrong_shape(file: &Path, name: &str) {
    let (mut t, md) = load_tensors(file).unwrap();
    assert!(t.contains_key(name), "{name} not in {}", file.display());
    let z = candle_core::Tensor::zeros((3, 5), candle_core::DType::F32, &candle_core::Device::Cpu)
        .unwrap();
    t.insert(name.into(), z);
    save_tensors(file, &t, md).unwrap();
}

#[test]
fn corrupt_and_wrong_shape_checkpoints_are_refused_with_names() {
    let cfg = small_qmix();
    let d = tmp("corrupt");
    qmix::train(&cfg, &d, &opts(Some(2))).unwrap();
    let model = d.join(MODEL_FILE);
    let good = std::fs::read(&model).unwrap();
    let resume = || {
        format!(
            "{:#}",
            qmix::train(&cfg, &d, &RunOpts::quiet(true)).unwrap_err()
        )
    };
    let eval = || format!("{:#}", eval_run(&d, 1, false, 1).unwrap_err());

    // Truncated model file: resume and eval name the file.
    std::fs::write(&model, &good[..good.len() / 2]).unwrap();
    for e in [resume(), eval()] {
        assert!(
            e.contains("model.safetensors") && e.contains("corrupt"),
            "{e}"
        );
    }
    // Wrong shape of an online tensor: both name file, tensor and shapes.
    std::fs::write(&model, &good).unwrap();
    wrong_shape(&model, "agent.fc1.0.weight");
    for e in [resume(), eval()] {
        assert!(
            e.contains("model.safetensors") && e.contains("agent.fc1.0.weight"),
            "{e}"
        );
        assert!(e.contains("[3, 5]"), "{e}");
    }
    // Wrong shape of a target-network tensor (not read by eval): resume names it.
    std::fs::write(&model, &good).unwrap();
    wrong_shape(&model, "target.mixer.hyper_b1.0.weight");
    let e = resume();
    assert!(
        e.contains("model.safetensors") && e.contains("target.mixer.hyper_b1.0.weight"),
        "{e}"
    );
    // Optimiser state and replay buffer.
    std::fs::write(&model, &good).unwrap();
    let optim = d.join(OPTIM_FILE);
    let good_optim = std::fs::read(&optim).unwrap();
    wrong_shape(&optim, "agent.gru.weight_ih_l0.m");
    let e = resume();
    assert!(
        e.contains("optimizer.safetensors") && e.contains("agent.gru.weight_ih_l0.m"),
        "{e}"
    );
    std::fs::write(&optim, &good_optim).unwrap();
    let replay = d.join(REPLAY_FILE);
    let good_replay = std::fs::read(&replay).unwrap();
    std::fs::write(&replay, &good_replay[..good_replay.len() - 3]).unwrap();
    let e = resume();
    assert!(e.contains("replay.bin") && e.contains("truncated"), "{e}");
    // Restored, the folder resumes and finishes.
    std::fs::write(&replay, &good_replay).unwrap();
    assert!(
        qmix::train(&cfg, &d, &RunOpts::quiet(true))
            .unwrap()
            .finished
    );

    // The shared actor of MAPPO (and IPPO, COMA) too.
    let m = tmp("corrupt-mappo");
    mappo::train(&small_mappo(), &m, &opts(Some(1))).unwrap();
    wrong_shape(&m.join(MODEL_FILE), "actor.0.weight");
    let e = format!(
        "{:#}",
        mappo::train(&small_mappo(), &m, &RunOpts::quiet(true)).unwrap_err()
    );
    assert!(
        e.contains("model.safetensors") && e.contains("actor.0.weight"),
        "{e}"
    );
    let e = format!("{:#}", eval_run(&m, 1, false, 1).unwrap_err());
    assert!(
        e.contains("model.safetensors") && e.contains("actor.0.weight"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&d);
    let _ = std::fs::remove_dir_all(&m);
}
