//! `gmah-train experiment trash`: the training runs, one child process per run, up to `--jobs` at
//! a time, longest first; runs that finished their budget are skipped.

#[allow(unused_imports)]
use super::*;

// ---------------------------------------------------------------------------------------------
// Training: one child process per run, up to `jobs` at a time.

/// One training run to do.
#[derive(Debug, Clone)]
pub(super) struct Job {
    pub(super) label: String,
    dir: PathBuf,
    args: Vec<OsString>,
    /// Estimated seconds ([`SPEED`]).
    pub(super) estimate_s: f64,
}

/// The wall time `jobs` (longest first) take when [`run_jobs`] runs up to `parallel` of them at
/// a time on `cores` cores, from their estimates (seconds on a core of their own, [`SPEED`]).
///
/// Each job starts when a worker frees, in order. While `k` jobs run, each progresses at
/// `min(1, cores / k)` of its own speed: more jobs than cores share them (`--jobs 3` on 2 cores
/// gives each run two thirds of a core), which is what the kernel's fair scheduler does with
/// CPU-bound processes of the same nice level.
pub(super) fn estimated_wall_s(jobs: &[Job], parallel: usize, cores: usize) -> f64 {
    let (parallel, cores) = (parallel.max(1), cores.max(1) as f64);
    let mut pending = jobs.iter().map(|j| j.estimate_s);
    // Seconds of own-speed work left in each running job.
    let mut running: Vec<f64> = Vec::new();
    let mut now = 0.0;
    loop {
        while running.len() < parallel {
            match pending.next() {
                Some(s) => running.push(s),
                None => break,
            }
        }
        if running.is_empty() {
            return now;
        }
        let rate = (cores / running.len() as f64).min(1.0);
        let first = running.iter().copied().fold(f64::INFINITY, f64::min);
        now += first / rate;
        for left in &mut running {
            *left -= first;
        }
        // `first` itself is exactly 0.0 now; ties end together.
        running.retain(|&left| left > 0.0);
    }
}

/// "~N min on J job(s) and C core(s)": [`estimated_wall_s`] on this machine's cores (1 if it
/// cannot tell), for the plan that `run` and `--dry-run` print.
pub(super) fn wall_estimate_text(jobs: &[Job], parallel: usize) -> String {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let minutes = estimated_wall_s(jobs, parallel, cores) / 60.0;
    format!("~{minutes:.0} min on {parallel} job(s) and {cores} core(s)")
}

/// Whether the run folder `dir` finished a budget of at least `budget` steps.
pub fn finished_at(dir: &Path, budget: u64) -> bool {
    RunDir::open(dir)
        .and_then(|d| d.meta())
        .is_ok_and(|m| m.finished && m.global_step >= budget)
}

pub(super) fn seed_dir(out: &Path, seed: u64) -> PathBuf {
    out.join(format!("seed{seed}"))
}

/// The `--config` file of a GMAH pipeline folder or of a baseline row with overrides:
/// `<out>/<name>_config.json` (`gmah_config.json` for the main pipeline).
pub(super) fn config_path(out: &Path, name: &str) -> PathBuf {
    out.join(format!("{name}_config.json"))
}

/// `--gmah-from`: makes every missing `<out>/seed<k>/<pipeline>` a symlink to the complete
/// pipeline folder of `src`, an earlier experiment folder whose `<pipeline>_config.json` equals
/// this experiment's (the same GMAH settings; only the baselines' budget may differ). Folders
/// already present are left alone. Returns the links made.
pub fn link_gmah_pipelines(
    cfg: &TrashExperimentConfig,
    src: &Path,
    out: &Path,
) -> anyhow::Result<Vec<PathBuf>> {
    let src = src
        .canonicalize()
        .with_context(|| format!("--gmah-from {}", src.display()))?;
    let mut linked = Vec::new();
    for pipeline in cfg.pipelines() {
        let theirs_path = config_path(&src, pipeline);
        // Parsed (not compared as JSON text): f32 fields print shorter than their f64 view.
        let theirs: TrashConfig = serde_json::from_str(
            &std::fs::read_to_string(&theirs_path)
                .with_context(|| format!("--gmah-from: reading {}", theirs_path.display()))?,
        )
        .with_context(|| {
            format!(
                "--gmah-from: {} is not a pipeline config",
                theirs_path.display()
            )
        })?;
        if theirs != cfg.pipeline_config(pipeline) {
            bail!(
                "--gmah-from: {} differs from this experiment's {pipeline} settings (budgets, \
                 config): its pipelines cannot stand in for this experiment's",
                theirs_path.display()
            );
        }
        for seed in 1..=cfg.seeds {
            let (from, to) = (
                seed_dir(&src, seed).join(pipeline),
                seed_dir(out, seed).join(pipeline),
            );
            if to.symlink_metadata().is_ok() {
                continue;
            }
            let complete = finished_at(&from.join(LOW_DIR), cfg.low_steps)
                && finished_at(&from.join(HIGH_DIR), cfg.high_steps)
                && finished_at(&from.join(MIX_DIR), cfg.mix_steps);
            if !complete {
                bail!(
                    "--gmah-from: {} is not a complete pipeline (low {}, high {}, mix {} steps)",
                    from.display(),
                    cfg.low_steps,
                    cfg.high_steps,
                    cfg.mix_steps
                );
            }
            std::fs::create_dir_all(seed_dir(out, seed))?;
            std::os::unix::fs::symlink(&from, &to).with_context(|| {
                format!(
                    "--gmah-from: linking {} to {}",
                    to.display(),
                    from.display()
                )
            })?;
            linked.push(to);
        }
    }
    Ok(linked)
}

/// Steps already trained in the run folder `dir` (0 when it has none).
pub(super) fn trained(dir: &Path) -> u64 {
    RunDir::open(dir)
        .and_then(|d| d.meta())
        .map_or(0, |m| m.global_step)
}

/// Training speeds (joint env steps/s) measured on this machine, to start the longest runs
/// first and for `--dry-run`'s estimates. Each profile is a list of `(until_step, steps_per_s)`
/// segments, the last one open-ended:
/// - everything but QMIX runs at one speed (issue 18's single-thread figures,
///   `trainer/README.md`);
/// - QMIX takes one gradient step per training episode, so its work per env step grows as its
///   episodes shorten: its 1M-step runs averaged ~1.6k steps/s (`results/trash_equal/summary.md`,
///   two at a time, nearly all episodes at the limit). Its first 4M-step runs took 5,035 and
///   5,083 s (~680 steps/s after the first million) when the step still padded every episode
///   to its batch's longest; with the packed rows (`algos::qmix::host`) the raw QMIX 4M runs of
///   2026-12-18 ran ~960-1,000 steps/s each from 1M to 4M, three at a time on the 2 cores,
///   i.e. ~1,450 on a core of its own.
pub(super) const SPEED: [(&str, &[(u64, f64)]); 7] = [
    ("low", &[(u64::MAX, 16_000.0)]),
    ("high", &[(u64::MAX, 38_000.0)]),
    ("mix", &[(u64::MAX, 3_400.0)]),
    ("qmix", &[(1_000_000, 1_600.0), (u64::MAX, 1_450.0)]),
    ("coma", &[(u64::MAX, 13_000.0)]),
    ("ippo", &[(u64::MAX, 11_000.0)]),
    ("mappo", &[(u64::MAX, 13_500.0)]),
];

/// Estimated seconds to train `what` from step `done` to step `budget` (an unknown `what` at
/// 1,000 steps/s).
pub(super) fn seconds(what: &str, done: u64, budget: u64) -> f64 {
    let profile: &[(u64, f64)] = SPEED
        .iter()
        .find(|s| s.0 == what)
        .map_or(&[(u64::MAX, 1000.0)], |s| s.1);
    let mut from = done;
    let mut total = 0.0;
    for &(until, speed) in profile {
        let to = budget.min(until);
        if to > from {
            total += (to - from) as f64 / speed;
            from = to;
        }
    }
    total
}

/// The runs the selected methods need, the longest (estimated) first so parallel jobs end
/// together, and the labels of those already complete.
pub(super) fn plan(cfg: &TrashExperimentConfig, out: &Path) -> (Vec<Job>, Vec<String>) {
    let mut jobs: Vec<(f64, Job)> = Vec::new();
    let mut done = Vec::new();
    let steps = cfg.baseline_steps();
    for seed in 1..=cfg.seeds {
        let sd = seed_dir(out, seed);
        let mut runs: Vec<(String, PathBuf, f64, Vec<OsString>)> = Vec::new();
        for pipeline in cfg.pipelines() {
            let dir = sd.join(pipeline);
            let est = [
                (LOW_DIR, "low", cfg.low_steps),
                (HIGH_DIR, "high", cfg.high_steps),
                (MIX_DIR, "mix", cfg.mix_steps),
            ]
            .iter()
            .map(|&(sub, speed, budget)| seconds(speed, trained(&dir.join(sub)), budget))
            .sum::<f64>();
            let args = ["trash", "all", "--config"]
                .map(OsString::from)
                .into_iter()
                .chain([config_path(out, pipeline).into()])
                .collect();
            runs.push((pipeline.into(), dir, est, args));
        }
        for method in &cfg.methods {
            let Some((algo, preset)) = baseline_row(method) else {
                continue;
            };
            let dir = sd.join(method);
            let est = seconds(algo, trained(&dir), steps);
            let mut args: Vec<OsString> = ["trash", algo, "--steps", &steps.to_string()]
                .map(OsString::from)
                .into();
            if preset.is_some() {
                args.push("--config".into());
                args.push(config_path(out, method).into());
            }
            runs.push((method.clone(), dir, est, args));
        }
        for (name, dir, est, mut args) in runs {
            let label = format!("seed {seed} {name}");
            let complete = if cfg.pipelines().contains(&name.as_str()) {
                finished_at(&dir.join(LOW_DIR), cfg.low_steps)
                    && finished_at(&dir.join(HIGH_DIR), cfg.high_steps)
                    && finished_at(&dir.join(MIX_DIR), cfg.mix_steps)
            } else {
                finished_at(&dir, steps)
            };
            if complete {
                done.push(label);
                continue;
            }
            let seed_arg = seed.to_string();
            args.extend(["--seed", &seed_arg, "--quiet", "--out"].map(OsString::from));
            args.push(dir.clone().into());
            jobs.push((
                est,
                Job {
                    label,
                    dir,
                    args,
                    estimate_s: est,
                },
            ));
        }
    }
    // Stable: equal estimates keep seed order.
    jobs.sort_by(|a, b| b.0.total_cmp(&a.0));
    (jobs.into_iter().map(|j| j.1).collect(), done)
}

/// What `--dry-run` prints: every run still to train with its estimate, the complete ones, and
/// the estimated wall time on `--jobs` workers.
pub fn dry_run(cfg: &TrashExperimentConfig, out: &Path) -> String {
    let (mut jobs, done) = plan(cfg, out);
    let mut s = String::new();
    if let Some(src) = &cfg.gmah_from {
        // Linked, not trained (the run itself checks the source's settings and completeness).
        let pipelines = cfg.pipelines();
        let is_pipeline = |label: &str| pipelines.iter().any(|p| label.ends_with(&format!(" {p}")));
        for j in jobs.iter().filter(|j| is_pipeline(&j.label)) {
            s.push_str(&format!("link  {} from {}\n", j.label, src.display()));
        }
        jobs.retain(|j| !is_pipeline(&j.label));
    }
    for j in &jobs {
        s.push_str(&format!("train {:<28} ~{:>6.0} s\n", j.label, j.estimate_s));
    }
    for d in &done {
        s.push_str(&format!("skip  {d} (complete)\n"));
    }
    // A fold from +0: an empty float `sum` is -0.0, printed "-0".
    let total = jobs.iter().fold(0.0, |t, j| t + j.estimate_s);
    s.push_str(&format!(
        "{} runs, ~{:.0} min of single-thread training, {}; evaluation comes after\n",
        jobs.len(),
        total / 60.0,
        wall_estimate_text(&jobs, cfg.jobs)
    ));
    s
}

pub(super) fn spawn(exe: &Path, job: &Job) -> anyhow::Result<Child> {
    std::fs::create_dir_all(&job.dir).with_context(|| format!("creating {}", job.dir.display()))?;
    let log_path = job.dir.join(LOG_FILE);
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .with_context(|| format!("opening {}", log_path.display()))?;
    let shown: Vec<String> = job
        .args
        .iter()
        .map(|a| a.to_string_lossy().into_owned())
        .collect();
    use std::io::Write;
    writeln!(log, "== {} {}", exe.display(), shown.join(" "))
        .with_context(|| format!("writing {}", log_path.display()))?;
    let err = log
        .try_clone()
        .with_context(|| format!("opening {}", log_path.display()))?;
    Command::new(exe)
        .args(&job.args)
        .env("RAYON_NUM_THREADS", "1")
        .env(
            "RUST_LOG",
            std::env::var("RUST_LOG").unwrap_or_else(|_| "info".into()),
        )
        .stdin(Stdio::null())
        .stdout(log)
        .stderr(err)
        .spawn()
        .with_context(|| format!("starting {} for {}", exe.display(), job.label))
}

/// Runs `jobs` with up to `parallel` children at a time; fails after all have ended if any
/// failed, naming each failed run and its log.
pub(super) fn run_jobs(
    exe: &Path,
    jobs: Vec<Job>,
    parallel: usize,
    quiet: bool,
) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let say = |msg: String| {
        if !quiet {
            eprintln!("[{:>8.1}s] {msg}", t0.elapsed().as_secs_f64());
        }
    };
    let mut pending: VecDeque<Job> = jobs.into();
    let mut running: Vec<(Job, Child, Instant)> = Vec::new();
    let mut failed = Vec::new();
    loop {
        while running.len() < parallel.max(1) {
            let Some(job) = pending.pop_front() else {
                break;
            };
            match spawn(exe, &job) {
                Ok(child) => {
                    say(format!(
                        "start {} ({} queued), log {}",
                        job.label,
                        pending.len(),
                        job.dir.join(LOG_FILE).display()
                    ));
                    running.push((job, child, Instant::now()));
                }
                Err(e) => failed.push(format!("{}: {e:#}", job.label)),
            }
        }
        if running.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
        let mut i = 0;
        while i < running.len() {
            match running[i].1.try_wait() {
                Ok(None) => i += 1,
                result => {
                    let (job, _, started) = running.swap_remove(i);
                    let took = started.elapsed().as_secs_f64();
                    match result {
                        Ok(Some(st)) if st.success() => {
                            say(format!("done  {} in {took:.1}s", job.label))
                        }
                        Ok(Some(st)) => {
                            say(format!("FAIL  {} after {took:.1}s ({st})", job.label));
                            failed.push(format!(
                                "{}: {st}, see {}",
                                job.label,
                                job.dir.join(LOG_FILE).display()
                            ));
                        }
                        Ok(None) => unreachable!("matched above"),
                        Err(e) => failed.push(format!("{}: waiting for it: {e}", job.label)),
                    }
                }
            }
        }
    }
    if !failed.is_empty() {
        bail!(
            "{} training run(s) failed:\n  {}",
            failed.len(),
            failed.join("\n  ")
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wall_estimate_follows_the_workers_that_free_first() {
        let job = |s: f64| Job {
            label: String::new(),
            dir: PathBuf::new(),
            args: Vec::new(),
            estimate_s: s,
        };
        // Longest first on 2 workers and 2 cores: 5 | 3, then 3 -> the second (6), 2 -> the
        // first (7).
        let jobs: Vec<Job> = [5.0, 3.0, 3.0, 2.0].map(job).into();
        assert_eq!(estimated_wall_s(&jobs, 2, 2), 7.0);
        assert_eq!(estimated_wall_s(&jobs, 1, 2), 13.0);
        assert_eq!(estimated_wall_s(&[], 2, 2), 0.0);
        // More cores than jobs: the longest decides.
        assert_eq!(estimated_wall_s(&jobs, 8, 8), 5.0);
        // More jobs than cores share them. All four at half speed until the 2 ends (t=4; 3, 1
        // and 1 left), the three at 2/3 until the two 1s end (t=5.5), then the last at full
        // speed (2 left: t=7.5).
        assert_eq!(estimated_wall_s(&jobs, 8, 2), 7.5);
        // Equal jobs with 3 workers on 2 cores: 10 s of work over 2 cores, none idle.
        let equal: Vec<Job> = [2.0; 5].map(job).into();
        assert!((estimated_wall_s(&equal, 3, 2) - 5.0).abs() < 1e-9);
        // One core: the total, whatever the workers.
        assert_eq!(estimated_wall_s(&jobs, 3, 1), 13.0);
    }

    #[test]
    fn qmix_estimates_follow_its_measured_speed_after_the_first_million() {
        // The paper budget: 1M at 1,600 steps/s.
        assert_eq!(seconds("qmix", 0, 1_000_000), 625.0);
        // The equal budget: that plus 3M at 1,450 steps/s, ~45 min.
        let equal = seconds("qmix", 0, 4_000_000);
        assert!((equal - (625.0 + 3_000_000.0 / 1_450.0)).abs() < 1e-6);
        // A resumed run counts only what is left, at the speed of where it is.
        assert_eq!(seconds("qmix", 1_000_000, 1_145_000), 100.0);
        assert!((seconds("qmix", 500_000, 1_500_000) - (312.5 + 500_000.0 / 1_450.0)).abs() < 1e-6);
        assert_eq!(seconds("qmix", 4_000_000, 4_000_000), 0.0);
        // One-speed rows and unknown names.
        assert_eq!(seconds("mappo", 0, 1_350_000), 100.0);
        assert_eq!(seconds("nope", 1_000, 3_000), 2.0);
    }

    /// A `meta.json` that says `dir` finished `steps` steps.
    fn finished_run(dir: &Path, steps: u64) {
        std::fs::create_dir_all(dir).unwrap();
        let meta = serde_json::json!({
            "algorithm": "gmah-low", "env": "trash-grid", "global_step": steps, "update": 1,
            "seed": 1, "obs_norm": null, "pool": null, "wall_time_s": 1.0, "finished": true,
            "rng": {"seed": vec![0u8; 32], "stream": 0, "word_pos": "0"},
        });
        std::fs::write(dir.join("meta.json"), meta.to_string()).unwrap();
    }

    #[test]
    fn gmah_pipelines_are_linked_only_from_a_complete_experiment_with_the_same_settings() {
        let root = std::env::temp_dir().join(format!("gmah-link-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let (src, out) = (root.join("paper"), root.join("equal"));
        let cfg = TrashExperimentConfig {
            steps: 2000,
            seeds: 2,
            low_steps: 3000,
            mix_steps: 500,
            high_steps: 1500,
            eval_episodes: 1,
            eval_seed: EVAL_SEED,
            jobs: 1,
            methods: vec!["gmah".into(), "mappo".into()],
            bootstrap_reps: 10,
            budget: Budget::Equal,
            gmah_from: Some(src.clone()),
            command: "test".into(),
        };
        std::fs::create_dir_all(&src).unwrap();
        // No config in the source folder.
        let e = link_gmah_pipelines(&cfg, &src, &out).unwrap_err();
        assert!(format!("{e:#}").contains("gmah_config.json"), "{e:#}");
        // Other GMAH settings.
        let mut other = cfg.pipeline_config("gmah");
        other.mix.total_frames = 600;
        write_json(&config_path(&src, "gmah"), &other).unwrap();
        let e = link_gmah_pipelines(&cfg, &src, &out).unwrap_err();
        assert!(e.to_string().contains("differs"), "{e}");
        // Same settings, seed 2's mix stage unfinished.
        write_json(&config_path(&src, "gmah"), &cfg.pipeline_config("gmah")).unwrap();
        for seed in 1..=2 {
            let p = seed_dir(&src, seed).join("gmah");
            finished_run(&p.join(LOW_DIR), 3000);
            finished_run(&p.join(HIGH_DIR), 1500);
            finished_run(&p.join(MIX_DIR), if seed == 1 { 500 } else { 499 });
        }
        let e = link_gmah_pipelines(&cfg, &src, &out).unwrap_err();
        assert!(e.to_string().contains("not a complete pipeline"), "{e}");
        // Complete: seed 2 links; seed 1, linked by the failed call, stays.
        finished_run(&seed_dir(&src, 2).join("gmah").join(MIX_DIR), 500);
        let linked = link_gmah_pipelines(&cfg, &src, &out).unwrap();
        assert_eq!(linked, vec![seed_dir(&out, 2).join("gmah")]);
        let (jobs, done) = plan(&cfg, &out);
        assert_eq!(done, vec!["seed 1 gmah", "seed 2 gmah"]);
        assert!(jobs.iter().all(|j| j.label.ends_with("mappo")));
        assert!(link_gmah_pipelines(&cfg, &src, &out).unwrap().is_empty());
        let _ = std::fs::remove_dir_all(root);
    }
}
