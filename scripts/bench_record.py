#!/usr/bin/env python3
"""Benchmark: what recording costs the graph. Runs the 5-process graph (sim, coordinator, 3
robots; random policies) for EPISODES episodes per trial, alternately without and with
recording, and prints one JSON object: per mode the median and spread of the per-episode
lockstep steps/s the sim reports, the step latency, and the overhead.

Two ways to record (--mode):
- `tap` (what `gmah-launch --record` does): every node writes what it publishes to a part file
  (GMAH_RECORD_DIR, see nodes/src/tap.rs); `gmah-record merge` builds the MCAP file afterwards
  (its time is reported, not counted in the steps/s).
- `wire`: a sixth process, `gmah-record record`, subscribes to every topic over DDS.

    scripts/netns-run python3 scripts/bench_record.py [--mode tap|wire] [--trials 3] [--episodes 20]

(needs target/release/{sim_node,robot_node,coordinator_node,gmah-record}; run it inside a network
namespace like every DDS run here; uses only the standard library. BENCH_RECORD_ARGS adds
arguments to `gmah-record record`, e.g. BENCH_RECORD_ARGS="--nice 0" to compare priorities.)
"""

import argparse
import json
import os
import pathlib
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
BIN = pathlib.Path(os.environ.get("GMAH_BIN_DIR", ROOT / "target" / "release"))
EPISODE = re.compile(r"episode \d+ \(seed \d+\): (\d+) steps, .* ([0-9.]+) steps/s, step latency median ([0-9.]+) us p99 ([0-9.]+) us")


def trial(record, mode, episodes, seed, workdir, domain):
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), RUST_LOG="warn,rustdds=off,gmah_nodes=info")
    tap_dir = workdir / "parts"
    if record and mode == "tap":
        env["GMAH_RECORD_DIR"] = str(tap_dir)
    procs = []

    def start(name, cmd):
        out = open(workdir / f"{name}.log", "w")
        p = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env)
        procs.append((p, out))
        return p

    try:
        rec = None
        if record and mode == "wire":
            rec = start("recorder", [str(BIN / "gmah-record"), "record", "-o", str(workdir / "bench.mcap"), "--episodes", str(episodes), *os.environ.get("BENCH_RECORD_ARGS", "").split()])
            time.sleep(0.5)
        sim = start("sim", [str(BIN / "sim_node"), "--ros-args", "-p", f"episodes:={episodes}", "-p", f"seed:={seed}"])
        start("coordinator", [str(BIN / "coordinator_node"), "--ros-args", "-p", f"seed:={seed}"])
        for i in range(3):
            start(f"robot_{i}", [str(BIN / "robot_node"), "--ros-args", "-r", f"__ns:=/robot_{i}", "-p", f"seed:={seed}"])
        sim.wait(timeout=300)
        if rec is not None:
            rec.wait(timeout=30)
    finally:
        for p, _ in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p, out in procs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
            out.close()
    text = (workdir / "sim.log").read_text()
    rows = [(int(m[1]), float(m[2]), float(m[3]), float(m[4])) for m in EPISODE.finditer(text)]
    if len(rows) != episodes:
        raise SystemExit(f"expected {episodes} episode lines in the sim log, found {len(rows)}:\n{text[-2000:]}")
    recorded, merge_s = None, None
    if record and mode == "tap":
        t0 = time.monotonic()
        p = subprocess.run([str(BIN / "gmah-record"), "merge", str(tap_dir), "-o", str(workdir / "bench.mcap")], capture_output=True, text=True)
        merge_s = time.monotonic() - t0
        if p.returncode != 0:
            raise SystemExit(f"gmah-record merge failed: {p.stderr}")
    if record:
        p = subprocess.run([str(BIN / "gmah-record"), "info", str(workdir / "bench.mcap"), "--json"], capture_output=True, text=True)
        recorded = json.loads(p.stdout)["messages"]
    return rows, recorded, merge_s


def summarise(rows):
    rates = [r[1] for r in rows]
    return {
        "episodes": len(rows),
        "steps_per_s_median": round(statistics.median(rates), 1),
        "steps_per_s_mean": round(statistics.fmean(rates), 1),
        "steps_per_s_min": round(min(rates), 1),
        "steps_per_s_max": round(max(rates), 1),
        "step_latency_median_us": round(statistics.median(r[2] for r in rows), 1),
        "step_latency_p99_us_median": round(statistics.median(r[3] for r in rows), 1),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--mode", choices=["tap", "wire"], default="tap")
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    work = pathlib.Path(tempfile.mkdtemp(prefix="bench-record-"))
    results = {False: [], True: []}
    recorded, merges = [], []
    domain = 90
    for t in range(args.trials):
        # Alternate the order (off-on, on-off, ...) so drift in machine load hits both modes.
        order = (False, True) if t % 2 == 0 else (True, False)
        for record in order:
            d = work / f"trial{t}-{'on' if record else 'off'}"
            d.mkdir()
            rows, rec, merge_s = trial(record, args.mode, args.episodes, args.seed, d, domain)
            domain += 1
            results[record] += rows
            if rec is not None:
                recorded.append(rec)
            if merge_s is not None:
                merges.append(round(merge_s, 3))
            print(f"trial {t} recorder {'on ' if record else 'off'}: median {statistics.median(r[1] for r in rows):.0f} steps/s", file=sys.stderr)
    off, on = summarise(results[False]), summarise(results[True])
    overhead = 100.0 * (off["steps_per_s_median"] - on["steps_per_s_median"]) / off["steps_per_s_median"]
    print(json.dumps({
        "bench": "record_overhead",
        "mode": args.mode,
        "trials": args.trials,
        "episodes_per_trial": args.episodes,
        "without_recorder": off,
        "with_recorder": on,
        "recorded_messages_per_trial": recorded,
        "merge_seconds_per_trial": merges,
        "overhead_pct": round(overhead, 2),
        "target_pct": 10.0,
    }))


if __name__ == "__main__":
    main()
