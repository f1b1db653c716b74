//! [`MarlRun`]: the shared run harness plus what the MARL baselines add to it (`team.csv`, the
//! team-episode window, the summary), and the [`Parts`] their training loops lend it.

#[allow(unused_imports)]
use super::*;

/// Losses and statistics of one update, for the logs.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct UpdateStats {
    pub value_loss: f64,
    pub policy_loss: f64,
    pub entropy: f64,
    pub approx_kl: f64,
    pub learning_rate: f64,
    /// QMIX: the exploration epsilon; others: NaN.
    pub epsilon: f64,
}

/// What a finished (or stopped) MARL run reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MarlSummary {
    pub algorithm: String,
    pub env_steps: u64,
    pub updates: u64,
    pub wall_time_s: f64,
    pub steps_per_s: f64,
    /// Means over the last training window of episodes.
    pub final_window: TrashReport,
    /// Whether the run reached its step budget (false after `RunOpts::stop_after_updates`).
    #[serde(default)]
    pub finished: bool,
}

/// Name of QMIX's replay-buffer file in a run folder (see [`qmix`]).
pub const REPLAY_FILE: &str = "replay.bin";

impl Window for TeamWindow {
    fn key(&self) -> &'static str {
        "team_window"
    }
    fn save(&self) -> serde_json::Value {
        serde_json::to_value(&self.eps).unwrap_or_default()
    }
    fn restore(&mut self, saved: &serde_json::Value) -> std::result::Result<(), String> {
        let eps: Vec<TeamEpisode> =
            serde_json::from_value(saved.clone()).map_err(|e| e.to_string())?;
        self.extend(&eps);
        Ok(())
    }
}

/// An algorithm's training state, lent by its training loop for a checkpoint (the baselines
/// keep their state in locals; each builds this with a `parts!()` macro).
pub struct Parts<'a> {
    /// Online networks, saved under their own names (`actor.*`, `critic.*`, `agent.*`, ...).
    pub nets: Vec<&'a VarMap>,
    /// Target networks, saved as `target.<name>` in the same file.
    pub targets: Vec<&'a VarMap>,
    pub optims: Vec<&'a mut Adam>,
    pub rng: &'a mut ChaCha8Rng,
    pub envs: &'a mut TeamEnvs,
    /// Algorithm-specific counters and normalisers (`meta.json` `extra.<key>`).
    pub extra: serde_json::Value,
    /// Algorithm-specific binary state and the file it goes to (QMIX's replay buffer).
    pub blob: Option<(&'static str, Vec<u8>)>,
}

/// [`Parts`] with the run's episode window: the harness's [`TrainState`].
struct Lent<'a, 'w> {
    parts: Parts<'a>,
    window: &'w mut TeamWindow,
    /// On restore: the saved `extra` object.
    restored: serde_json::Value,
}

impl TrainState for Lent<'_, '_> {
    fn parts(&mut self) -> crate::harness::Parts<'_> {
        let p = &mut self.parts;
        crate::harness::Parts {
            nets: p.nets.iter().map(|v| Net::plain(v)).collect(),
            targets: p.targets.iter().map(|v| Net::plain(v)).collect(),
            optims: p.optims.iter_mut().map(|o| Optim::plain(o)).collect(),
            rng: p.rng,
            obs_norm: None,
            pool: Some(p.envs),
            window: Some(self.window),
        }
    }
    fn extra(&self) -> serde_json::Value {
        self.parts.extra.clone()
    }
    fn restore_extra(&mut self, extra: &Extra) -> Result<()> {
        self.restored = extra.value.clone();
        Ok(())
    }
    fn blob(&self) -> Option<Blob> {
        self.parts.blob.as_ref().map(|(file, bytes)| Blob {
            file,
            bytes: bytes.clone(),
        })
    }
}

/// What [`MarlRun::open`] found in the output folder.
pub enum Opened {
    /// A finished run: its summary, nothing retrained.
    Done(MarlSummary),
    /// A fresh run, or a checkpoint to continue (call [`MarlRun::restore`]).
    Train(Box<MarlRun>),
}

/// A MARL run folder being written: the shared [`Run`] (config, `metrics.csv`, progress,
/// checkpoints) plus `team.csv` and the team-episode window. Derefs to the [`Run`], whose
/// `global_step` counts joint env steps.
pub struct MarlRun {
    run: Run,
    algorithm: String,
    team: std::fs::File,
    pub window: TeamWindow,
}

impl std::ops::Deref for MarlRun {
    type Target = Run;
    fn deref(&self) -> &Run {
        &self.run
    }
}

impl std::ops::DerefMut for MarlRun {
    fn deref_mut(&mut self) -> &mut Run {
        &mut self.run
    }
}

impl MarlRun {
    /// Opens `out` as a run folder through [`Run::open`] (which refuses a folder of another
    /// algorithm or a different config, naming the differing field; `total_steps` may be
    /// raised). A finished run's summary comes back as [`Opened::Done`].
    pub fn open<C: Serialize + serde::de::DeserializeOwned>(
        out: &Path,
        cfg: &C,
        algorithm: &str,
        seed: u64,
        env_config: &TrashGridConfig,
        total: u64,
        opts: &RunOpts,
    ) -> Result<Opened> {
        let spec = RunSpec {
            algorithm,
            env: crate::envs::trash::ENV_NAME,
            seed,
            total,
            env_config: serde_json::to_value(env_config).unwrap_or_default(),
        };
        let mut window = TeamWindow::new(100);
        let run = match Run::open(out, cfg, spec, opts)? {
            Opened2::Done(m) => {
                window
                    .restore(&m.extra["team_window"])
                    .map_err(|e| TrainerError::BadRun {
                        path: out.join(META_FILE),
                        msg: format!("extra.team_window: {e}"),
                    })?;
                return Ok(Opened::Done(MarlSummary {
                    algorithm: algorithm.into(),
                    env_steps: m.global_step,
                    updates: m.update,
                    wall_time_s: m.wall_time_s,
                    steps_per_s: m.global_step as f64 / m.wall_time_s.max(1e-9),
                    final_window: window.report(algorithm),
                    finished: true,
                }));
            }
            Opened2::Train(run) => *run,
        };
        let team = open_team_csv(
            &run.dir.file(TEAM_FILE),
            run.resumed().map(|m| m.global_step),
        )?;
        Ok(Opened::Train(Box::new(MarlRun {
            run,
            algorithm: algorithm.into(),
            team,
            window,
        })))
    }

    /// On a resumed run, loads the checkpoint into the networks, optimisers and envs (every
    /// tensor must be present with its shape; errors name file and tensor) and returns the
    /// RNG and the saved `extra` (the algorithm's own keys); on a fresh run, `None`.
    pub fn restore(
        &mut self,
        nets: &[&VarMap],
        targets: &[&VarMap],
        optims: &mut [&mut Adam],
        envs: &mut TeamEnvs,
    ) -> Result<Option<(ChaCha8Rng, serde_json::Value)>> {
        let mut rng = crate::core::rng::rng_for(0, 0);
        let mut lent = Lent {
            parts: Parts {
                nets: nets.to_vec(),
                targets: targets.to_vec(),
                optims: optims.iter_mut().map(|o| &mut **o).collect(),
                rng: &mut rng,
                envs,
                extra: serde_json::Value::Null,
                blob: None,
            },
            window: &mut self.window,
            restored: serde_json::Value::Null,
        };
        if !self.run.restore(&mut lent)? {
            return Ok(None);
        }
        let extra = lent.restored;
        Ok(Some((rng, extra)))
    }

    /// Reads the blob `name` of the checkpoint being resumed (its step tag must match).
    pub fn read_blob(&self, name: &str) -> Result<Vec<u8>> {
        self.run.read_blob(name)
    }

    /// Logs one update (`metrics.csv`, `team.csv`, progress bar).
    pub fn log(&mut self, s: &UpdateStats) -> Result<()> {
        let r = self.window.report(&self.algorithm);
        let row = Row {
            global_step: self.run.global_step,
            episodic_return: r.team_return,
            episodic_length: r.episode_length,
            success_rate: r.full_clear_rate,
            value_loss: s.value_loss,
            policy_loss: s.policy_loss,
            entropy: s.entropy,
            approx_kl: s.approx_kl,
            learning_rate: s.learning_rate,
            steps_per_s: self.run.global_step as f64 / self.run.elapsed().max(1e-9),
        };
        self.run.log(&row, f64::NAN)?;
        let p = self.run.dir.file(TEAM_FILE);
        writeln!(
            self.team,
            "{},{},{},{},{},{},{}",
            self.run.global_step,
            r.team_return,
            r.trash_delivered,
            r.full_clear_rate,
            r.collisions,
            r.episode_length,
            s.epsilon
        )
        .map_err(|e| TrainerError::io(&p, e))
    }

    /// Ends an update: counts and logs it; returns whether a checkpoint is due (every
    /// `save_every` updates).
    pub fn end_update(&mut self, s: &UpdateStats, save_every: u64) -> Result<bool> {
        self.run.update += 1;
        self.log(s)?;
        Ok(self.run.due(save_every))
    }

    /// Writes a whole checkpoint (see [`Run::checkpoint`]).
    pub fn checkpoint(&mut self, parts: Parts, finished: bool) -> Result<()> {
        let mut lent = Lent {
            parts,
            window: &mut self.window,
            restored: serde_json::Value::Null,
        };
        self.run.checkpoint(&mut lent, finished)
    }

    /// Final checkpoint (also when stopped early) and summary.
    pub fn finish(mut self, parts: Parts) -> Result<MarlSummary> {
        let finished = self.run.global_step >= self.run.total();
        let mut lent = Lent {
            parts,
            window: &mut self.window,
            restored: serde_json::Value::Null,
        };
        self.run.finish(&mut lent, finished)?;
        let wall = self.run.elapsed();
        Ok(MarlSummary {
            algorithm: self.algorithm.clone(),
            env_steps: self.run.global_step,
            updates: self.run.update,
            wall_time_s: wall,
            steps_per_s: self.run.global_step as f64 / wall.max(1e-9),
            final_window: self.window.report(&self.algorithm),
            finished,
        })
    }
}

/// `(episodes_done, last_target_update)` of COMA's and QMIX's `extra` (the target networks'
/// update schedule).
pub fn episode_counters(run: &MarlRun, extra: &serde_json::Value) -> Result<(u64, u64)> {
    let e = Extra {
        value: extra,
        path: &run.dir.file(META_FILE),
    };
    Ok((e.get("episodes_done")?, e.get("last_target_update")?))
}

/// Opens `team.csv` for appending: a fresh file with its header, or (resuming at `resume_step`)
/// the rows up to that step, so the continued file matches an uninterrupted run's.
fn open_team_csv(path: &Path, resume_step: Option<u64>) -> Result<std::fs::File> {
    let io = |e| TrainerError::io(path, e);
    let mut keep = String::from(
        "global_step,team_return,trash_delivered,full_clear_rate,collisions,episode_length,epsilon\n",
    );
    if let (Some(step), true) = (resume_step, path.is_file()) {
        let text = std::fs::read_to_string(path).map_err(io)?;
        for line in text.lines().skip(1) {
            if line
                .split(',')
                .next()
                .and_then(|v| v.parse::<u64>().ok())
                .is_some_and(|s| s <= step)
            {
                keep.push_str(line);
                keep.push('\n');
            }
        }
    }
    crate::harness::checkpoint::write_atomic(path, keep.as_bytes())?;
    std::fs::OpenOptions::new()
        .append(true)
        .open(path)
        .map_err(io)
}

/// Loads a MARL run's model file into `varmap` (every parameter must match).
pub fn load_model(dir: &RunDir, varmap: &VarMap) -> Result<()> {
    let meta = dir.meta()?;
    let tensors = dir.load_checked(MODEL_FILE, &meta)?;
    crate::harness::checkpoint::load_into_varmap(varmap, &tensors, &dir.file(MODEL_FILE), true)
}
