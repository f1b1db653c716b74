//! What the publication tap (`gmah_nodes::tap`, `gmah-launch --record`) adds to one publish: CDR
//! encoding plus a buffered write of the record, for the graph's biggest samples (`GridState`,
//! `Observation` with its 58 floats) and a small one (`Action`), and for the 13 samples a
//! lockstep step publishes (1 state, 3 observations, 3 actions, 3 statuses, 3 commands).
//!
//! `cargo bench -p gmah_nodes --bench tap`

use std::io::BufWriter;

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use gmah_msgs::{Action, GridState, Observation, SubgoalCommand, SubgoalStatus};
use gmah_nodes::tap::TapWriter;

fn tap(c: &mut Criterion) {
    let state = GridState {
        agent_rows: vec![1, 2, 3],
        agent_cols: vec![4, 5, 6],
        agent_dirs: vec![0, 1, 2],
        agent_loads: vec![0, 1, 0],
        trash_left: 7,
        ..Default::default()
    };
    let obs = Observation {
        obs: vec![0.5; 58],
        ..Default::default()
    };
    let action = Action::default();
    let status = SubgoalStatus::default();
    let command = SubgoalCommand::default();
    // The sink is a real file behind the tap's buffer, like in the nodes.
    let path = std::env::temp_dir().join(format!("gmah-tap-bench-{}.tap", std::process::id()));
    let file = std::fs::File::create(&path).expect("bench file");
    let mut w = TapWriter::new(BufWriter::with_capacity(1 << 18, file)).expect("tap");
    c.bench_function("tap GridState", |b| {
        b.iter(|| w.record("/sim/state", black_box(&state)).unwrap())
    });
    c.bench_function("tap Observation", |b| {
        b.iter(|| w.record("/robot_0/observation", black_box(&obs)).unwrap())
    });
    c.bench_function("tap Action", |b| {
        b.iter(|| w.record("/robot_0/action", black_box(&action)).unwrap())
    });
    c.bench_function("tap one lockstep step (13 samples)", |b| {
        b.iter(|| {
            w.record("/sim/state", &state).unwrap();
            for _robot in 0..3 {
                w.record("/robot_0/observation", &obs).unwrap();
                w.record("/robot_0/action", &action).unwrap();
                w.record("/robot_0/subgoal_status", &status).unwrap();
                w.record("/robot_0/subgoal", &command).unwrap();
            }
        })
    });
    drop(w);
    let _ = std::fs::remove_file(&path);
}

criterion_group!(benches, tap);
criterion_main!(benches);
