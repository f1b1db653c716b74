//! DoorKey's MiniGrid semantics pinned on hand-built layouts: occlusion, rotation, the carried
//! object in the agent's cell, door/key/box rules, pickup/drop, truncation, the box reward, the
//! box's room split, layout validation and the observation/state layouts. Expected images are
//! worked out by hand from minigrid 3.2.0's `gen_obs_grid` + `process_vis` (reasoning inline).

use gmah_env::doorkey::{action, DoorKey, DoorKeyConfig, DoorKeyInfo, DoorKeyLayout, Image};
use gmah_env::{EnvError, ParallelEnv};

const U: [u8; 3] = [0, 0, 0]; // unseen
const E: [u8; 3] = [1, 0, 0]; // empty
const W: [u8; 3] = [2, 5, 0]; // grey wall
const DL: [u8; 3] = [4, 4, 2]; // yellow door, locked
const DC: [u8; 3] = [4, 4, 1]; // yellow door, closed
const DO: [u8; 3] = [4, 4, 0]; // yellow door, open
const K: [u8; 3] = [5, 4, 0]; // yellow key
const B: [u8; 3] = [7, 2, 0]; // blue box

fn layout(
    wall_x: i32,
    door_y: i32,
    key: [i32; 2],
    box_pos: [i32; 2],
    agent: [i32; 2],
    dir: i32,
) -> DoorKeyLayout {
    DoorKeyLayout {
        size: 8,
        wall_x,
        door_y,
        key,
        box_pos,
        agent,
        agent_dir: dir,
        max_steps: 256,
    }
}

fn env_at(l: &DoorKeyLayout) -> DoorKey {
    let mut env =
        DoorKey::new(l.implied_config().expect("test layouts are valid")).expect("valid config");
    env.reset_with_layout(l).expect("test layouts are valid");
    env
}

/// An image written as the agent sees it: `rows[y][x]`, row 0 farthest ahead, the agent at
/// row 6 column 3. Converted to MiniGrid's `image[x][y]`.
fn from_rows(rows: [[[u8; 3]; 7]; 7]) -> Image {
    let mut image = [[[0u8; 3]; 7]; 7];
    for (y, row) in rows.iter().enumerate() {
        for (x, cell) in row.iter().enumerate() {
            image[x][y] = *cell;
        }
    }
    image
}

fn step(env: &mut DoorKey, a: u8) -> (f32, bool, bool, DoorKeyInfo) {
    let (r, s, i) = env.step_action(a).expect("episode running");
    (r, s.terminated, s.truncated, i)
}

/// Layout used by several tests: wall at x = 4, door at (4, 3), the key right above the agent at
/// (3, 2), the box right behind the door at (5, 3), the agent at (3, 3) facing north (dir 3).
fn door_layout() -> DoorKeyLayout {
    layout(4, 3, [3, 2], [5, 3], [3, 3], 3)
}

#[test]
fn facing_north_the_wall_hides_the_right_room_and_the_locked_door_hides_the_box() {
    // Facing north (f = (0,-1), r = (1,0)): view (vx, vy) is world (vx, vy - 3), so view row 6 is
    // world row 3, row 5 world row 2, row 4 world row 1, row 3 the top wall, rows 0..=2 outside
    // (walls). process_vis, row 6: the agent's cell spreads right to the locked door (visible,
    // blocks), so x = 5 (the box) and x = 6 stay hidden; leftwards everything to x = 0. Row 5:
    // propagation from the empty cells and the key (keys don't block) reaches x = 0..=4; the wall at
    // x = 4 stops it. Row 4 likewise x = 0..=4, and row 3 (the top wall) gets x = 0..=4 from row 4
    // but, being all wall, passes nothing on: rows 0..=2 are unseen.
    let env = env_at(&door_layout());
    let want = from_rows([
        [U, U, U, U, U, U, U],
        [U, U, U, U, U, U, U],
        [U, U, U, U, U, U, U],
        [W, W, W, W, W, U, U],
        [W, E, E, E, W, U, U],
        [W, E, E, K, W, U, U],
        [W, E, E, E, DL, U, U],
    ]);
    assert_eq!(env.image(), want);
    assert_eq!(env.direction(), 3);
}

#[test]
fn the_carried_key_shows_in_the_agents_cell_and_turning_rotates_the_view() {
    let mut env = env_at(&door_layout());
    let (_, _, _, info) = step(&mut env, action::PICKUP);
    assert!(info.picked_key);
    assert_eq!(info.achieved, 0b001);
    assert_eq!(env.carrying(), Some(K));
    // Same visibility (the key never blocked); its cell is now empty, the agent's cell shows it.
    let want = from_rows([
        [U, U, U, U, U, U, U],
        [U, U, U, U, U, U, U],
        [U, U, U, U, U, U, U],
        [W, W, W, W, W, U, U],
        [W, E, E, E, W, U, U],
        [W, E, E, E, W, U, U],
        [W, E, E, K, DL, U, U],
    ]);
    assert_eq!(env.image(), want);

    // Right: dir 3 -> 0 (east). Facing east (f = (1,0), r = (0,1)) view (vx, vy) is world
    // (9 - vy, vx): view row 6 is world column 3 (y = 0..=6 left to right), row 5 the wall column
    // x = 4 with the locked door in the middle. Row 6 is all visible; row 5 gets x = 0..=6 from
    // it, but it is all wall/locked door, so rows 0..=4 are unseen.
    step(&mut env, action::RIGHT);
    assert_eq!(env.direction(), 0);
    let want = from_rows([
        [U, U, U, U, U, U, U],
        [U, U, U, U, U, U, U],
        [U, U, U, U, U, U, U],
        [U, U, U, U, U, U, U],
        [U, U, U, U, U, U, U],
        [W, W, W, DL, W, W, W],
        [W, E, E, K, E, E, E],
    ]);
    assert_eq!(env.image(), want);

    // Left twice: 0 -> 3 -> 2 (MiniGrid: dir - 1, wrapping); right from 3 wraps to 0.
    step(&mut env, action::LEFT);
    assert_eq!(env.direction(), 3);
    step(&mut env, action::LEFT);
    assert_eq!(env.direction(), 2);
    step(&mut env, action::RIGHT);
    step(&mut env, action::RIGHT);
    assert_eq!(env.direction(), 0);
}

#[test]
fn opening_the_door_reveals_the_right_room() {
    let mut env = env_at(&door_layout());
    step(&mut env, action::PICKUP);
    step(&mut env, action::RIGHT);
    let (r, term, _, info) = step(&mut env, action::TOGGLE);
    assert_eq!((r, term), (0.0, false));
    assert!(info.unlocked_door && info.opened_door);
    assert_eq!(info.achieved, 0b010);
    assert_eq!(env.cell(4, 3), DO);
    assert_eq!(
        env.carrying(),
        Some(K),
        "MiniGrid keeps the key after unlocking"
    );
    // Facing east at (3, 3): row 5 (x = 4) now has an open door at vx = 3, which passes
    // visibility to row 4 (x = 5) at vx = 2, 3, 4; row 4 is open floor plus the box (which does
    // not block), so it fills to vx = 0..=6 and so does row 3 (x = 6). Row 3 spreads to row 2
    // (the outer wall x = 7), which blocks: rows 0 and 1 (outside the grid) stay unseen.
    let want = from_rows([
        [U, U, U, U, U, U, U],
        [U, U, U, U, U, U, U],
        [W, W, W, W, W, W, W],
        [W, E, E, E, E, E, E],
        [W, E, E, B, E, E, E],
        [W, W, W, DO, W, W, W],
        [W, E, E, K, E, E, E],
    ]);
    assert_eq!(env.image(), want);

    // Walk into the doorway: the agent's cell shows the carried key, not the open door.
    let (_, _, _, info) = step(&mut env, action::FORWARD);
    assert!(!info.blocked);
    assert_eq!(env.agent_pos(), [4, 3]);
    assert_eq!(env.image()[3][6], K);
    // Toggling the open door is impossible from inside it (the cell ahead is the box).
    let (r, term, trunc, info) = step(&mut env, action::TOGGLE);
    assert!(term && !trunc && info.toggled_box);
    assert_eq!(info.achieved, 0b100);
    // t = 5 steps: 1 - 0.5 * 5 / 256.
    assert_eq!(r, (1.0 - 0.5 * 5.0 / 256.0) as f32);
    assert!(env.is_over());
    assert_eq!(env.step_action(action::DONE), Err(EnvError::EpisodeOver));
}

#[test]
fn open_doors_close_and_reopen_without_the_key() {
    let mut env = env_at(&door_layout());
    step(&mut env, action::PICKUP);
    step(&mut env, action::RIGHT);
    step(&mut env, action::TOGGLE); // unlock
    step(&mut env, action::LEFT); // face the now-empty key cell (3, 2)
    let (_, _, _, info) = step(&mut env, action::DROP);
    assert!(info.dropped);
    assert_eq!(env.cell(3, 2), K);
    assert_eq!(env.carrying(), None);
    step(&mut env, action::RIGHT);
    let (_, _, _, info) = step(&mut env, action::TOGGLE);
    assert!(info.closed_door && !info.opened_door);
    assert_eq!(info.achieved, 0);
    assert_eq!(env.cell(4, 3), DC);
    // A closed door blocks sight and movement exactly like the locked one, but shows state 1.
    assert_eq!(env.image()[3][5], DC);
    assert_eq!(env.image()[3][4], U);
    let (_, _, _, info) = step(&mut env, action::FORWARD);
    assert!(info.blocked);
    assert_eq!(env.agent_pos(), [3, 3]);
    let (_, _, _, info) = step(&mut env, action::TOGGLE);
    assert!(info.opened_door && !info.unlocked_door);
    assert_eq!(info.achieved, 0b010);
    assert_eq!(env.cell(4, 3), DO);
    // Standing in the open doorway with empty hands, the agent's cell reads [1, 0, 0] (MiniGrid
    // sets it to None, not to the door).
    step(&mut env, action::FORWARD);
    assert_eq!(env.agent_pos(), [4, 3]);
    assert_eq!(env.image()[3][6], E);
    assert_eq!(
        env.cell(4, 3),
        DO,
        "the door is still there under the agent"
    );
}

#[test]
fn a_wrong_toggle_changes_nothing() {
    // Facing the locked door without the key: it stays locked, and the step still counts.
    let l = layout(4, 3, [1, 1], [5, 3], [3, 3], 0);
    let mut env = env_at(&l);
    let before = env.image();
    let (r, term, trunc, info) = step(&mut env, action::TOGGLE);
    assert_eq!(
        (r, term, trunc, info),
        (0.0, false, false, DoorKeyInfo::default())
    );
    assert_eq!(env.cell(4, 3), DL);
    assert_eq!(env.image(), before);
    assert_eq!(env.step_count(), 1);
    // Toggling a wall or empty floor does nothing either.
    step(&mut env, action::LEFT); // north: (3, 2) is empty
    assert_eq!(step(&mut env, action::TOGGLE).3, DoorKeyInfo::default());
    // Carrying the box does not open a locked door (only a key of the door's colour does).
    let l = layout(4, 3, [1, 1], [3, 2], [3, 3], 3);
    let mut env = env_at(&l);
    let (_, _, _, info) = step(&mut env, action::PICKUP);
    assert!(info.picked_box && !info.picked_key);
    assert_eq!(
        info.achieved, 0,
        "picking up the box is not the PickupKey subgoal"
    );
    assert_eq!(
        env.image()[3][6],
        B,
        "the carried box shows in the agent's cell"
    );
    step(&mut env, action::RIGHT);
    let (_, _, _, info) = step(&mut env, action::TOGGLE);
    assert_eq!(info, DoorKeyInfo::default());
    assert_eq!(env.cell(4, 3), DL);
}

#[test]
fn forward_is_blocked_by_walls_doors_keys_and_boxes() {
    // Agent (1, 1) facing west at the outer wall, then north at the wall, then east at the key.
    let l = layout(4, 3, [2, 1], [1, 2], [1, 1], 2);
    let mut env = env_at(&l);
    for (turn, what) in [
        (None, "outer wall"),
        (Some(action::RIGHT), "top wall"),
        (Some(action::RIGHT), "key"),
    ] {
        if let Some(t) = turn {
            step(&mut env, t);
        }
        let (_, _, _, info) = step(&mut env, action::FORWARD);
        assert!(info.blocked, "{what} blocks");
        assert_eq!(env.agent_pos(), [1, 1], "{what} blocks");
    }
    step(&mut env, action::RIGHT); // south: the box at (1, 2)
    assert!(step(&mut env, action::FORWARD).3.blocked, "box blocks");
    assert_eq!(env.agent_pos(), [1, 1]);
}

#[test]
fn pickup_needs_free_hands_and_drop_needs_an_empty_cell() {
    // Key east of the agent at (2, 1), box south at (1, 2), agent (1, 1) facing east.
    let l = layout(4, 3, [2, 1], [1, 2], [1, 1], 0);
    let mut env = env_at(&l);
    assert!(step(&mut env, action::PICKUP).3.picked_key);
    step(&mut env, action::RIGHT); // face the box
    let (_, _, _, info) = step(&mut env, action::PICKUP);
    assert_eq!(info, DoorKeyInfo::default(), "hands full: no pickup");
    assert_eq!(env.cell(1, 2), B);
    assert_eq!(
        step(&mut env, action::DROP).3,
        DoorKeyInfo::default(),
        "no drop onto the box"
    );
    step(&mut env, action::RIGHT); // west: the outer wall
    assert_eq!(
        step(&mut env, action::DROP).3,
        DoorKeyInfo::default(),
        "no drop onto a wall"
    );
    assert_eq!(env.carrying(), Some(K));
    step(&mut env, action::RIGHT); // north: top wall; pickup of a wall does nothing
    assert_eq!(step(&mut env, action::PICKUP).3, DoorKeyInfo::default());
    step(&mut env, action::RIGHT); // east again: (2, 1) is empty now
    assert!(step(&mut env, action::DROP).3.dropped);
    assert_eq!(env.cell(2, 1), K);
    assert_eq!(env.carrying(), None);
    assert_eq!(
        env.image()[3][6],
        E,
        "empty hands: the agent's cell is [1, 0, 0]"
    );
    // Drop onto an open door is refused (MiniGrid: `if not fwd_cell`).
    let mut env = env_at(&door_layout());
    step(&mut env, action::PICKUP);
    step(&mut env, action::RIGHT);
    step(&mut env, action::TOGGLE);
    assert_eq!(step(&mut env, action::DROP).3, DoorKeyInfo::default());
    assert_eq!(env.cell(4, 3), DO);
    assert_eq!(env.carrying(), Some(K));
    // Pickup of a door does nothing.
    step(&mut env, action::LEFT);
    step(&mut env, action::DROP);
    step(&mut env, action::RIGHT);
    assert_eq!(step(&mut env, action::PICKUP).3, DoorKeyInfo::default());
}

#[test]
fn done_counts_a_step_and_truncation_is_step_count_at_least_max_steps() {
    let mut l = door_layout();
    l.max_steps = 3;
    let mut env = env_at(&l);
    assert_eq!(env.spec().max_steps, 3);
    for t in 1..=3u32 {
        let (r, term, trunc, info) = step(&mut env, action::DONE);
        assert_eq!((r, term, info), (0.0, false, DoorKeyInfo::default()));
        assert_eq!(trunc, t == 3, "truncated exactly at t = max_steps");
        assert_eq!(env.step_count(), t);
    }
    assert_eq!(env.step_action(action::DONE), Err(EnvError::EpisodeOver));
    // Reset starts over.
    env.reset_with_layout(&l).expect("valid layout");
    assert_eq!(env.step_count(), 0);
    assert!(!env.is_over());
}

#[test]
fn a_success_on_the_last_step_is_both_terminated_and_truncated() {
    // Box right ahead (north) of the agent; T = 2; toggle at t = 2: reward 1 - 0.5 * 2 / 2 = 0.5.
    let mut l = layout(4, 3, [1, 1], [3, 2], [3, 3], 3);
    l.max_steps = 2;
    let mut env = env_at(&l);
    step(&mut env, action::DONE);
    let (r, term, trunc, info) = step(&mut env, action::TOGGLE);
    assert!(term && trunc && info.toggled_box);
    assert_eq!(r, 0.5);
    // MiniGrid's Box.toggle replaces the box by its contents (nothing).
    assert_eq!(env.cell(3, 2), [1, 0, 0]);
}

#[test]
fn box_reward_is_one_minus_half_t_over_t_max() {
    // Box ahead; toggle at t = 1 with T = 256 and T = 64; at t = 10 after nine `done`s.
    for (t_max, waits) in [(256u32, 0u32), (64, 0), (256, 9), (64, 40)] {
        let mut l = layout(4, 3, [1, 1], [3, 2], [3, 3], 3);
        l.max_steps = t_max;
        let mut env = env_at(&l);
        for _ in 0..waits {
            step(&mut env, action::DONE);
        }
        let (r, term, trunc, _) = step(&mut env, action::TOGGLE);
        let t = f64::from(waits + 1);
        assert!(term && !trunc);
        assert_eq!(
            r,
            (1.0 - 0.5 * t / f64::from(t_max)) as f32,
            "T {t_max}, t {t}"
        );
    }
}

#[test]
fn the_box_is_in_the_agents_room_one_time_in_five() {
    // 20,000 seeded layouts; binomial sd = sqrt(0.2 * 0.8 / 20000) ~ 0.0028: a 0.02 bound is ~7 sd.
    let config = DoorKeyConfig::default();
    let n = 20_000u64;
    let left = (0..n)
        .filter(|&seed| {
            let l = DoorKeyLayout::generate(seed, &config).expect("valid config");
            assert!(l.in_left_room(l.box_pos) || l.in_right_room(l.box_pos));
            l.in_left_room(l.box_pos)
        })
        .count();
    let p = left as f64 / n as f64;
    assert!(
        (p - 0.2).abs() < 0.02,
        "box in the agent's room in {p} of layouts"
    );
    // The probability is a knob: 1.0 puts every box in the left room, 0.0 none.
    for (prob, want_left) in [(1.0, true), (0.0, false)] {
        let config = DoorKeyConfig {
            box_in_agent_room_prob: prob,
            ..DoorKeyConfig::default()
        };
        for seed in 0..200 {
            let l = DoorKeyLayout::generate(seed, &config).expect("valid config");
            assert_eq!(l.in_left_room(l.box_pos), want_left);
        }
    }
}

#[test]
fn seeded_layouts_follow_minigrids_distribution() {
    // splitIdx uniform on 2..=5, doorIdx uniform on 1..=5, direction uniform on 0..=3, agent and
    // key uniform over the left room's free cells: check each marginal is roughly flat.
    let config = DoorKeyConfig::default();
    let n = 8000u64;
    let mut walls = [0u32; 8];
    let mut doors = [0u32; 8];
    let mut dirs = [0u32; 4];
    for seed in 0..n {
        let l = DoorKeyLayout::generate(seed, &config).expect("valid config");
        walls[l.wall_x as usize] += 1;
        doors[l.door_y as usize] += 1;
        dirs[l.agent_dir as usize] += 1;
        assert!(l.in_left_room(l.agent) && l.in_left_room(l.key) && l.key != l.agent);
    }
    let flat = |counts: &[u32], k: f64| {
        counts
            .iter()
            .all(|&c| (f64::from(c) - n as f64 / k).abs() < 0.1 * n as f64 / k)
    };
    assert!(flat(&walls[2..=5], 4.0), "{walls:?}");
    assert!(flat(&doors[1..=5], 5.0), "{doors:?}");
    assert!(flat(&dirs, 4.0), "{dirs:?}");
    assert_eq!(walls[0] + walls[1] + walls[6] + walls[7], 0);
    assert_eq!(doors[0] + doors[6] + doors[7], 0);
}

#[test]
fn observation_and_state_layouts() {
    let env = env_at(&door_layout());
    let spec = env.spec();
    assert_eq!(
        (
            spec.n_agents,
            spec.observation_dim,
            spec.n_actions,
            spec.state_dim,
            spec.n_subgoals
        ),
        (1, 148, 7, 195, 3)
    );
    let obs = &env.observations()[0];
    let image = env.image();
    for x in 0..7 {
        for y in 0..7 {
            for c in 0..3 {
                assert_eq!(obs[(x * 7 + y) * 3 + c], f32::from(image[x][y][c]));
            }
        }
    }
    assert_eq!(obs[147], 3.0);
    let state = env.state();
    let at = |x: usize, y: usize| {
        [
            state[(x * 8 + y) * 3],
            state[(x * 8 + y) * 3 + 1],
            state[(x * 8 + y) * 3 + 2],
        ]
    };
    assert_eq!(
        at(3, 3),
        [10.0, 0.0, 3.0],
        "the agent as FullyObsWrapper writes it"
    );
    assert_eq!(at(4, 3), [4.0, 4.0, 2.0]);
    assert_eq!(at(3, 2), [5.0, 4.0, 0.0]);
    assert_eq!(at(5, 3), [7.0, 2.0, 0.0]);
    assert_eq!(at(0, 0), [2.0, 5.0, 0.0]);
    assert_eq!(at(1, 1), [1.0, 0.0, 0.0]);
    assert_eq!(&state[192..], &[1.0, 0.0, 0.0], "empty hands");
    assert_eq!(env.action_mask(0), vec![true; 7]);
}

#[test]
fn bad_actions_and_action_counts_are_errors_not_panics() {
    let mut env = env_at(&door_layout());
    let mut r = [0.0];
    let mut i = [DoorKeyInfo::default()];
    assert!(matches!(
        env.step_in_place(&[7], &mut r, &mut i),
        Err(EnvError::InvalidAction { action: 7, .. })
    ));
    assert!(matches!(
        env.step_in_place(&[], &mut r, &mut i),
        Err(EnvError::WrongActionCount {
            expected: 1,
            got: 0
        })
    ));
    assert!(matches!(
        env.step_in_place(&[1, 2], &mut r, &mut i),
        Err(EnvError::WrongActionCount { .. })
    ));
    assert_eq!(env.step_count(), 0, "refused steps do not count");
}

#[test]
fn layout_json_round_trips_and_bad_layouts_are_refused_with_a_reason() {
    let l = door_layout();
    let json = serde_json::to_string(&l).expect("serialises");
    assert_eq!(
        json,
        r#"{"size":8,"wall_x":4,"door_y":3,"key":[3,2],"box":[5,3],"agent":[3,3],"agent_dir":3,"max_steps":256}"#
    );
    let back: DoorKeyLayout = serde_json::from_str(&json).expect("parses");
    assert_eq!(back, l);
    let no_t: DoorKeyLayout = serde_json::from_str(
        r#"{"size":8,"wall_x":4,"door_y":3,"key":[3,2],"box":[5,3],"agent":[3,3],"agent_dir":3}"#,
    )
    .expect("max_steps may be left out");
    assert_eq!(no_t.max_steps, 256);
    let unknown = serde_json::from_str::<DoorKeyLayout>(
        r#"{"size":8,"wall_x":4,"door_y":3,"key":[3,2],"box":[5,3],"agent":[3,3],"agent_dir":3,"goal":[6,6]}"#,
    );
    assert!(unknown
        .expect_err("unknown key")
        .to_string()
        .contains("goal"));

    let config = DoorKeyConfig::default();
    let cases: [(DoorKeyLayout, &str); 10] = [
        (DoorKeyLayout { size: 9, ..l }, "configured size 8"),
        (
            DoorKeyLayout { max_steps: 64, ..l },
            "configured max_steps 256",
        ),
        (DoorKeyLayout { wall_x: 1, ..l }, "wall_x 1"),
        (DoorKeyLayout { wall_x: 6, ..l }, "wall_x 6"),
        (DoorKeyLayout { door_y: 7, ..l }, "door_y 7"),
        (
            DoorKeyLayout { key: [5, 2], ..l },
            "key [5, 2] is not in the left room",
        ),
        (
            DoorKeyLayout { agent: [0, 3], ..l },
            "agent [0, 3] is not in the left room",
        ),
        (
            DoorKeyLayout {
                box_pos: [4, 5],
                ..l
            },
            "box [4, 5] is not inside a room",
        ),
        (
            DoorKeyLayout { key: [3, 3], ..l },
            "key and agent are both at [3, 3]",
        ),
        (DoorKeyLayout { agent_dir: 4, ..l }, "agent_dir 4"),
    ];
    let mut env = env_at(&l);
    for (bad, msg) in cases {
        let err = bad.validate(&config).expect_err(msg).to_string();
        assert!(err.contains(msg), "{err:?} should mention {msg:?}");
        assert!(env.reset_with_layout(&bad).is_err());
    }
    let overlap = DoorKeyLayout {
        box_pos: [3, 2],
        ..l
    };
    assert!(overlap
        .validate(&config)
        .expect_err("box on key")
        .to_string()
        .contains("box and key"));
    let on_agent = DoorKeyLayout {
        box_pos: [3, 3],
        ..l
    };
    assert!(on_agent
        .validate(&config)
        .expect_err("box on agent")
        .to_string()
        .contains("box and agent"));
    // door_y = size - 2 is a valid explicit layout even though the generator never draws it.
    assert!(DoorKeyLayout { door_y: 6, ..l }.validate(&config).is_ok());
}

#[test]
fn bad_configs_are_refused() {
    for bad in [
        DoorKeyConfig {
            size: 4,
            ..DoorKeyConfig::default()
        },
        DoorKeyConfig {
            size: 17,
            ..DoorKeyConfig::default()
        },
        DoorKeyConfig {
            max_steps: 0,
            ..DoorKeyConfig::default()
        },
        DoorKeyConfig {
            box_in_agent_room_prob: 1.5,
            ..DoorKeyConfig::default()
        },
        DoorKeyConfig {
            box_in_agent_room_prob: f64::NAN,
            ..DoorKeyConfig::default()
        },
    ] {
        assert!(
            matches!(DoorKey::new(bad), Err(EnvError::InvalidConfig(_))),
            "{bad:?}"
        );
    }
}

#[test]
fn same_seed_same_trajectory() {
    // A fixed pseudo-random action sequence replayed twice from the same seed gives bit-identical
    // observations, rewards and flags; another seed gives another layout somewhere in 0..50.
    let actions: Vec<u8> = (0..300u32)
        .map(|i| (i.wrapping_mul(2_654_435_761u32) >> 29) as u8 % 7)
        .collect();
    let run = |seed: u64| {
        let mut env = DoorKey::new(DoorKeyConfig::default()).expect("default config");
        let mut out = vec![env.reset(seed)];
        for &a in &actions {
            let res = env.step(&[a]).expect("valid action");
            out.push(res.obs.clone());
            if res.terminated[0] || res.truncated[0] {
                break;
            }
        }
        (out, env.state())
    };
    assert_eq!(run(5), run(5));
    // reset_in_place(seed) starts from exactly the layout `DoorKeyLayout::generate(seed)` prints.
    let mut env = DoorKey::new(DoorKeyConfig::default()).expect("default config");
    for seed in [0, 5, 123_456_789] {
        env.reset_in_place(seed);
        let l = DoorKeyLayout::generate(seed, &DoorKeyConfig::default()).expect("valid config");
        assert_eq!(*env.layout(), l);
        assert_eq!(
            (env.agent_pos(), i32::from(env.direction())),
            (l.agent, l.agent_dir)
        );
    }
    assert!((0..50).any(|s| run(s).0[0] != run(5).0[0]));
}
