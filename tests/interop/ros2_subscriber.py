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
    types.update(VIZ_TYPES)
    out, schemas = {}, {}
    with open(bag, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            ty = types.get(channel.topic)
            schemas[channel.topic] = (schema.name, schema.encoding, schema.data.decode())
            if ty is not None:
                out.setdefault(channel.topic, []).append(deserialize_message(message.data, ty))
    return out, schemas


def check_values(fails, received, sent, episodes):
    # 1. What rclpy decoded equals what was sent, sample by sample (matched by stamp). A
    # Python subscriber is slower than the graph (~16 samples a step at ~1000 steps/s), and our
    # writers keep the last 64 samples (SPEC 4.4), so it may miss some: the count is printed.
    for topic in rc.TOPICS:
        got, want = received.get(topic, []), sent.get(topic, [])
        stamp = lambda m: (m.episode, getattr(m, "step", 0))  # noqa: E731  (stats: one per episode)
        by_key = {stamp(m): m for m in want}
        keys = [stamp(m) for m in got]
        equal = sum(1 for m in got if by_key.get(stamp(m)) == m)
        fails.check(
            len(got) > 0 and equal == len(got) and keys == sorted(set(keys)),
            f"{topic}: all {len(got)} samples rclpy decoded equal the ones sent with the same stamp, in order "
            f"({len(want)} sent)",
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
    sent_states = sent.get("/sim/state", [])
    for st in stats:
        steps = max((s.step for s in sent_states if s.episode == st.episode), default=-1)
        fails.check(
            st.steps == steps and len(st.agent_returns) == rc.N_ROBOTS
            and abs(st.team_return - sum(st.agent_returns)) < 1e-3,
            f"episode {st.episode}: stats say {st.steps} steps (last state step {steps}), team return {st.team_return:.3f} = sum of agents'",
        )


def check_viz(fails, received, sent):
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
    states = sent.get("/sim/state", [])
    yaws = [0.0, -math.pi / 2, math.pi, math.pi / 2]
    placed = {tuple(zip(s.agent_rows, s.agent_cols, s.agent_dirs)) for s in states}

    def robots_of(pose_array):
        out = []
        for p in pose_array.poses:
            yaw = 2 * math.atan2(p.orientation.z, p.orientation.w)
            d = min(range(4), key=lambda k: abs((yaw - yaws[k] + math.pi) % (2 * math.pi) - math.pi))
            out.append((round(10 - p.position.y - 0.5), round(p.position.x - 0.5), d))
        return tuple(out)

    unmatched = [robots_of(p) for p in poses if robots_of(p) not in placed]
    fails.check(
        poses and not unmatched and all(p.header.frame_id == "map" and len(p.poses) == rc.N_ROBOTS for p in poses),
        f"geometry_msgs/PoseArray on /sim/robot_poses: each of {len(poses)} puts the robots (cell and heading) as a sent state does {unmatched[:2]}",
    )
    pictures = {
        (tuple(zip(s.agent_rows, s.agent_cols, s.agent_loads)),
         tuple(sorted((i, c) for i, c in enumerate(s.cells) if c in (2, 3))))
        for s in states
    }

    def picture_of(ma):
        robots = sorted((m for m in ma.markers if m.ns == "robots"), key=lambda m: m.id)
        labels = sorted((m for m in ma.markers if m.ns == "robot_labels"), key=lambda m: m.id)
        loads = [int(m.text.split(" load ")[1].split(":")[0]) for m in labels]
        rob = tuple((round(10 - m.pose.position.y - 0.5), round(m.pose.position.x - 0.5), l) for m, l in zip(robots, loads))
        trash = tuple(sorted((m.id, 2 if m.ns == "small_trash" else 3) for m in ma.markers if m.ns.endswith("_trash")))
        return rob, trash

    bad = [i for i, ma in enumerate(markers) if ma.markers[0].action != 3 or picture_of(ma) not in pictures]
    fails.check(markers and not bad,
                f"visualization_msgs/MarkerArray on /sim/markers: each of {len(markers)} shows robots, loads and trash as a sent state does (bad: {bad[:3]})")
    fails.check(any("Trash" in m.text for ma in markers for m in ma.markers),
                "the markers name robots' subgoals (FindTrash, PickupSTrash, ...)")


def check_recorded_viz(fails, received, sent, schemas):
    """The visualization topics are in the recording too, with rosbag2's ros2msg schemas, and
    what rclpy received live is what was recorded (in order)."""
    want = {"/sim/map": ("nav_msgs/msg/OccupancyGrid", "MSG: geometry_msgs/Pose"),
            "/sim/markers": ("visualization_msgs/msg/MarkerArray", "MSG: visualization_msgs/Marker"),
            "/sim/robot_poses": ("geometry_msgs/msg/PoseArray", "MSG: geometry_msgs/Quaternion")}
    for topic, (ty, dep) in want.items():
        name, encoding, text = schemas.get(topic, ("", "", ""))
        recorded = sent.get(topic, [])
        i = 0
        matched = 0
        for m in received[topic]:
            while i < len(recorded) and recorded[i] != m:
                i += 1
            if i < len(recorded):
                matched += 1
                i += 1
        fails.check(
            name == ty and encoding == "ros2msg" and dep in text and recorded and matched == len(received[topic]),
            f"{topic} recorded as {name} ({encoding}, {len(recorded)} samples); the {len(received[topic])} rclpy received are among them, in order ({matched})",
        )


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
        # The sim lingers, so rclpy (slower than the graph) gets the last samples before it goes.
        graph.default(args.episodes, seed=1,
                      sim_params=["-p", "wait_for_stats_subscriber:=true", "-p", "linger_ms:=3000"])
        time.sleep(1.0)  # rclpy joins the running graph (see ros2_graph.py)
        peer = rc.Peer("rclpy_subscriber")
        subscribe_all(peer, received, only_state=args.measure)
        done = peer.spin_until(lambda: not graph.alive("sim"), 120, "the sim to finish")
        total = lambda: sum(len(v) for v in received.values())  # noqa: E731
        last = -1
        while total() != last:  # until nothing more arrives for a second
            last = total()
            peer.spin_for(1.0)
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
    log(f"steps/s with {'one rclpy subscriber (on /sim/state)' if args.measure else 'rclpy subscribers on every topic, taps on'}: "
        f"{rate:.0f} ({steps} steps in {wall:.2f} s of episode wall time, {len(stats)} episodes)")
    print(json.dumps({"steps": steps, "wall_time_s": wall, "steps_per_s": rate, "episodes": len(stats),
                      "measure": args.measure}))
    if not args.measure:
        bag = logdir / "taps.mcap"
        p = subprocess.run([str(common.BIN / "gmah-record"), "merge", str(parts), "-o", str(bag)], capture_output=True, text=True)
        sent, schemas = tap_samples(bag) if p.returncode == 0 else ({}, {})
        if fails.check(p.returncode == 0, f"gmah-record merge of the taps ({p.stderr.strip()[-300:]})"):
            check_values(fails, received, sent, args.episodes)
            check_viz(fails, received, sent)
            check_recorded_viz(fails, received, sent, schemas)
    else:
        fails.check(len(received["/sim/state"]) == steps + len(stats), f"rclpy got every state ({len(received['/sim/state'])})")
    return fails.finish(graph)


if __name__ == "__main__":
    sys.exit(main())
