#!/usr/bin/env python3
"""Eclipse Cyclone DDS subscribes to a live GMAH-ROS graph and decodes /sim/state,
/robot_0/observation and /sim/episode_stats with types generated from msgs/msg/*.msg.

Checks: every step of every episode arrives (the episode stats say how many); the decoded
values are consistent with each other (robot 0's observation of itself is where the state puts
it; the last state's trash left is what the stats say was not delivered); and every value equals
what the sim put on the wire, as gmah-record stored it in MCAP and the independent
mcap-ros2-support decoder reads it back.

Run inside a network namespace (scripts/netns-run), with ROS_DOMAIN_ID set.
"""

import argparse
import math
import sys
import tempfile
import time

import common
from common import log

common.cyclone_env()

from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402


def valid(samples):
    """Data samples only: Cyclone also delivers a writer's unregister/dispose as InvalidSample."""
    return [s for s in samples if hasattr(s, "episode")]


def mcap_samples(path, topic):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [m for _, _, _, m in reader.iter_decoded_messages(topics=[topic])]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--logdir", default=None)
    args = ap.parse_args()
    logdir = args.logdir or tempfile.mkdtemp(prefix="interop-sub-")
    fails = common.Failures()
    T = common.types()

    dp = DomainParticipant(common.DOMAIN)
    qos = common.xcdr1_qos()
    state_reader = DataReader(dp, Topic(dp, "rt/sim/state", T["GridState"]), qos=qos)
    obs_reader = DataReader(dp, Topic(dp, "rt/robot_0/observation", T["Observation"]), qos=qos)
    stats_reader = DataReader(
        dp,
        Topic(dp, "rt/sim/episode_stats", T["EpisodeStats"]),
        qos=common.xcdr1_qos(transient_local=True),
    )

    graph = common.Graph(logdir)
    bag = f"{logdir}/run.mcap"
    states, observations, stats = [], [], []
    try:
        graph.start("recorder", "gmah-record", extra_args=["record", "-o", bag, "--episodes", str(args.episodes)])
        time.sleep(0.5)
        # A longer start-up grace: the sim must also have matched Cyclone's readers before step 0.
        graph.default(args.episodes, sim_params=["-p", "startup_grace_ms:=1500"])
        deadline = time.time() + 60
        while time.time() < deadline:
            states += valid(state_reader.take(N=512))
            observations += valid(obs_reader.take(N=512))
            stats += valid(stats_reader.take(N=64))
            if not graph.alive("sim") and len(stats) >= args.episodes:
                break
            time.sleep(0.002)
        time.sleep(0.3)
        states += valid(state_reader.take(N=512))
        observations += valid(obs_reader.take(N=512))
        stats += valid(stats_reader.take(N=64))
        graph.wait("recorder", timeout=10)
    finally:
        graph.stop()

    log(f"Cyclone decoded {len(states)} states, {len(observations)} observations, {len(stats)} episode stats")
    fails.check(graph.procs["sim"][0].returncode == 0, "the sim finished its episodes and exited 0")
    fails.check(len(stats) == args.episodes, f"{args.episodes} EpisodeStats decoded (got {len(stats)})")
    expected = sum(s.steps + 1 for s in stats)
    fails.check(len(states) == expected, f"every GridState arrived: {len(states)} of {expected} (steps + 1 per episode)")
    fails.check(len(observations) == expected, f"every robot_0 Observation arrived: {len(observations)} of {expected}")

    by_step = {(s.episode, s.step): s for s in states}
    for st in stats:
        steps = [s.step for s in states if s.episode == st.episode]
        fails.check(steps == list(range(st.steps + 1)), f"episode {st.episode}: states for steps 0..={st.steps} in order")
        last = by_step.get((st.episode, st.steps))
        fails.check(
            last is not None and last.trash_left == st.trash_total - st.trash_delivered,
            f"episode {st.episode}: the last state's trash_left equals trash_total - trash_delivered ({st.trash_total} - {st.trash_delivered})",
        )
    shapes = all(len(s.cells) == 100 and len(s.agent_rows) == 3 and len(s.agent_loads) == 3 for s in states)
    fails.check(shapes, "GridState: 100 cells and 3 agents in every sample")
    consistent = 0
    for o in observations:
        s = by_step.get((o.episode, o.step))
        if (
            s is not None
            and o.agent_id == 0
            and len(o.obs) == 58
            and (o.obs[0], o.obs[1], o.obs[2], o.obs[3]) == (s.agent_rows[0], s.agent_cols[0], s.agent_loads[0], s.agent_dirs[0])
            and s.cells[s.agent_rows[0] * 10 + s.agent_cols[0]] == 1
        ):
            consistent += 1
    fails.check(
        observations and consistent == len(observations),
        f"robot 0 observes itself where the state puts it (row, col, load, dir) in {consistent} of {len(observations)} steps",
    )

    # Against the wire bytes the recorder stored, decoded by mcap-ros2-support.
    try:
        rec_states = {(m.episode, m.step): m for m in mcap_samples(bag, "/sim/state")}
        rec_obs = {(m.episode, m.step): m for m in mcap_samples(bag, "/robot_0/observation")}
    except Exception as e:  # a missing or unreadable bag is a failed check, not a crash
        fails.check(False, f"reading the recording {bag}: {e}")
        rec_states, rec_obs = {}, {}
    same = sum(
        1
        for s in states
        if (r := rec_states.get((s.episode, s.step))) is not None
        and list(r.cells) == list(s.cells)
        and list(r.agent_rows) == list(s.agent_rows)
        and list(r.agent_cols) == list(s.agent_cols)
        and list(r.agent_dirs) == list(s.agent_dirs)
        and list(r.agent_loads) == list(s.agent_loads)
        and r.trash_left == s.trash_left
    )
    fails.check(states and same == len(states), f"{same} of {len(states)} GridStates equal what the sim published (MCAP)")
    same = sum(
        1
        for o in observations
        if (r := rec_obs.get((o.episode, o.step))) is not None
        and list(r.obs) == list(o.obs)
        and math.isclose(r.reward, o.reward, abs_tol=0.0)
        and (r.terminated, r.truncated, r.delivered, r.achieved, r.collided)
        == (o.terminated, o.truncated, o.delivered, o.achieved, o.collided)
    )
    fails.check(observations and same == len(observations), f"{same} of {len(observations)} Observations equal what the sim published (MCAP)")
    return fails.finish(graph)


if __name__ == "__main__":
    sys.exit(main())
