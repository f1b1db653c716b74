#!/usr/bin/env python3
"""gmah-record records a live graph to MCAP; the independent Python `mcap` reader and the
`mcap-ros2-support` decoder (which decodes CDR from the `ros2msg` schema text alone) read it back.

Checks the file is what rosbag2 would write (profile `ros2`; per channel: ROS topic name, `cdr`
encoding, schema `gmah_msgs/msg/<Type>` in `ros2msg` equal to our .msg file, `offered_qos_profiles`
metadata), the message counts per topic against the recorded episode stats (steps + 1 states and
observations per robot, one status, command and action per robot per acting step), and the
contents (every message decodes; step sequences are complete; each robot's rewards sum to its
return in the stats; the stats equal what the sim logged). Then renders the recording with
`gmah-record render` (GIF, PNG frames, heatmap) and checks the files.

Both ways of recording run at once: the wire recorder (`gmah-record record`, a DDS participant)
and the nodes' publication taps (GMAH_RECORD_DIR, merged by `gmah-record merge`, which is what
`gmah-launch --record` does). Each file gets every check, and per topic the two must hold the
same sample bytes in the same order: the tap records exactly what went on the wire.

Run inside a network namespace (scripts/netns-run), with ROS_DOMAIN_ID set.
"""

import argparse
import json
import math
import re
import struct
import subprocess
import sys
import tempfile
import time
from collections import Counter, defaultdict

import common
from common import ROOT, log

ROBOTS = 3


def check_bag(fails, graph, label, bag, episodes):
    """Every check of one recording; returns its episode stats and the raw samples per topic."""

    def check(ok, what):
        fails.check(ok, f"[{label}] {what}")

    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(bag, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        summary = reader.get_summary()
        decoded = defaultdict(list)
        raw = defaultdict(list)
        undecodable = 0
        try:
            for schema, channel, message, msg in reader.iter_decoded_messages():
                decoded[channel.topic].append(msg)
                raw[channel.topic].append(bytes(message.data))
        except Exception as e:  # noqa: BLE001 - any decoding failure fails the check below
            undecodable += 1
            log(f"decoding failed: {e}")

    check(header.profile == "ros2", f"MCAP profile is ros2 (got {header.profile!r})")
    check(summary is not None, "the file has a summary section (the recorder finished it)")
    channels = list(summary.channels.values())
    schemas = summary.schemas
    want_topics = {"/sim/state", "/sim/episode_stats", "/coordinator/q_tot"}
    for i in range(ROBOTS):
        want_topics |= {f"/robot_{i}/{leaf}" for leaf in ("observation", "action", "subgoal_status", "subgoal")}
    # The sim's standard visualization topics are in both recordings, with rosbag2 schemas of
    # their standard types.
    viz = {"/sim/map": "nav_msgs/msg/OccupancyGrid", "/sim/markers": "visualization_msgs/msg/MarkerArray",
           "/sim/robot_poses": "geometry_msgs/msg/PoseArray"}
    want_topics |= set(viz)
    for c in channels:
        if c.topic in viz:
            s = schemas[c.schema_id]
            check(s.name == viz[c.topic] and s.encoding == "ros2msg" and "\nMSG: " in s.data.decode(),
                  f"{label}: {c.topic}: schema {s.name} (ros2msg with its dependencies)")
    n_viz = {t: len(decoded.get(t, [])) for t in viz}
    # The tap has every sample; the wire recorder reads markers and poses best effort (as every
    # topic but the map), so only the tap's counts must agree exactly.
    same = n_viz["/sim/robot_poses"] == n_viz["/sim/markers"] if label == "tap" else n_viz["/sim/robot_poses"] > 0
    check(n_viz["/sim/markers"] > 0 and same and n_viz["/sim/map"] == episodes,
          f"{label}: visualization samples decoded by mcap-ros2-support {n_viz}")
    for t in viz:
        decoded.pop(t, None)
        raw.pop(t, None)
    check({c.topic for c in channels} == want_topics,
          f"one channel per graph topic ({sorted(c.topic for c in channels)})")
    channels = [c for c in channels if c.topic not in viz]
    for c in channels:
        s = schemas[c.schema_id]
        ty = s.name.split("/")[-1]
        msg_file = ROOT / "msgs" / "msg" / f"{ty}.msg"
        ok = (
            c.message_encoding == "cdr"
            and s.encoding == "ros2msg"
            and s.name.startswith("gmah_msgs/msg/")
            and msg_file.exists()
            and s.data.decode().strip() == msg_file.read_text().strip()
            and re.search(r"^- history: \d+\n  depth: \d+\n  reliability: [12]\n  durability: [12]\n", c.metadata.get("offered_qos_profiles", ""), re.M)
        )
        check(bool(ok), f"{c.topic}: cdr, schema {s.name} (ros2msg = {ty}.msg), offered_qos_profiles")
    qos = {c.topic: c.metadata.get("offered_qos_profiles", "") for c in channels}
    check("reliability: 2" in qos.get("/coordinator/q_tot", ""), "q_tot offered best effort (reliability 2)")
    check("durability: 1" in qos.get("/sim/episode_stats", ""), "episode stats offered transient local (durability 1)")
    check(undecodable == 0, "mcap-ros2-support decodes every message from the schema text")

    stats = decoded["/sim/episode_stats"]
    check([s.episode for s in stats] == list(range(episodes)), f"episode stats of episodes 0..{episodes - 1}")
    steps = sum(s.steps for s in stats)
    counts = {t: len(v) for t, v in decoded.items()}
    check(counts.get("/sim/state") == steps + len(stats), f"/sim/state: {counts.get('/sim/state')} = steps + 1 per episode ({steps + len(stats)})")
    for i in range(ROBOTS):
        timeouts = sum(s.action_timeouts[i] for s in stats)
        check(counts.get(f"/robot_{i}/observation") == steps + len(stats), f"/robot_{i}/observation: steps + 1 per episode")
        check(counts.get(f"/robot_{i}/subgoal_status") == steps, f"/robot_{i}/subgoal_status: one per acting step ({counts.get(f'/robot_{i}/subgoal_status')} of {steps})")
        # A step whose action timed out (the machine overloaded) may also miss its command: the
        # sim moved on before the coordinator answered that step's status.
        commands = counts.get(f"/robot_{i}/subgoal", 0)
        check(steps - timeouts <= commands <= steps,
              f"/robot_{i}/subgoal: one command per acting step ({commands} of {steps}, {timeouts} action timeouts)")
        check(counts.get(f"/robot_{i}/action") == steps - timeouts, f"/robot_{i}/action: one per step without a timeout ({counts.get(f'/robot_{i}/action')} = {steps} - {timeouts})")
        check(all(o.agent_id == i and len(o.obs) == 58 for o in decoded[f"/robot_{i}/observation"]), f"/robot_{i}/observation: agent id {i}, 58 values")
        check(all(a.agent_id == i and 0 <= a.action < 6 for a in decoded[f"/robot_{i}/action"]), f"/robot_{i}/action: agent id {i}, actions in 0..6")
    # Best effort on loopback: losses are possible in principle but none are expected here.
    check(counts.get("/coordinator/q_tot", 0) >= 0.9 * steps, f"/coordinator/q_tot: {counts.get('/coordinator/q_tot')} of {steps}")

    per_episode = defaultdict(list)
    for s in decoded["/sim/state"]:
        per_episode[s.episode].append(s.step)
    for st in stats:
        check(per_episode[st.episode] == list(range(st.steps + 1)), f"episode {st.episode}: states of steps 0..={st.steps} in order")
        for i in range(ROBOTS):
            rewards = [o.reward for o in decoded[f"/robot_{i}/observation"] if o.episode == st.episode]
            check(math.isclose(sum(rewards), st.agent_returns[i], abs_tol=1e-3),
                        f"episode {st.episode} robot {i}: rewards sum to the recorded return {st.agent_returns[i]:.3f}")
    sim_log = graph.log_text("sim")
    for st in stats:
        m = re.search(rf"episode {st.episode} \(seed \d+\): (\d+) steps, team return (-?[0-9.]+), delivered (\d+)/(\d+)", sim_log)
        check(
            m is not None and int(m[1]) == st.steps and abs(float(m[2]) - st.team_return) < 5e-3 and int(m[3]) == st.trash_delivered,
            f"episode {st.episode}: recorded stats equal the sim's log ({m.group(0) if m else 'no log line'})",
        )

    # gmah-record info agrees with the independent reader.
    p = subprocess.run([str(common.BIN / "gmah-record"), "info", bag, "--json"], capture_output=True, text=True)
    try:
        info = json.loads(p.stdout)
        ours = {t["topic"]: t["count"] for t in info["topics"]}
    except (ValueError, KeyError):
        ours = {}
    ours_graph = {t: n for t, n in ours.items() if t not in viz}
    check(ours_graph == counts and all(ours.get(t) for t in viz),
          "`gmah-record info` counts equal the mcap reader's")

    return stats, raw


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--logdir", default=None)
    args = ap.parse_args()
    logdir = args.logdir or tempfile.mkdtemp(prefix="interop-mcap-")
    fails = common.Failures()
    bag = f"{logdir}/run.mcap"
    tap_bag, parts = f"{logdir}/tap.mcap", f"{logdir}/parts"

    graph = common.Graph(logdir)
    graph.env["GMAH_RECORD_DIR"] = parts
    try:
        graph.start("recorder", "gmah-record", extra_args=["record", "-o", bag, "--episodes", str(args.episodes), "--json"])
        time.sleep(0.5)
        graph.default(args.episodes)
        sim_code = graph.wait("sim", timeout=120)
        rec_code = graph.wait("recorder", timeout=20)
    finally:
        graph.stop()
    fails.check(sim_code == 0, "the sim finished its episodes")
    fails.check(rec_code == 0, "gmah-record finished and exited 0")
    summary_line = next((l for l in reversed(graph.log_text("recorder").splitlines()) if l.startswith("{")), "{}")
    try:
        rec_summary = json.loads(summary_line)
    except ValueError:
        rec_summary = {}
    fails.check(rec_summary.get("lost") == {}, f"gmah-record lost no sample (sequence gaps: {rec_summary.get('lost')})")
    p = subprocess.run([str(common.BIN / "gmah-record"), "merge", parts, "-o", tap_bag, "--json"], capture_output=True, text=True)
    try:
        merge = json.loads(p.stdout)
    except ValueError:
        merge = {}
    fails.check(p.returncode == 0 and merge.get("parts") == 2 + ROBOTS and merge.get("truncated_parts") == [],
                f"gmah-record merge: {merge.get('parts')} parts (one per node), none cut off ({p.stderr.strip()[-300:]})")

    stats, raw = None, {}
    for label, path in (("wire", bag), ("tap", tap_bag)):
        stats, raw[label] = check_bag(fails, graph, label, path, args.episodes)
    for topic in sorted(set(raw["wire"]) | set(raw["tap"])):
        fails.check(raw["wire"].get(topic) == raw["tap"].get(topic),
                    f"{topic}: the tap holds the same {len(raw['tap'].get(topic, []))} samples, byte for byte, as the wire recording")

    # Rendering.
    gif, heat, frames = f"{logdir}/ep.gif", f"{logdir}/heat.png", f"{logdir}/frames"
    p = subprocess.run(
        [str(common.BIN / "gmah-record"), "render", "--from", bag, "--episode", "1", "--gif", gif, "--png-dir", frames, "--heatmap", heat],
        capture_output=True, text=True,
    )
    fails.check(p.returncode == 0, f"gmah-record render exits 0 ({p.stderr.strip()[-300:]})")
    try:
        gif_bytes = open(gif, "rb").read()
        # Image descriptors (0x2C after a graphic control extension) count the frames.
        n_frames = gif_bytes.count(b"\x21\xf9\x04")
        png = open(heat, "rb").read(32)
        w, h = struct.unpack(">II", png[16:24])
        pngs = sorted(p for p in __import__("os").listdir(frames) if p.endswith(".png"))
    except OSError as e:
        fails.check(False, f"reading the rendered files: {e}")
        gif_bytes, n_frames, w, h, pngs = b"", 0, 0, 0, []
    ep1 = next((s for s in stats if s.episode == 1), None)
    want_frames = ep1.steps + 1 if ep1 else -1
    fails.check(gif_bytes[:6] == b"GIF89a" and n_frames == want_frames, f"GIF of episode 1 has {n_frames} frames (steps + 1 = {want_frames})")
    fails.check(len(pngs) == want_frames and pngs[0] == "frame_0001_0000.png", f"{len(pngs)} PNG frames of episode 1")
    fails.check((w, h) == (3 * 10 * 32 + 2 * 16, 10 * 32), f"heatmap: 3 robot panels of 10 x 10 cells ({w} x {h})")
    return fails.finish(graph)


if __name__ == "__main__":
    sys.exit(main())
