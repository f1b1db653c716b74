//! Goal mixing network: monotonicity dQ_tot/dQ_i >= 0 (finite differences and autograd over
//! random mixers, states and goal values) and the TD target / chosen Q_tot on a hand-computed
//! example.

use candle_core::{DType, Device, Tensor, Var};
use gmah_trainer::gmah::trash::mix::{q_tot_chosen, td_target, GoalMixer, MixerSpec, TdBatch};
use gmah_trainer::gmah::trash::nets::{AgentNets, NetsSpec};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn set(vm: &candle_nn::VarMap, name: &str, values: &[f32]) {
    let data = vm.data().lock().unwrap();
    let var = data
        .get(name)
        .unwrap_or_else(|| panic!("no parameter {name}"));
    let t = Tensor::from_slice(values, var.shape().clone(), &Device::Cpu).unwrap();
    var.set(&t).unwrap();
}

fn zero_all(vm: &candle_nn::VarMap) {
    let data = vm.data().lock().unwrap();
    for v in data.values() {
        v.set(&v.zeros_like().unwrap()).unwrap();
    }
}

#[test]
fn q_tot_is_monotonic_in_every_agent_value() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for seed in 0..4u64 {
        let spec = MixerSpec {
            state_dim: 106,
            n_agents: 3,
            hyper_hidden: 64,
            embed: 32,
        };
        let mixer = GoalMixer::new(&spec, seed).unwrap();
        for _ in 0..25 {
            let state: Vec<f32> = (0..106).map(|_| rng.gen_range(0..5) as f32).collect();
            let qs: Vec<f32> = (0..3).map(|_| rng.gen_range(-5.0f32..5.0)).collect();
            // Finite differences.
            let base = mixer.q_tot(&state, &qs).unwrap();
            for i in 0..3 {
                let mut up = qs.clone();
                up[i] += 1e-2;
                let d = mixer.q_tot(&state, &up).unwrap() - base;
                assert!(d >= -1e-5, "seed {seed}: dQ_tot/dQ_{i} ~ {d} < 0");
            }
            // Autograd.
            let q =
                Var::from_tensor(&Tensor::from_slice(&qs, (1, 3), &Device::Cpu).unwrap()).unwrap();
            let s = Tensor::from_slice(&state, (1, 106), &Device::Cpu).unwrap();
            let out = mixer.forward(q.as_tensor(), &s).unwrap().sum_all().unwrap();
            let g = out.backward().unwrap();
            let grad = g.get(q.as_tensor()).unwrap().flatten_all().unwrap();
            for (i, v) in grad.to_vec1::<f32>().unwrap().iter().enumerate() {
                assert!(*v >= 0.0, "seed {seed}: autograd dQ_tot/dQ_{i} = {v}");
            }
        }
    }
}

/// A mixer whose hypernetwork outputs are constants (all weights zero, biases set), so
/// `Q_tot = elu(0.5 q1 + 2 q2 + 0.1) * 1 + elu(q1 + 0.25 q2 - 0.2) * 3 + 1.3`
/// (|W1| = [[0.5, 1], [2, 0.25]] from biases [0.5, -1, 2, 0.25], b1 = [0.1, -0.2],
/// |W2| = [1, 3] from [-1, 3], b2 = 2 * relu(0.5) + 7 * relu(-0.5) + 0.3 = 1.3).
fn hand_mixer() -> GoalMixer {
    let spec = MixerSpec {
        state_dim: 2,
        n_agents: 2,
        hyper_hidden: 2,
        embed: 2,
    };
    let m = GoalMixer::new(&spec, 0).unwrap();
    zero_all(&m.varmap);
    set(&m.varmap, "mixer.trunk.0.bias", &[1.0, 1.0]);
    set(&m.varmap, "mixer.w1.0.bias", &[0.5, -1.0, 2.0, 0.25]);
    set(&m.varmap, "mixer.b1.0.bias", &[0.1, -0.2]);
    set(&m.varmap, "mixer.w2.0.bias", &[-1.0, 3.0]);
    set(&m.varmap, "mixer.v.0.bias", &[0.5, -0.5]);
    set(&m.varmap, "mixer.v.1.weight", &[2.0, 7.0]);
    set(&m.varmap, "mixer.v.1.bias", &[0.3]);
    m
}

/// A 2-agent high level whose logits are the constant [0, ln 2, 0, ln 4] (log pi = ln of
/// 1/8, 2/8, 1/8, 4/8).
fn hand_high() -> AgentNets {
    let spec = NetsSpec {
        obs_dim: 2,
        raw_obs_dim: 2,
        env_agents: 2,
        env_trash: 0,
        env_small: 0,
        egocentric: false,
        n_goals: 0,
        n_actions: 4,
        n_agents: 2,
        hidden: vec![3],
        shared: true,
        action_mask: false,
        contest: None,
    };
    let h = AgentNets::new(&spec, 0).unwrap();
    zero_all(&h.varmaps[0]);
    set(
        &h.varmaps[0],
        "actor.1.bias",
        &[0.0, 2f32.ln(), 0.0, 4f32.ln()],
    );
    h
}

#[test]
fn td_target_and_chosen_q_tot_match_hand_computation() {
    let mixer = hand_mixer();
    // Q_tot(1, 2) = elu(4.6) + 3 elu(1.3) + 1.3 = 9.8.
    let q = mixer.q_tot(&[3.0, -1.0], &[1.0, 2.0]).unwrap();
    assert!((q - 9.8).abs() < 1e-5, "{q}");

    let high = hand_high();
    let dev = Device::Cpu;
    let rows = Tensor::zeros((4, 4), DType::F32, &dev).unwrap(); // 2 transitions x 2 agents
    let batch = TdBatch {
        rows: rows.clone(),
        next_rows: rows,
        goals: Tensor::from_slice(&[3u32, 0, 1, 1], 4, &dev).unwrap(),
        states: Tensor::zeros((2, 2), DType::F32, &dev).unwrap(),
        next_states: Tensor::zeros((2, 2), DType::F32, &dev).unwrap(),
        rewards: Tensor::from_slice(&[0.5f32, 0.5], 2, &dev).unwrap(),
        terminal: Tensor::from_slice(&[0.0f32, 1.0], 2, &dev).unwrap(),
        agents: vec![0, 1, 0, 1],
        continuing: None,
        next_bias: None,
    };
    // max_g' log pi = ln 0.5 for both agents:
    // Q_tot(ln .5, ln .5) = -1.4719299043827634 (python: elu(-1.6328675) + 3 elu(-1.0664340) + 1.3),
    // target = 0.5 + 0.9 * Q_tot = -0.8247369139444871; after termination the target is r = 0.5.
    let y = td_target(&high, &mixer, &batch, 0.9)
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    assert!((y[0] - (-0.824_736_9)).abs() < 1e-5, "{y:?}");
    assert!((y[1] - 0.5).abs() < 1e-6, "{y:?}");
    // `persist`: agent 1 keeps goal 0 (ln 1/8) while agent 0's segment closed (max = ln 0.5):
    // target = 0.5 + 0.9 * Q_tot(ln 0.5, ln 0.125) = 0.5 + 0.9 * -1.9575591434613855.
    let persist = TdBatch {
        continuing: Some(Tensor::from_slice(&[0.0f32, 1.0, 1.0, 1.0], 4, &dev).unwrap()),
        ..batch_clone(&batch)
    };
    let yp = td_target(&high, &mixer, &persist, 0.9)
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    assert!((yp[0] - (-1.261_803_2)).abs() < 1e-5, "{yp:?}");
    assert!((yp[1] - 0.5).abs() < 1e-6, "{yp:?}");
    // A feasibility mask on o' that leaves agent 1 only goal 0 (ln 1/8): the max runs over the
    // feasible goals, the same target as `persist` above.
    let m = gmah_trainer::envs::trash::MASKED_LOGIT;
    let mut bias = vec![0.0f32; 16];
    bias[5..8].fill(m);
    let masked = TdBatch {
        next_bias: Some(Tensor::from_slice(&bias, (4, 4), &dev).unwrap()),
        ..batch_clone(&batch)
    };
    let ym = td_target(&high, &mixer, &masked, 0.9)
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    assert!((ym[0] - (-1.261_803_2)).abs() < 1e-5, "{ym:?}");
    // Chosen goals (3, 0): Q = (ln 0.5, ln 0.125) -> Q_tot = -1.9575591434613855.
    let q = q_tot_chosen(&high, &mixer, &batch)
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    assert!((q[0] - (-1.957_559_1)).abs() < 1e-5, "{q:?}");
}

fn batch_clone(b: &TdBatch) -> TdBatch {
    TdBatch {
        rows: b.rows.clone(),
        next_rows: b.next_rows.clone(),
        goals: b.goals.clone(),
        states: b.states.clone(),
        next_states: b.next_states.clone(),
        rewards: b.rewards.clone(),
        terminal: b.terminal.clone(),
        agents: b.agents.clone(),
        continuing: b.continuing.clone(),
        next_bias: b.next_bias.clone(),
    }
}
