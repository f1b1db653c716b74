//! `gmah-train bench-qmix`: QMIX's gradient step ([`super::host::HostQmix::step`]) alone, timed
//! on a synthetic batch whose episode lengths are given, so that the effect of the batch's length
//! mix on the step's cost can be measured and re-measured (issue 14).
//!
//! The step's cost depends only on the shapes: the batch's episode lengths, the encoding and the
//! network sizes (the defaults, [`QmixConfig::default`]). The contents are random values in the
//! env's ranges. Each run also times the same batch with every episode as long as its longest:
//! that is what the step cost when it padded every episode to the batch's longest (before the
//! rows were packed), the same multiply-adds over `bsz * (l_max + 1)` rows.

use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::*;

/// What `bench-qmix` prints. Times are medians over the timed steps, ms.
#[derive(Debug, Serialize)]
pub struct QmixStepBench {
    pub encoding: Encoding,
    pub batch_size: usize,
    /// The batch's episode lengths (the given list, cycled over the batch).
    pub lengths: Vec<usize>,
    pub steps: usize,
    /// Agent rows the packed step computes, `sum_b (len_b + 1) * n_agents`, and those of the
    /// padded batch, `bsz * (l_max + 1) * n_agents`.
    pub packed_rows: usize,
    pub padded_rows: usize,
    /// One gradient step on the batch, median and best.
    pub step_ms: f64,
    pub step_ms_min: f64,
    /// The same batch with every episode `l_max` long (the padded step's work).
    pub padded_step_ms: f64,
    /// `padded_step_ms / step_ms`.
    pub speedup: f64,
}

/// Times `steps` gradient steps (after one untimed) on a batch of `batch_size` episodes of
/// `lengths` (cycled), alternating with the padded batch. Errors name a bad argument.
pub fn bench_gradient_step(
    lengths: &[usize],
    steps: usize,
    encoding: Encoding,
    seed: u64,
) -> Result<QmixStepBench> {
    let cfg = QmixConfig {
        encoding,
        ..QmixConfig::default()
    };
    let bad = |m: String| TrainerError::Config(format!("bench-qmix: {m}"));
    if steps == 0 {
        return Err(bad("--steps must be at least 1".into()));
    }
    let limit = cfg.env.max_steps as usize;
    if lengths.is_empty() || lengths.iter().any(|&l| l == 0 || l > limit) {
        return Err(bad(format!(
            "--lengths must list episode lengths in 1..={limit}, got {lengths:?}"
        )));
    }
    let d = TeamEnvs::new(&cfg.env, 1, seed, false)?.dims;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let bsz = cfg.batch_size;
    let lens: Vec<usize> = lengths.iter().copied().cycle().take(bsz).collect();
    let l_max = *lens.iter().max().expect("non-empty");
    let episodes = |lens: &[usize], rng: &mut ChaCha8Rng| -> Vec<StoredEpisode> {
        lens.iter()
            .map(|&len| random_episode(d, len, rng))
            .collect()
    };
    let real = episodes(&lens, &mut rng);
    let padded = episodes(&vec![l_max; bsz], &mut rng);

    let mut nets = Networks::new(&cfg, d, &mut rng)?;
    let mut learner = host::HostQmix::new(&nets.agent, &nets.mixer, &nets.opt, &nets.tvm, d)?;
    let opt = &mut nets.opt;
    let (real, padded): (Vec<_>, Vec<_>) = (real.iter().collect(), padded.iter().collect());
    learner.step(&cfg, &real, opt);
    learner.step(&cfg, &padded, opt);
    let (mut t_real, mut t_padded) = (Vec::new(), Vec::new());
    for _ in 0..steps {
        for (batch, times) in [(&real, &mut t_real), (&padded, &mut t_padded)] {
            let t0 = Instant::now();
            learner.step(&cfg, batch, opt);
            times.push(t0.elapsed().as_secs_f64() * 1e3);
        }
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (step_ms, padded_step_ms) = (median(&mut t_real), median(&mut t_padded));
    Ok(QmixStepBench {
        encoding,
        batch_size: bsz,
        lengths: lens.clone(),
        steps,
        packed_rows: lens.iter().map(|l| (l + 1) * d.n_agents).sum(),
        padded_rows: bsz * (l_max + 1) * d.n_agents,
        step_ms,
        step_ms_min: t_real[0],
        padded_step_ms,
        speedup: padded_step_ms / step_ms,
    })
}

/// One episode of `len` steps with random contents in the env's ranges (action 0 always
/// available, as in the env).
pub(super) fn random_episode(d: Dims, len: usize, rng: &mut ChaCha8Rng) -> StoredEpisode {
    let (n, na) = (d.n_agents, d.n_actions);
    let mut avail: Vec<bool> = (0..(len + 1) * n * na).map(|_| rng.gen_bool(0.7)).collect();
    for row in avail.chunks_mut(na) {
        row[0] = true;
    }
    StoredEpisode {
        len,
        obs: (0..(len + 1) * n * d.obs_dim)
            .map(|_| rng.gen_range(-2..10))
            .collect(),
        state: (0..(len + 1) * d.state_dim)
            .map(|_| rng.gen_range(-2..10))
            .collect(),
        avail,
        actions: (0..len * n)
            .map(|_| rng.gen_range(0..na) as Action)
            .collect(),
        reward: (0..len).map(|_| rng.gen_range(-1.0..3.0)).collect(),
        terminated: rng.gen_bool(0.5),
    }
}
