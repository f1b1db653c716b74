//! Exact resume for every trainer, table-driven: a run stopped after k updates and resumed
//! ends bit-identical to an uninterrupted one (every tensor of the model and optimiser files,
//! the `metrics.csv` learning columns, `team.csv`, RNG, env positions, normaliser, counters and
//! the algorithm's own state). Each row also resumes a folder written by the code before the
//! shared harness (`tests/fixtures/v1/`, format 0) and must reach the same end state, so old
//! run folders keep working. Corrupt and wrong-shape checkpoints give clear errors.

mod common;

use std::path::{Path, PathBuf};

use common::{copy_dir, small_mappo, small_qmix, tenv};
use gmah_trainer::algos::coma::ComaConfig;
use gmah_trainer::algos::mappo::{CriticInput, MappoConfig, RewardMode};
use gmah_trainer::algos::marl::{REPLAY_FILE, TEAM_FILE};
use gmah_trainer::algos::{a2c, ppo};
use gmah_trainer::algos::{coma, ippo, mappo, qmix};
use gmah_trainer::envs::doorkey::factory;
use gmah_trainer::gmah::doorkey::{high, low};
use gmah_trainer::gmah::trash::pipeline::TrashConfig;
use gmah_trainer::harness::checkpoint::{
    load_tensors, save_tensors, RunDir, MODEL_FILE, OPTIM_FILE,
};
use gmah_trainer::harness::RunOpts;

const T: u32 = 64;

/// The committed format-0 folders (written by commit d6d8eed with the configs below).
fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/v1")
        .join(name)
}

fn small_ppo() -> ppo::PpoConfig {
    ppo::PpoConfig {
        total_frames: 6 * 4 * 32,
        n_envs: 4,
        n_steps: 32,
        checkpoint_every: 1000,
        hidden: vec![8],
        ..Default::default()
    }
}

fn small_low() -> low::LowConfig {
    low::LowConfig {
        ppo: ppo::PpoConfig {
            n_minibatches: 4,
            epochs: 2,
            ..small_ppo()
        },
        ..Default::default()
    }
}

fn small_high() -> high::HighConfig {
    let mut hc = high::HighConfig {
        ppo: small_ppo(),
        ..Default::default()
    };
    hc.trigger.pretrain_frames = 512;
    hc.trigger.epochs = 2;
    hc
}

/// The Trash-Grid GMAH configs of the fixtures (`tests/fixtures/v1/trash-config.json`).
fn small_trash() -> TrashConfig {
    let text = std::fs::read_to_string(fixture("../v1/trash-config.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn small_coma() -> ComaConfig {
    ComaConfig {
        env: tenv(),
        total_steps: 6 * 2 * 16,
        n_envs: 2,
        actor_hidden: vec![16],
        critic_hidden: vec![16],
        critic_steps: 4,
        // Every 2 updates: target updates before and after the resume point.
        target_update_episodes: 4,
        save_every: 1000,
        ..ComaConfig::default()
    }
}

fn opts(stop: Option<u64>) -> RunOpts {
    RunOpts {
        stop_after_updates: stop,
        ..common::opts(T)
    }
}

/// One trainer: how to train into a folder (optionally stopping after k updates), where it
/// stops, when it is "uninterrupted" (`full`: `None`, or a stop for trainers whose budget is
/// larger than a test can afford), and its format-0 fixture.
/// Trains into a folder, stopping after the given number of updates if any.
type TrainFn = Box<dyn Fn(&Path, Option<u64>)>;

struct Case {
    name: &'static str,
    train: TrainFn,
    stop: u64,
    full: Option<u64>,
    fixture: &'static str,
    /// How closely the format-0 fixture continues to the fresh run (see [`FIXTURE_ROUNDING`]).
    fixture_tol: f32,
}

/// The fixtures' first updates of the PPO-trained policies (PPO, A2C's rollouts, both levels of
/// both GMAHs) ran on candle's autograd and candle forwards; since issue 18 the same arithmetic
/// runs on the host (`algos::ppo::host`, `core::dense`) and rounds differently in the last bits,
/// so those folders continue to the fresh run's end to float rounding, not bit for bit. The
/// others still match exactly.
const FIXTURE_ROUNDING: f32 = 1e-4;

/// Every file of two finished folders holds the same state: bit for bit with `tol` 0, else
/// the tensors and the logged figures within `tol` (relative to 1 + |value|) and the rest (the
/// episodes, counters, RNG, normaliser) still exactly.
fn assert_same_run(name: &str, a: &Path, b: &Path, tol: f32) {
    let close = |x: f64, y: f64| {
        (x - y).abs() <= tol as f64 * (1.0 + y.abs()) || (x.is_nan() && y.is_nan())
    };
    for f in [MODEL_FILE, OPTIM_FILE] {
        let (ta, _) = load_tensors(&a.join(f)).unwrap();
        let (tb, _) = load_tensors(&b.join(f)).unwrap();
        let mut names: Vec<&String> = ta.keys().collect();
        names.sort();
        assert_eq!(names.len(), tb.len(), "{name}: {f}: tensor count");
        for k in names {
            let x = ta[k].flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let y = tb[k].flatten_all().unwrap().to_vec1::<f32>().unwrap();
            if tol == 0.0 {
                assert_eq!(x, y, "{name}: {f}: tensor {k} differs after resume");
            } else {
                assert_eq!(x.len(), y.len(), "{name}: {f}: tensor {k}");
                for (u, v) in x.iter().zip(&y) {
                    assert!(
                        close(*u as f64, *v as f64),
                        "{name}: {f}: tensor {k}: {u} vs {v}"
                    );
                }
            }
        }
    }
    let (ca, cb) = (common::learning_columns(a), common::learning_columns(b));
    if tol == 0.0 {
        assert_eq!(ca, cb, "{name}: metrics.csv");
    } else {
        assert_eq!(ca.len(), cb.len(), "{name}: metrics.csv rows");
        for (ra, rb) in ca.iter().zip(&cb).skip(1) {
            for (u, v) in ra.split(',').zip(rb.split(',')) {
                let (u, v) = (u.parse::<f64>().unwrap(), v.parse::<f64>().unwrap());
                assert!(close(u, v), "{name}: metrics.csv: {ra} vs {rb}");
            }
        }
    }
    if a.join(TEAM_FILE).is_file() {
        let team = |d: &Path| std::fs::read_to_string(d.join(TEAM_FILE)).unwrap();
        assert_eq!(team(a), team(b), "{name}: team.csv");
    }
    if a.join(REPLAY_FILE).is_file() {
        let r = |d: &Path| std::fs::read(d.join(REPLAY_FILE)).unwrap();
        assert!(r(a) == r(b), "{name}: replay buffers differ after resume");
    }
    let (ma, mb) = (
        RunDir::open(a).unwrap().meta().unwrap(),
        RunDir::open(b).unwrap().meta().unwrap(),
    );
    assert_eq!(
        (ma.global_step, ma.update, ma.finished),
        (mb.global_step, mb.update, mb.finished),
        "{name}: counters"
    );
    assert_eq!(ma.rng, mb.rng, "{name}: rng");
    assert_eq!(ma.obs_norm, mb.obs_norm, "{name}: obs_norm");
    assert_eq!(ma.pool, mb.pool, "{name}: env positions");
    assert_eq!(ma.recent, mb.recent, "{name}: episode window");
    // Everything in `extra` but wall-clock figures and per-session diagnostics.
    let strip = |mut x: serde_json::Value| {
        let o = x.as_object_mut().unwrap();
        for k in [
            "timing",
            "her_segments_last_session",
            "her_rows_last_session",
            "trigger_pretrain",
            "trigger_pretrain_losses",
            "low_run",
        ] {
            o.remove(k);
        }
        x
    };
    assert_eq!(strip(ma.extra), strip(mb.extra), "{name}: meta.json extra");
}

fn cases(trash_low: PathBuf) -> Vec<Case> {
    let make = || factory(T);
    let low_full = common::tmp("resume-low-full");
    low::train(&small_low(), "doorkey", &make(), &low_full, &opts(None)).unwrap();
    let tc = small_trash();
    let te = serde_json::to_value(&tc.env).unwrap();
    let trash_opts = move |stop| RunOpts {
        quiet: true,
        stop_after_updates: stop,
        label: String::new(),
        env_config: te.clone(),
    };
    let (tc1, tc2, to1, to2) = (tc.clone(), tc, trash_opts.clone(), trash_opts);
    vec![
        Case {
            name: "ppo",
            train: Box::new(move |d, s| {
                ppo::train(&small_ppo(), "doorkey", &make(), d, &opts(s)).unwrap();
            }),
            stop: 3,
            full: None,
            fixture: "ppo",
            fixture_tol: FIXTURE_ROUNDING,
        },
        Case {
            name: "a2c",
            train: Box::new(move |d, s| {
                let cfg = a2c::A2cConfig {
                    total_frames: 20 * 4 * 8,
                    n_envs: 4,
                    n_steps: 8,
                    checkpoint_every: 1000,
                    hidden: vec![8],
                    ..Default::default()
                };
                a2c::train(&cfg, "doorkey", &make(), d, &opts(s)).unwrap();
            }),
            stop: 7,
            full: None,
            fixture: "a2c",
            fixture_tol: FIXTURE_ROUNDING,
        },
        Case {
            name: "gmah-low (DoorKey)",
            train: Box::new(move |d, s| {
                low::train(&small_low(), "doorkey", &make(), d, &opts(s)).unwrap();
            }),
            stop: 2,
            full: None,
            fixture: "gmah-low",
            fixture_tol: FIXTURE_ROUNDING,
        },
        Case {
            name: "gmah-high (DoorKey)",
            train: Box::new(move |d, s| {
                high::train(&small_high(), "doorkey", &make(), &low_full, d, &opts(s)).unwrap();
            }),
            stop: 4,
            full: None,
            fixture: "gmah-high",
            fixture_tol: FIXTURE_ROUNDING,
        },
        Case {
            name: "gmah-trash-low",
            train: Box::new(move |d, s| {
                gmah_trainer::gmah::trash::low::train(&tc1.low, &tc1.env, d, &to1(s)).unwrap();
            }),
            stop: 1,
            full: None,
            fixture: "trash-low",
            fixture_tol: FIXTURE_ROUNDING,
        },
        Case {
            name: "gmah-trash-high",
            train: Box::new(move |d, s| {
                gmah_trainer::gmah::trash::high::train(&tc2.high, &tc2.env, &trash_low, d, &to2(s))
                    .unwrap();
            }),
            stop: 1,
            full: None,
            fixture: "trash-high",
            fixture_tol: FIXTURE_ROUNDING,
        },
        Case {
            name: "mappo",
            train: Box::new(|d, s| {
                mappo::train(&small_mappo(), d, &opts(s)).unwrap();
            }),
            stop: 3,
            full: None,
            fixture: "mappo",
            fixture_tol: 0.0,
        },
        Case {
            name: "ippo",
            train: Box::new(|d, s| {
                let cfg = MappoConfig {
                    critic: CriticInput::Local,
                    reward: RewardMode::Individual,
                    ..small_mappo()
                };
                ippo::train(&cfg, d, &opts(s)).unwrap();
            }),
            stop: 2,
            full: None,
            fixture: "ippo",
            fixture_tol: 0.0,
        },
        Case {
            name: "coma",
            train: Box::new(|d, s| {
                coma::train(&small_coma(), d, &opts(s)).unwrap();
            }),
            stop: 3,
            full: None,
            fixture: "coma",
            fixture_tol: 0.0,
        },
        Case {
            name: "qmix",
            train: Box::new(|d, s| {
                qmix::train(&small_qmix(), d, &opts(s)).unwrap();
            }),
            stop: 3,
            full: None,
            fixture: "qmix",
            // Since issue 14 QMIX's gradient steps run on the host (`algos::qmix::host`), which
            // rounds differently from candle's autograd in the last bits (with 0 the fixture's
            // parameters differ in the 7th digit).
            fixture_tol: FIXTURE_ROUNDING,
        },
    ]
}

#[test]
fn every_trainer_resumes_exactly_also_from_old_folders() {
    // The Trash-Grid high level trains on the fixture's finished low level (read-only).
    let trash = common::tmp("resume-trash-pipeline");
    copy_dir(&fixture("trash"), &trash);
    for case in cases(trash.join("low")) {
        let slug = case.name.replace([' ', '(', ')'], "");
        let (a, b, c) = (
            common::tmp(&format!("resume-{slug}-a")),
            common::tmp(&format!("resume-{slug}-b")),
            common::tmp(&format!("resume-{slug}-c")),
        );
        (case.train)(&a, case.full);
        (case.train)(&b, Some(case.stop));
        let mb = RunDir::open(&b).unwrap().meta().unwrap();
        assert_eq!(mb.update, case.stop, "{}: stopped", case.name);
        assert!(!mb.finished, "{}", case.name);
        (case.train)(&b, case.full);
        assert_same_run(case.name, &a, &b, 0.0);
        // The format-0 folder, stopped at the same update, continues to the same end.
        copy_dir(&fixture(case.fixture), &c);
        let old = RunDir::open(&c).unwrap().meta().unwrap();
        assert_eq!(old.update, case.stop, "{}: fixture", case.name);
        (case.train)(&c, case.full);
        assert_same_run(
            &format!("{} (format-0 folder)", case.name),
            &a,
            &c,
            case.fixture_tol,
        );
        for d in [a, b, c] {
            let _ = std::fs::remove_dir_all(d);
        }
    }
    let _ = std::fs::remove_dir_all(trash);
}

#[test]
fn corrupt_and_wrong_shape_checkpoints_are_refused_with_names() {
    let make = factory(T);
    let cfg = small_ppo();
    let d = common::tmp("corrupt");
    ppo::train(&cfg, "doorkey", &make, &d, &opts(Some(1))).unwrap();
    let model = d.join(MODEL_FILE);
    let good = std::fs::read(&model).unwrap();

    // Truncated file: the error names the file.
    std::fs::write(&model, &good[..good.len() / 2]).unwrap();
    let e = format!(
        "{:#}",
        ppo::train(&cfg, "doorkey", &make, &d, &opts(None)).unwrap_err()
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
        ppo::train(&cfg, "doorkey", &make, &d, &opts(None)).unwrap_err()
    );
    assert!(
        e.contains("model.safetensors") && e.contains("actor.0.weight"),
        "{e}"
    );
    assert!(e.contains("[32, 148]") && e.contains("[8, 148]"), "{e}");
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
        ppo::train(&other, "doorkey", &make, &d, &opts(None)).unwrap_err()
    );
    assert!(e.contains("different configuration"), "{e}");
}
