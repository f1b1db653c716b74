//! `gmah-train experiment doorkey`: the paper's single-agent comparison. For every seed it
//! trains the GMAH low level once (shared by GMAH-adapt and GMAH-no, as in the paper), then
//! GMAH-adapt, GMAH-no, PPO and A2C with the same frame budget, and writes:
//!
//! | file | content |
//! |---|---|
//! | `curves.csv` | `method,global_step,mean,ci95_lo,ci95_hi,n_seeds` of the episodic return |
//! | `curves.png` | those curves, mean with a 95% band |
//! | `min_curves.csv` / `min_curves.png` | the same for the window-minimum return, GMAH-adapt vs GMAH-no |
//! | `summary.json` / `summary.md` | per method: `final_return` {mean, ci95}, `frames_to_0.9` (mean over seeds that reached it, and how many did), `wall_time_s`, `frames_per_s`, `eval_return`; and the pre-training frames (low level, trigger) reported separately |
//!
//! `frames_to_0.9` is the first logged update at which the mean return of the last 100
//! training episodes (a full window, see `logger::EpisodeWindow`) is at least 0.9.
//!
//! Runs live in `<out>/seed<k>/<method>/` and are resumed if present, so an interrupted
//! experiment continues where it stopped.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::algos::{a2c, ppo};
use crate::error::Result;
use crate::experiment::band_series;
use crate::gmah::doorkey::{high, low};
use crate::harness::checkpoint::{write_atomic, write_json, RunDir, METRICS_FILE};
use crate::harness::{RunOpts, RunSummary};
use crate::plot::{line_chart, Legend, PALETTE};
use crate::stats::{column, sample_curve};
pub use crate::stats::{mean_ci, MeanCi};

/// The methods compared, in plotting order.
pub const METHODS: [&str; 4] = ["gmah-adapt", "gmah-no", "ppo", "a2c"];

/// Experiment settings (the CLI fills them).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ExperimentConfig {
    /// Frame budget of each compared method (GMAH: high-level frames).
    pub frames: u64,
    /// Frames of low-level pre-training per seed (reported separately).
    pub low_frames: u64,
    pub seeds: u64,
    pub max_steps: u32,
    /// Episodes per final evaluation.
    pub eval_episodes: usize,
}

/// Per-method results.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MethodSummary {
    pub method: String,
    pub final_return: MeanCi,
    /// Mean over the seeds that reached 0.9 (null if none did).
    #[serde(rename = "frames_to_0.9")]
    pub frames_to_0_9: Option<f64>,
    pub seeds_reaching_0_9: usize,
    pub wall_time_s: f64,
    pub frames_per_s: f64,
    /// Mean (over the run) of the window-minimum return curve.
    pub mean_min_return: MeanCi,
    /// Evaluation of the final policies (sampling), mean over seeds.
    pub eval_return: MeanCi,
    pub eval_success_rate: MeanCi,
}

/// The experiment's summary.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Summary {
    pub config: ExperimentConfig,
    pub methods: Vec<MethodSummary>,
    /// Low-level pre-training frames per seed (not included in GMAH's frames above).
    pub low_level_pretrain_frames: u64,
    pub low_level_final_subgoal_success: MeanCi,
    pub low_level_wall_time_s: f64,
    /// Trigger (autoencoder) pre-training frames per seed, GMAH-adapt only.
    pub trigger_pretrain_frames: u64,
}

/// Runs (or resumes) the whole DoorKey experiment into `out`.
pub fn run_doorkey(cfg: &ExperimentConfig, out: &Path, quiet: bool) -> Result<Summary> {
    std::fs::create_dir_all(out).map_err(|e| crate::TrainerError::io(out, e))?;
    write_json(&out.join("experiment.json"), cfg)?;
    let make = crate::envs::doorkey::factory(cfg.max_steps);
    let env_cfg = gmah_env::doorkey::DoorKeyConfig {
        max_steps: cfg.max_steps,
        ..Default::default()
    };
    let opts = |label: String| RunOpts {
        quiet,
        stop_after_updates: None,
        label,
        env_config: serde_json::to_value(env_cfg).unwrap_or_default(),
    };
    let mut runs: Vec<(String, PathBuf, RunSummary)> = Vec::new();
    let mut low_runs = Vec::new();
    for seed in 1..=cfg.seeds {
        let dir = out.join(format!("seed{seed}"));
        let low_dir = dir.join("low");
        let mut lc = low::LowConfig::default();
        lc.ppo.total_frames = cfg.low_frames;
        lc.ppo.seed = seed;
        let ls = low::train(
            &lc,
            "doorkey",
            &make,
            &low_dir,
            &opts(format!("seed {seed} low")),
        )?;
        low_runs.push(ls);
        // Each method's child run `<seed dir>/<name>`, trained by `train` into its folder.
        let mut child =
            |name: &str, train: &dyn Fn(&Path, &RunOpts) -> Result<RunSummary>| -> Result<()> {
                let d = dir.join(name);
                let s = train(&d, &opts(format!("seed {seed} {name}")))?;
                runs.push((name.into(), d, s));
                Ok(())
            };
        for (name, adaptive) in [("gmah-adapt", true), ("gmah-no", false)] {
            let mut hc = high::HighConfig::default();
            hc.ppo.total_frames = cfg.frames;
            hc.ppo.seed = seed;
            hc.scheduler.adaptive = adaptive;
            child(name, &|d, o| {
                high::train(&hc, "doorkey", &make, &low_dir, d, o)
            })?;
        }
        let pc = ppo::PpoConfig {
            total_frames: cfg.frames,
            seed,
            ..Default::default()
        };
        child("ppo", &|d, o| ppo::train(&pc, "doorkey", &make, d, o))?;
        let ac = a2c::A2cConfig {
            total_frames: cfg.frames,
            seed,
            ..Default::default()
        };
        child("a2c", &|d, o| a2c::train(&ac, "doorkey", &make, d, o))?;
    }

    // Curves on a common grid.
    let grid_n = 100usize;
    let xs: Vec<f64> = (1..=grid_n)
        .map(|k| cfg.frames as f64 * k as f64 / grid_n as f64)
        .collect();
    let mut curves_csv = String::from("method,global_step,mean,ci95_lo,ci95_hi,n_seeds\n");
    let mut min_csv = curves_csv.clone();
    let mut series = Vec::new();
    let mut min_series = Vec::new();
    let mut methods = Vec::new();
    for (mi, m) in METHODS.iter().enumerate() {
        let mine: Vec<&(String, PathBuf, RunSummary)> = runs.iter().filter(|r| r.0 == *m).collect();
        let mut per_seed = Vec::new();
        let mut per_seed_min = Vec::new();
        for (_, d, _) in &mine {
            per_seed.push(column(&d.join(METRICS_FILE), "charts/episodic_return")?);
            per_seed_min.push(column(&d.join(METRICS_FILE), "charts/episodic_return_min")?);
        }
        for (data, csv, out_series) in [
            (&per_seed, &mut curves_csv, &mut series),
            (&per_seed_min, &mut min_csv, &mut min_series),
        ] {
            let points: Vec<(MeanCi, usize)> = xs
                .iter()
                .map(|&x| {
                    let vals: Vec<f64> =
                        data.iter().map(|(st, v)| sample_curve(st, v, x)).collect();
                    let n = vals.iter().filter(|v| v.is_finite()).count();
                    (mean_ci(&vals), n)
                })
                .collect();
            let color = PALETTE[mi % PALETTE.len()];
            out_series.push(band_series(m, color, &xs, &points, csv));
        }
        let finals: Vec<f64> = mine.iter().map(|r| r.2.final_return).collect();
        let reach: Vec<f64> = per_seed
            .iter()
            .filter_map(|(st, v)| st.iter().zip(v).find(|(_, y)| **y >= 0.9).map(|(s, _)| *s))
            .collect();
        let mean_min: Vec<f64> = per_seed_min
            .iter()
            .map(|(_, v)| {
                let f: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
                f.iter().sum::<f64>() / f.len().max(1) as f64
            })
            .collect();
        let mut ev_r = Vec::new();
        let mut ev_s = Vec::new();
        for (_, d, _) in &mine {
            let rep =
                crate::registry::eval_doorkey(d, cfg.eval_episodes, false, 12345).map_err(|e| {
                    crate::TrainerError::Config(format!("evaluating {}: {e:#}", d.display()))
                })?;
            ev_r.push(rep.mean_return);
            ev_s.push(rep.success_rate);
        }
        let n = mine.len().max(1) as f64;
        methods.push(MethodSummary {
            method: m.to_string(),
            final_return: mean_ci(&finals),
            frames_to_0_9: (!reach.is_empty())
                .then(|| reach.iter().sum::<f64>() / reach.len() as f64),
            seeds_reaching_0_9: reach.len(),
            wall_time_s: mine.iter().map(|r| r.2.wall_time_s).sum::<f64>() / n,
            frames_per_s: mine.iter().map(|r| r.2.frames_per_s).sum::<f64>() / n,
            mean_min_return: mean_ci(&mean_min),
            eval_return: mean_ci(&ev_r),
            eval_success_rate: mean_ci(&ev_s),
        });
    }
    write_atomic(&out.join("curves.csv"), curves_csv.as_bytes())?;
    write_atomic(&out.join("min_curves.csv"), min_csv.as_bytes())?;
    let title = format!("DOORKEY T={} ({} SEEDS)", cfg.max_steps, cfg.seeds);
    line_chart(
        &out.join("curves.png"),
        &title,
        "FRAMES",
        "EPISODIC RETURN",
        &series,
        (0.0, 1.0),
        Legend::Inside,
    )?;
    line_chart(
        &out.join("min_curves.png"),
        &format!("MIN RETURN, {title}"),
        "FRAMES",
        "WINDOW MINIMUM RETURN",
        &min_series[..2],
        (0.0, 1.0),
        Legend::Inside,
    )?;
    let trigger_frames = runs
        .iter()
        .find(|r| r.0 == "gmah-adapt")
        .and_then(|r| RunDir::open(&r.1).ok()?.meta().ok())
        .and_then(|m| m.extra["trigger_pretrain_frames"].as_u64())
        .unwrap_or(0);
    let summary = Summary {
        config: cfg.clone(),
        methods,
        low_level_pretrain_frames: low_runs.first().map(|s| s.global_step).unwrap_or(0),
        low_level_final_subgoal_success: mean_ci(
            &low_runs
                .iter()
                .map(|s| s.final_success_rate)
                .collect::<Vec<_>>(),
        ),
        low_level_wall_time_s: low_runs.iter().map(|s| s.wall_time_s).sum::<f64>()
            / low_runs.len().max(1) as f64,
        trigger_pretrain_frames: trigger_frames,
    };
    write_json(&out.join("summary.json"), &summary)?;
    write_atomic(&out.join("summary.md"), summary_md(&summary).as_bytes())?;
    Ok(summary)
}

fn summary_md(s: &Summary) -> String {
    let c = &s.config;
    let mut md = format!(
        "# DoorKey experiment (T = {}, {} frames per method, {} seeds)\n\n\
         | method | final return (mean ± 95% CI) | frames to 0.9 (seeds reaching) | mean min return | eval return | eval success | wall time per seed (s) | frames/s |\n\
         |---|---|---|---|---|---|---|---|\n",
        c.max_steps, c.frames, c.seeds
    );
    for m in &s.methods {
        md.push_str(&format!(
            "| {} | {:.3} ± {:.3} | {} ({}/{}) | {:.3} ± {:.3} | {:.3} | {:.3} | {:.1} | {:.0} |\n",
            m.method,
            m.final_return.mean,
            m.final_return.ci95,
            m.frames_to_0_9
                .map(|f| format!("{f:.0}"))
                .unwrap_or_else(|| "never".into()),
            m.seeds_reaching_0_9,
            c.seeds,
            m.mean_min_return.mean,
            m.mean_min_return.ci95,
            m.eval_return.mean,
            m.eval_success_rate.mean,
            m.wall_time_s,
            m.frames_per_s
        ));
    }
    md.push_str(&format!(
        "\nGMAH's frames are high-level frames. Not included in them, per seed: low-level \
         pre-training {} frames (final subgoal success {:.3}, {:.1} s), trigger pre-training {} \
         frames (GMAH-adapt only).\n\nFinal return = mean return of the last 100 training \
         episodes; eval = {} fresh episodes with the final policy (sampling).\n",
        s.low_level_pretrain_frames,
        s.low_level_final_subgoal_success.mean,
        s.low_level_wall_time_s,
        s.trigger_pretrain_frames,
        c.eval_episodes
    ));
    md
}
