#!/usr/bin/env python3
"""Inspecting a live GMAH-ROS graph with tools on both sides.

Part A, Cyclone's tools on our graph: `cyclonedds ls` lists the participants (sim, coordinator,
three robots) and every topic of the graph under its DDS name `rt/...` with the ROS 2 DDS type
name `gmah_msgs::msg::dds_::<Type>_`; `cyclonedds ps` lists the participants too.

Part B, our gmah-topic on a graph that includes a Cyclone peer (a reader on rt/sim/state and a
writer publishing SubgoalStatus on rt/cyclone/status at a steady rate): `list -t` shows ROS names
and types; `info -v` counts publishers and subscriptions (the Cyclone reader included, unnamed as
`ros2 topic info` leaves non-ROS peers) with node names and QoS; `echo --once --json` decodes
what Cyclone sent; `echo --once` prints YAML in field order; `hz` reports the Cyclone rate.

Run inside a network namespace (scripts/netns-run), with ROS_DOMAIN_ID set.
"""

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time

import common
from common import log

common.cyclone_env()

from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402

TYPES = {
    "/sim/state": "GridState",
    "/sim/episode_stats": "EpisodeStats",
    "/coordinator/q_tot": "JointGoalValue",
}
for _i in range(3):
    TYPES[f"/robot_{_i}/observation"] = "Observation"
    TYPES[f"/robot_{_i}/action"] = "Action"
    TYPES[f"/robot_{_i}/subgoal_status"] = "SubgoalStatus"
    TYPES[f"/robot_{_i}/subgoal"] = "SubgoalCommand"

RATE_HZ = 20.0


def run(cmd, timeout=30):
    env = dict(os.environ, COLUMNS="250", RUST_LOG="error,rustdds=off")
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    return p.returncode, p.stdout, p.stderr


def cyclone_tools(fails):
    py_bin = os.path.dirname(sys.executable)
    cyclonedds = os.path.join(py_bin, "cyclonedds")
    code, out, err = run([cyclonedds, "ls", "-i", str(common.DOMAIN), "-r", "3s", "--suppress-progress-bar", "--color", "none"], 60)
    fails.check(code == 0, f"`cyclonedds ls` exits 0 ({err.strip()[-200:]})")
    participants = set(re.findall(r"Participant ([0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12})", out))
    fails.check(len(participants) >= 5, f"`cyclonedds ls` lists {len(participants)} participants (sim, coordinator, 3 robots)")
    # Each topic box: a header line with the DDS topic name, then `Typename | <type>`.
    listed = {}
    current = None
    for line in out.splitlines():
        m = re.search(r"─ (rt/[A-Za-z0-9_/]+) ─", line)
        if m:
            current = m.group(1)
            continue
        m = re.search(r"Typename\s*│\s*(\S+)", line)
        if m and current:
            listed.setdefault(current, set()).add(m.group(1))
            current = None
    for topic, ty in TYPES.items():
        dds = "rt" + topic
        want = f"gmah_msgs::msg::dds_::{ty}_"
        fails.check(want in listed.get(dds, set()), f"`cyclonedds ls` lists {dds} as {want} (got {sorted(listed.get(dds, []))})")
    code, out, err = run([cyclonedds, "ps", "-i", str(common.DOMAIN), "-r", "3s", "--suppress-progress-bar", "--color", "none"], 60)
    ps_participants = set(re.findall(r"[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}", out))
    fails.check(
        code == 0 and len(participants & ps_participants) >= 5,
        f"`cyclonedds ps` lists the participants: {len(participants & ps_participants)} of the {len(participants)} `ls` found",
    )
    if len(participants & ps_participants) < 5:
        print(out)
    fails.check("rt/sim/state" in out and "rt/robot_0/action" in out, "`cyclonedds ps` lists our rt/ topics")


def gmah_topic_checks(fails, T):
    tool = str(common.BIN / "gmah-topic")
    code, out, err = run([tool, "list", "-t"])
    fails.check(code == 0, f"`gmah-topic list -t` exits 0 ({err.strip()[-200:]})")
    lines = set(out.splitlines())
    for topic, ty in TYPES.items():
        fails.check(f"{topic} [gmah_msgs/msg/{ty}]" in lines, f"`gmah-topic list -t` shows `{topic} [gmah_msgs/msg/{ty}]`")
    fails.check("/cyclone/status [gmah_msgs/msg/SubgoalStatus]" in lines, "`gmah-topic list -t` shows the Cyclone peer's topic")
    fails.check(not any(l.startswith("rt/") or "dds_" in l for l in lines), "`gmah-topic list` hides DDS names")

    code, out, err = run([tool, "info", "/sim/state", "-v"])
    fails.check(code == 0, "`gmah-topic info /sim/state -v` exits 0")
    fails.check("Type: gmah_msgs/msg/GridState" in out, "info: type in ROS form")
    fails.check("Publisher count: 1" in out, "info: one publisher of /sim/state (the sim)")
    fails.check("Subscription count: 2" in out, "info: two subscriptions of /sim/state (the coordinator and the Cyclone reader)")
    fails.check("Node name: sim" in out and "Node name: coordinator" in out, "info -v: endpoints named by their ROS nodes")
    fails.check("Node name: _NODE_NAME_UNKNOWN_" in out, "info -v: the Cyclone reader is a non-ROS endpoint")
    fails.check("Reliability: RELIABLE" in out and "Durability: VOLATILE" in out, "info -v: QoS of the lockstep topic")
    code, out, err = run([tool, "info", "/coordinator/q_tot", "-v"])
    fails.check("Reliability: BEST_EFFORT" in out, "info -v: /coordinator/q_tot is best effort")
    code, out, err = run([tool, "info", "/sim/episode_stats", "-v"])
    fails.check("Durability: TRANSIENT_LOCAL" in out, "info -v: /sim/episode_stats is transient local")
    code, out, err = run([tool, "info", "/no/such/topic", "--spin-time", "0.5"])
    fails.check(code != 0 and "Unknown topic" in err, "info on an unknown topic fails with a clear error")

    code, out, err = run([tool, "echo", "/cyclone/status", "--once", "--json"])
    fails.check(code == 0, f"`gmah-topic echo --once --json` exits 0 ({err.strip()[-200:]})")
    try:
        got = json.loads(out.strip().splitlines()[0])
    except (ValueError, IndexError):
        got = {}
    fails.check(
        got.get("episode") == 7 and got.get("agent_id") == 2 and got.get("subgoal") == 3 and got.get("achieved") is True
        and got.get("steps_active") == got.get("step", -1) * 2,
        f"echo decodes the Cyclone sample: {got}",
    )
    code, out, err = run([tool, "echo", "/robot_0/action", "--once"])
    keys = [l.split(":")[0] for l in out.splitlines() if ":" in l]
    fails.check(code == 0 and keys == ["episode", "step", "agent_id", "action"] and out.rstrip().endswith("---"),
                f"echo prints a YAML document in .msg field order ({keys})")

    code, out, err = run([tool, "hz", "/cyclone/status", "--duration", "3.5", "--json"])
    reports = []
    for l in out.splitlines():
        try:
            reports.append(json.loads(l))
        except ValueError:
            pass
    last = reports[-1] if reports else {}
    rate = last.get("rate_hz", 0)
    fails.check(code == 0 and len(reports) >= 3, f"hz reports once a second ({len(reports)} reports)")
    fails.check(0.5 * RATE_HZ < rate < 1.5 * RATE_HZ, f"hz measures the Cyclone writer's ~{RATE_HZ:.0f} Hz: {rate:.2f} Hz")
    fails.check(
        last.get("min_s", 1) <= 1 / max(rate, 1e-9) <= last.get("max_s", 0) and last.get("std_dev_s", -1) >= 0 and last.get("window", 0) >= 10,
        f"hz: min <= mean period <= max, std dev and window ({last})",
    )
    code, out, err = run([tool, "hz", "/cyclone/status", "--duration", "1.5"])
    fails.check(re.search(r"average rate: [0-9.]+\n\tmin: [0-9.]+s max: [0-9.]+s std dev: [0-9.]+s window: \d+", out) is not None,
                "hz prints ros2 topic hz's text format")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--logdir", default=None)
    args = ap.parse_args()
    logdir = args.logdir or tempfile.mkdtemp(prefix="interop-inspect-")
    fails = common.Failures()
    T = common.types()

    dp = DomainParticipant(common.DOMAIN)
    state_reader = DataReader(dp, Topic(dp, "rt/sim/state", T["GridState"]), qos=common.xcdr1_qos())
    status_writer = DataWriter(dp, Topic(dp, "rt/cyclone/status", T["SubgoalStatus"]), qos=common.xcdr1_qos())
    stop = threading.Event()

    def publish():
        step = 0
        while not stop.is_set():
            status_writer.write(T["SubgoalStatus"](episode=7, step=step, agent_id=2, subgoal=3, achieved=True, steps_active=2 * step))
            step += 1
            # Drain the reader so the sim's reliable writer never waits on it.
            state_reader.take(N=256)
            stop.wait(1.0 / RATE_HZ)

    publisher = threading.Thread(target=publish, daemon=True)
    graph = common.Graph(logdir)
    try:
        graph.default(0)
        publisher.start()
        time.sleep(2.0)
        cyclone_tools(fails)
        gmah_topic_checks(fails, T)
        fails.check(all(graph.alive(n) for n in graph.procs), "every node ran throughout")
    finally:
        stop.set()
        publisher.join(timeout=2)
        graph.stop()
    return fails.finish(graph)


if __name__ == "__main__":
    sys.exit(main())
