#!/usr/bin/env python3
"""Eclipse Cyclone DDS plays robot 0's coordinator: it answers each /robot_0/subgoal_status with
a SubgoalCommand (types generated from msgs/msg/*.msg) that the robot node must obey, and mixes in
malformed samples that it must reject without harm.

The graph runs without a coordinator node (sim `expect_coordinator:=false`); robots 1 and 2 keep
their subgoals (they time out waiting for commands). Malformed samples, one every few steps,
cycling: an unknown agent id, an out-of-range subgoal, an unknown reason code, a stale step, and
a sample of the right DDS type name whose body is too short to decode (sent from a second
participant with a truncated struct).

Checks: the robot's status at step t+1 reports the subgoal commanded at step t, for every step;
it logs one rejection per malformed sample; it never misses an action (no action timeouts at the
sim); every node is still alive and the sim finishes its episodes.

Run inside a network namespace (scripts/netns-run), with ROS_DOMAIN_ID set.
"""

import argparse
import re
import sys
import tempfile
import time

import common
from common import log

common.cyclone_env()

from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.idl import make_idl_struct, types as t  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402

INTERVAL = 3  # REASON_INTERVAL


def commanded_subgoal(episode, step):
    return (step // 8 + episode) % 4


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--every", type=int, default=5, help="inject a malformed sample every N steps")
    ap.add_argument("--logdir", default=None)
    args = ap.parse_args()
    logdir = args.logdir or tempfile.mkdtemp(prefix="interop-pub-")
    fails = common.Failures()
    T = common.types()

    dp = DomainParticipant(common.DOMAIN)
    qos = common.xcdr1_qos()
    cmd_topic = Topic(dp, "rt/robot_0/subgoal", T["SubgoalCommand"])
    writer = DataWriter(dp, cmd_topic, qos=qos)
    status_reader = DataReader(dp, Topic(dp, "rt/robot_0/subgoal_status", T["SubgoalStatus"]), qos=qos)
    stats_reader = DataReader(
        dp, Topic(dp, "rt/sim/episode_stats", T["EpisodeStats"]), qos=common.xcdr1_qos(transient_local=True)
    )
    # Same DDS type name, a 4-byte body: the robot cannot decode it.
    Truncated = make_idl_struct("SubgoalCommand_", "gmah_msgs::msg::dds_::SubgoalCommand_", {"episode": t.uint32})
    dp_bad = DomainParticipant(common.DOMAIN)
    bad_writer = DataWriter(dp_bad, Topic(dp_bad, "rt/robot_0/subgoal", Truncated), qos=qos)

    graph = common.Graph(logdir)
    commands = {}  # (episode, step) -> subgoal sent
    statuses = {}  # (episode, step) -> status
    stats = []
    injected = []
    try:
        graph.default(
            args.episodes,
            coordinator=False,
            sim_params=["-p", "action_timeout_ms:=3000", "-p", "startup_grace_ms:=1500"],
            robot_params={
                0: ["-p", "subgoal_timeout_ms:=2000"],
                1: ["-p", "subgoal_timeout_ms:=1"],
                2: ["-p", "subgoal_timeout_ms:=1"],
            },
        )
        deadline = time.time() + 90
        n = 0
        while time.time() < deadline:
            for s in status_reader.take(N=64):
                if not hasattr(s, "episode"):
                    continue
                key = (s.episode, s.step)
                statuses[key] = s
                if n % args.every == args.every - 1:
                    kind = len(injected) % 5
                    if kind == 0:
                        writer.write(T["SubgoalCommand"](episode=s.episode, step=s.step, agent_id=7, subgoal=1, reason=INTERVAL))
                        injected.append("unknown agent id 7")
                    elif kind == 1:
                        writer.write(T["SubgoalCommand"](episode=s.episode, step=s.step, agent_id=0, subgoal=9, reason=INTERVAL))
                        injected.append("subgoal 9")
                    elif kind == 2:
                        writer.write(T["SubgoalCommand"](episode=s.episode, step=s.step, agent_id=0, subgoal=1, reason=42))
                        injected.append("reason 42")
                    elif kind == 3 and s.step > 0:
                        writer.write(T["SubgoalCommand"](episode=s.episode, step=s.step - 1, agent_id=0, subgoal=1, reason=INTERVAL))
                        injected.append("stale step")
                    else:
                        bad_writer.write(Truncated(episode=s.episode))
                        injected.append("truncated body")
                        # Let it arrive first: the robot must reject it, then obey the real one.
                        time.sleep(0.01)
                sub = commanded_subgoal(s.episode, s.step)
                writer.write(T["SubgoalCommand"](episode=s.episode, step=s.step, agent_id=0, subgoal=sub, reason=INTERVAL))
                commands[key] = sub
                n += 1
            stats += [s for s in stats_reader.take(N=16) if hasattr(s, "episode")]
            if not graph.alive("sim"):
                break
            time.sleep(0.0005)
        sim_code = graph.wait("sim", timeout=10)
        time.sleep(0.3)
        robots_alive = all(graph.alive(f"robot_{i}") for i in range(3))
        stats += [s for s in stats_reader.take(N=16) if hasattr(s, "episode")]
    finally:
        graph.stop()

    log(f"sent {len(commands)} commands and {len(injected)} malformed samples; {len(statuses)} statuses")
    fails.check(sim_code == 0, "the sim finished its episodes and exited 0")
    fails.check(robots_alive, "every robot node is still running after the malformed samples")
    fails.check(len(stats) == args.episodes, f"{args.episodes} episodes completed (stats for {len(stats)})")
    fails.check(
        all(s.action_timeouts[0] == 0 for s in stats),
        f"robot 0 acted at every step (action timeouts {[list(s.action_timeouts) for s in stats]})",
    )
    checked = obeyed = 0
    wrong = []
    for (ep, step), sub in commands.items():
        nxt = statuses.get((ep, step + 1))
        if nxt is None:
            continue  # the episode's last step
        checked += 1
        if nxt.subgoal == sub:
            obeyed += 1
        elif len(wrong) < 5:
            wrong.append(f"episode {ep} step {step}: commanded {sub}, status at {step + 1} reports {nxt.subgoal}")
    # Steps 0..steps-1 are commanded; the status of step t+1 exists for t < steps - 1 (the last
    # observation ends the episode and gets no status).
    expected = sum(s.steps - 1 for s in stats)
    fails.check(checked == expected, f"a status followed {checked} of the {expected} commanded steps that have a next step")
    fails.check(checked > 0 and obeyed == checked, f"the robot obeyed {obeyed} of {checked} commands {wrong}")
    log_text = graph.log_text("robot_0")
    rejected = len(re.findall(r"rejected a sample on /robot_0/subgoal", log_text))
    fails.check(
        len(injected) > 0 and rejected == len(injected),
        f"robot 0 rejected and logged {rejected} samples; {len(injected)} malformed were sent ({sorted(set(injected))})",
    )
    fails.check("panicked" not in log_text, "robot 0 did not panic")
    return fails.finish(graph)


if __name__ == "__main__":
    sys.exit(main())
