#!/usr/bin/env python3
"""Real ROS 2 (rclpy) subscribes to every topic of a live GMAH-ROS graph with the types rosidl
built from msgs/ and the official nav_msgs / visualization_msgs / geometry_msgs wheels, and
checks that what it decoded is what the sim and the other nodes sent.

"What they sent": every node runs with its publication tap on (GMAH_RECORD_DIR, the recording
of `gmah-launch --record`), which keeps the bytes of each sample it published. After the run the
taps are merged into one MCAP file, and each of its samples, decoded by rclpy, must equal the
sample rclpy received live (every sample of every reliable topic; q_tot is best-effort, so the
received ones must be among the sent ones). Independently of our serialisation the decoded
values must also agree with each other: each robot's observation holds its own position as in
/sim/state, actions and commands name their robot, each episode's stats count its states. The
visualization topics decode as their standard types, in frame `map`, and show the last state.

`--measure`: no tap and one rclpy subscriber (on /sim/state) only; prints the graph's steps/s.

Run inside a network namespace (scripts/netns-run), with ROS_DOMAIN_ID set.
"""

import argparse
import json
import math
import pathlib
import subprocess
import sys
import tempfile
import time

import common
import ros2_common as rc
from common import log

import gmah_msgs.msg as gm  # noqa: E402
from geometry_msgs.msg import PoseArray  # noqa: E402
from nav_msgs.msg import OccupancyGrid  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

VIZ_TYPES = {"/sim/map": OccupancyGrid, "/sim/markers": MarkerArray, "/sim/robot_poses": PoseArray}


def subscribe_all(peer, received, only_state=False):
    topics = {"/sim/state": "GridState"} if only_state else rc.TOPICS
    for topic, ty in topics.items():
        if topic == "/sim/episode_stats":
            continue  # last: the sim waits for it before the first step
        q = rc.qos(reliable=topic != "/coordinator/q_tot", depth=5000)
        received[topic] = []
        peer.node.create_subscription(getattr(gm, ty), topic, received[topic].append, q)
    if not only_state:
        for topic, ty in VIZ_TYPES.items():
            received[topic] = []
            peer.node.create_subscription(ty, topic, received[topic].append, rc.qos(transient_local=True, depth=5000))
    received["/sim/episode_stats"] = []
    peer.node.create_subscription(
        gm.EpisodeStats, "/sim/episode_stats", received["/sim/episode_stats"].append, rc.qos(transient_local=True, depth=64)
    )


def tap_samples(bag):
    """topic -> [decoded sample] in publication order, from the merged taps."""
    from mcap.reader import make_reader

    types = {t: getattr(gm, ty) for t, ty in rc.TOPICS.items()}
    out = {}
    with open(bag, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            ty = types.get(channel.topic)
            if ty is not None:
                out.setdefault(channel.topic, []).append(deserialize_message(message.data, ty))
    return out


def check_values(fails, received, sent, episodes):
    # 1. What rclpy decoded equals what was sent, sample by sample.
    for topic in rc.TOPICS:
        got, want = received.get(topic, []), sent.get(topic, [])
        if topic == "/coordinator/q_tot":
            key = lambda m: (m.episode, m.step)  # noqa: E731
            by_key = {key(m): m for m in want}
            fails.check(
                got and all(by_key.get(key(m)) == m for m in got),
                f"{topic}: all {len(got)} samples rclpy received (best-effort) equal what the coordinator sent ({len(want)})",
            )
            continue
        same = len(got) == len(want) and all(a == b for a, b in zip(got, want))
        first_diff = next((i for i, (a, b) in enumerate(zip(got, want)) if a != b), None)
        fails.check(
            same and len(got) > 0,
            f"{topic}: rclpy decoded {len(got)} samples, equal to the {len(want)} sent"
            + ("" if same else f" (first difference at {first_diff})"),
        )
    # 2. The decoded values agree with each other.
    states = {(s.episode, s.step): s for s in received["/sim/state"]}
    bad = []
    for i in range(rc.N_ROBOTS):
        for o in received[f"/robot_{i}/observation"]:
            s = states.get((o.episode, o.step))
            if s is None or o.agent_id != i or len(o.obs) != 58:
                bad.append((i, o.episode, o.step, "no state / wrong id / length"))
            elif (o.obs[0], o.obs[1], o.obs[2], o.obs[3]) != (s.agent_rows[i], s.agent_cols[i], s.agent_loads[i], s.agent_dirs[i]):
                bad.append((i, o.episode, o.step, list(o.obs[:4])))
    fails.check(not bad, f"every observation holds its robot's row, col, load and heading as /sim/state has them {bad[:3]}")
    fails.check(
        all(a.agent_id == i and 0 <= a.action <= 5 for i in range(rc.N_ROBOTS) for a in received[f"/robot_{i}/action"])
        and all(c.agent_id == i and c.subgoal < 4 for i in range(rc.N_ROBOTS) for c in received[f"/robot_{i}/subgoal"]),
        "every action and command names its own robot, with an action in 0..=5 and a subgoal in 0..=3",
    )
    agents_in_cells = all(
        s.cells[r * 10 + c] == 1 for s in states.values() for r, c in zip(s.agent_rows, s.agent_cols)
    )
    fails.check(agents_in_cells and all(len(s.cells) == 100 for s in states.values()),
                "each state's 100 cells put an agent (code 1) where its rows and cols say")
    stats = received["/sim/episode_stats"]
    fails.check(len(stats) == episodes, f"{episodes} episode stats decoded (got {len(stats)})")
    for st in stats:
        steps = max((s.step for s in states.values() if s.episode == st.episode), default=-1)
        fails.check(
            st.steps == steps and len(st.agent_returns) == rc.N_ROBOTS
            and abs(st.team_return - sum(st.agent_returns)) < 1e-3,
            f"episode {st.episode}: stats say {st.steps} steps (last state step {steps}), team return {st.team_return:.3f} = sum of agents'",
        )


def check_viz(fails, received):
    maps = received["/sim/map"]
    ok = bool(maps)
    if ok:
        m = maps[-1]
        station = sum(1 for v in m.data if v == 30)
        log(f"/sim/map: {m.info.width}x{m.info.height} @ {m.info.resolution} m, frame {m.header.frame_id}, {station} station cells")
        ok = (m.header.frame_id == "map" and m.info.width == 10 and m.info.height == 10 and station == 8
              and m.header.stamp.sec > 0)
    fails.check(ok, f"nav_msgs/OccupancyGrid on /sim/map: 10 x 10, frame map, stamped, 8 station cells ({len(maps)} received)")
    poses, markers = received["/sim/robot_poses"], received["/sim/markers"]
    last_state = received["/sim/state"][-1] if received["/sim/state"] else None
    ok = bool(poses) and last_state is not None and len(poses[-1].poses) == rc.N_ROBOTS
    if ok:
        for i, p in enumerate(poses[-1].poses):
            want = (last_state.agent_cols[i] + 0.5, 10 - last_state.agent_rows[i] - 0.5)
            yaw = 2 * math.atan2(p.orientation.z, p.orientation.w)
            want_yaw = [0.0, -math.pi / 2, math.pi, math.pi / 2][last_state.agent_dirs[i]]
            dyaw = abs((yaw - want_yaw + math.pi) % (2 * math.pi) - math.pi)
            ok = ok and abs(p.position.x - want[0]) < 1e-9 and abs(p.position.y - want[1]) < 1e-9 and dyaw < 1e-9
    fails.check(ok and poses[-1].header.frame_id == "map",
                f"geometry_msgs/PoseArray on /sim/robot_poses: the last one has each robot where the last state puts it, facing its heading ({len(poses)} received)")
    ok = bool(markers) and last_state is not None
    if ok:
        mk = markers[-1].markers
        by_ns = {}
        for m in mk[1:]:
            by_ns.setdefault(m.ns, []).append(m)
        trash_cells = sum(1 for c in last_state.cells if c in (2, 3))
        labels = [m.text for m in by_ns.get("robot_labels", [])]
        log(f"/sim/markers (last): {[(ns, len(v)) for ns, v in sorted(by_ns.items())]}, labels {labels}")
        ok = (mk[0].action == 3 and len(by_ns.get("robots", [])) == rc.N_ROBOTS
              and len(by_ns.get("small_trash", [])) + len(by_ns.get("big_trash", [])) == trash_cells
              and all(f"robot_{i} load {last_state.agent_loads[i]}:" in labels[i] for i in range(rc.N_ROBOTS)))
    fails.check(ok, f"visualization_msgs/MarkerArray on /sim/markers: robots, loads and trash as in the last state ({len(markers)} received)")
    fails.check(any("Trash" in m.text for ma in markers for m in ma.markers),
                "the markers name robots' subgoals (FindTrash, PickupSTrash, ...)")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--measure", action="store_true", help="no tap, one subscriber: print steps/s")
    ap.add_argument("--logdir", default=None)
    args = ap.parse_args()
    logdir = pathlib.Path(args.logdir or tempfile.mkdtemp(prefix="ros2-sub-"))
    fails = common.Failures()
    graph = common.Graph(logdir)
    parts = logdir / "tap"
    if not args.measure:
        graph.env["GMAH_RECORD_DIR"] = str(parts)
    peer = None
    received = {}
    try:
        graph.default(args.episodes, seed=1, sim_params=["-p", "wait_for_stats_subscriber:=true"])
        time.sleep(1.0)  # rclpy joins the running graph (see ros2_graph.py)
        peer = rc.Peer("rclpy_subscriber")
        subscribe_all(peer, received, only_state=args.measure)
        done = peer.spin_until(lambda: not graph.alive("sim"), 120, "the sim to finish")
        peer.spin_for(1.0)  # the last samples
        sim_code = graph.wait("sim", timeout=10) if done else None
    finally:
        graph.stop()
        if peer is not None:
            peer.close()
    fails.check(sim_code == 0, "the sim ran its episodes and exited 0")
    stats = received["/sim/episode_stats"]
    steps = sum(s.steps for s in stats)
    wall = sum(s.wall_time_s for s in stats)
    rate = steps / wall if wall > 0 else 0.0
    log(f"steps/s with one rclpy subscriber{' (on /sim/state)' if args.measure else 's on every topic, taps on'}: "
        f"{rate:.0f} ({steps} steps in {wall:.2f} s of episode wall time, {len(stats)} episodes)")
    print(json.dumps({"steps": steps, "wall_time_s": wall, "steps_per_s": rate, "episodes": len(stats),
                      "measure": args.measure}))
    if not args.measure:
        bag = logdir / "taps.mcap"
        p = subprocess.run([str(common.BIN / "gmah-record"), "merge", str(parts), "-o", str(bag)], capture_output=True, text=True)
        if fails.check(p.returncode == 0, f"gmah-record merge of the taps ({p.stderr.strip()[-300:]})"):
            check_values(fails, received, tap_samples(bag), args.episodes)
        check_viz(fails, received)
    else:
        fails.check(len(received["/sim/state"]) == steps + len(stats), f"rclpy got every state ({len(received['/sim/state'])})")
    code = fails.finish()
    if code:
        graph.dump_logs()
    return code


if __name__ == "__main__":
    sys.exit(main())
