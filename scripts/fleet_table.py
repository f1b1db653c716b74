#!/usr/bin/env python3
"""The fleet tables of issue 16, measured with `gmah-launch --hosts` (needs root).

- `links`: the default graph (sim, coordinator, 3 robots, each its own host) with the committed
  GMAH team (checkpoints/gmah_trash), for every loss in --loss and rate in --rate on the robot
  links (`--link 'robot_*:loss=L%,rate=R'`); per cell: steps/s, team return, delivered, full
  clears, action timeouts, failed episodes.
- `scale`: N robots (--robots, default 3 5 8) with the random policy, all nodes on one host
  (`--netns`, loopback) against every node its own host (`--hosts`): steps/s and discovery time
  (from the nodes being started to the sim having matched every robot and the coordinator).

    nice -n 10 python3 scripts/fleet_table.py links [--episodes 50] [--out nodes/results/fleet_links.json]
    nice -n 10 python3 scripts/fleet_table.py scale [--episodes 10] [--trials 3] [--out nodes/results/fleet_scale.json]

Writes the JSON after every cell (a run that is stopped keeps what it measured) and prints a
Markdown table. Needs target/release/{gmah-launch,sim_node,robot_node,coordinator_node}. Uses only
the standard library.
"""

import argparse
import json
import os
import pathlib
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time

REPO = pathlib.Path(__file__).resolve().parent.parent
LAUNCH = REPO / "target" / "release" / "gmah-launch"


def run_launch(args, domain, timeout_s):
    """Runs gmah-launch --json ARGS; returns (exit code, episodes, summary, stderr lines, wall s,
    discovery ms). Discovery is timed here, from the launcher's first "process started" line to
    the sim's "all peers discovered" line (both read from the launcher's stderr as they come)."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), RUST_LOG="warn,rustdds=off,ros2_client=error,gmah_nodes=info")
    start = time.time()
    proc = subprocess.Popen(
        [str(LAUNCH), *args, "--json", "--timeout", str(timeout_s)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    err, stamps = [], {}

    def read_err():
        for line in proc.stderr:
            now = time.monotonic()
            if "process started with pid" in line:
                stamps.setdefault("started", now)
            if "all peers discovered" in line:
                stamps.setdefault("discovered", now)
            err.append(line.rstrip("\n"))

    reader = threading.Thread(target=read_err, daemon=True)
    reader.start()
    out = proc.stdout.read()
    proc.wait(timeout=timeout_s + 60)
    reader.join(timeout=10)
    episodes, summary = [], None
    for line in out.splitlines():
        v = json.loads(line)
        if v.get("summary"):
            summary = v
        else:
            episodes.append(v)
    disc = None
    if "started" in stamps and "discovered" in stamps:
        disc = 1000.0 * (stamps["discovered"] - stamps["started"])
    return proc.returncode, episodes, summary, err, time.time() - start, disc


def links_cell(a, flag_args, **key):
    """One cell of the links table: a launch of the committed GMAH team."""
    code, eps, summ, err, wall, _ = run_launch(
        [str(REPO / "launch_configs/default.yaml"), *flag_args,
         "--episodes", str(a.episodes), "--seed", str(a.seed)],
        a.domain, a.timeout)
    summ = summ or {}
    return dict(key, **{
        "exit_code": code,
        "episodes": len(eps),
        "failed_episodes": a.episodes - len(eps),
        "steps_per_s": summ.get("steps_per_s"),
        "team_return": summ.get("team_return"),
        "trash_delivered": summ.get("trash_delivered"),
        "full_clears": summ.get("full_clears"),
        "action_timeouts": summ.get("action_timeouts"),
        "rejected_messages": summ.get("rejected_messages"),
        "step_latency_median_us": summ.get("step_latency_median_us"),
        "wall_s": round(wall, 1),
    })


def links_table(a):
    out = pathlib.Path(a.out)
    # Resumes: cells already in --out (same episodes and seed) are kept, not measured again.
    old = json.loads(out.read_text()) if out.is_file() else {}
    same = old.get("meta", {}).get("episodes_per_cell") == a.episodes and old.get("meta", {}).get("seed") == a.seed
    cells = [c for c in old.get("cells", [])] if same else []
    base = {"meta": {
        "what": "issue 16: robot-link loss x rate, committed GMAH team (checkpoints/gmah_trash), default graph, every node its own --hosts host; `reference` is the same run on one host (--netns, loopback)",
        "episodes_per_cell": a.episodes,
        "seed": a.seed,
        "command": f"nice -n 10 python3 scripts/fleet_table.py links --episodes {a.episodes} --seed {a.seed}",
        "date": old.get("meta", {}).get("date") if same else time.strftime("%Y-%m-%d", time.gmtime()),
        "machine": f"{os.cpu_count()} cores, shared with other work (steps/s are indicative)",
        "kernel": os.uname().release,
    }, "reference": old.get("reference") if same else None, "cells": cells}
    for rate in a.rate:
        for loss in a.loss:
            if any(c["rate"] == rate and c["loss_pct"] == loss for c in cells):
                continue
            link = f"robot_*:loss={loss:g}%,rate={rate}"
            cell = links_cell(a, ["--hosts", "--link", link], loss_pct=loss, rate=rate)
            cells.append(cell)
            print(json.dumps(cell), file=sys.stderr, flush=True)
            out.write_text(json.dumps(base, indent=1) + "\n")
    if base["reference"] is None:
        base["reference"] = links_cell(a, ["--netns"], mode="one_host")
        print(json.dumps(base["reference"]), file=sys.stderr, flush=True)
    # The target: team return within 10% of the unimpaired run at <= 5% loss.
    ref = {c["rate"]: c["team_return"] for c in cells if c["loss_pct"] == 0}
    for c in cells:
        r = ref.get(c["rate"])
        c["team_return_vs_loss0"] = (c["team_return"] / r) if (r and c["team_return"] is not None) else None
    out.write_text(json.dumps(base, indent=1) + "\n")
    print("| rate | loss | steps/s | team return | delivered | full clears | action timeouts | failed episodes |")
    print("|---|---|---|---|---|---|---|---|")
    f = lambda x, d=2: "-" if x is None else f"{x:.{d}f}"
    ref = base["reference"]
    print(f"| one host (loopback) | - | {f(ref['steps_per_s'], 0)} | {f(ref['team_return'])} | "
          f"{f(ref['trash_delivered'])} | {ref['full_clears']}/{ref['episodes']} | {ref['action_timeouts']} | {ref['failed_episodes']} |")
    for c in cells:
        print(f"| {c['rate']} | {c['loss_pct']:g}% | {f(c['steps_per_s'], 0)} | {f(c['team_return'])} | "
              f"{f(c['trash_delivered'])} | {c['full_clears']}/{c['episodes']} | {c['action_timeouts']} | {c['failed_episodes']} |")


def n_robot_launch(n, tmp):
    """A launch file and env config for N robots (the default graph's nodes, random policy)."""
    env_cfg = tmp / f"env_{n}.yaml"
    # N robots on row 0 of the default 10x10 grid, facing south (the default starts are columns 0,
    # 2, 4); every other field stays SPEC 2.1's.
    step = 2 if n <= 5 else 1
    starts = ", ".join(f"[0, {step * i}, 1]" for i in range(n))
    env_cfg.write_text(f"agent_starts: [{starts}]\n")
    text = open(REPO / "launch_configs/default.yaml").read()
    head, _, _ = text.partition("- node:\n    pkg: gmah_nodes\n    exec: robot_node")
    robot = text[text.index("- node:\n    pkg: gmah_nodes\n    exec: robot_node"):]
    robot = robot[: robot.index("- node:", 1)] if "- node:" in robot[1:] else robot
    out = head.replace("$(dirname)", str(REPO / "launch_configs"))
    robot = robot.replace("$(dirname)", str(REPO / "launch_configs"))
    for i in range(n):
        out += robot.replace("/robot_0", f"/robot_{i}").replace("{name: agent_id, value: 0}", f"{{name: agent_id, value: {i}}}")
    # Every node reads the N-robot env config.
    out = out.replace("    - from: " + str(REPO / "launch_configs") + "/params/default.yaml\n",
                      "    - from: " + str(REPO / "launch_configs") + "/params/default.yaml\n"
                      f"    - {{name: env_config, value: {env_cfg}}}\n")
    path = tmp / f"fleet_{n}.yaml"
    path.write_text(out)
    return path


def scale_table(a):
    rows = []
    base = {"meta": {
        "what": "issue 16: N robots, random policy, one host (--netns, loopback) vs every node its own host (--hosts)",
        "episodes_per_run": a.episodes,
        "trials": a.trials,
        "policy": "random (the committed GMAH team is trained for N=3 only: its networks take 3 agents' inputs)",
        "seed": a.seed,
        "command": f"nice -n 10 python3 scripts/fleet_table.py scale --episodes {a.episodes} --trials {a.trials} --seed {a.seed}",
        "date": time.strftime("%Y-%m-%d", time.gmtime()),
        "machine": f"{os.cpu_count()} cores, shared with other work (steps/s are indicative)",
        "discovery": "from the launcher's first 'process started' line to the sim's 'all peers discovered' line (process start-up included); sim_wait_ms is the sim's own figure (from its endpoints existing, often ~0 because the peers were up first)",
    }, "rows": rows}
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="fleet_scale_"))
    for n in a.robots:
        path = n_robot_launch(n, tmp)
        for mode in ["one_host", "hosts"]:
            flag = "--netns" if mode == "one_host" else "--hosts"
            trials = []
            for t in range(a.trials):
                code, eps, summ, err, wall, disc_ms = run_launch(
                    [str(path), flag, "--episodes", str(a.episodes), "--seed", str(a.seed + 1000 * t), "policy:=random"],
                    a.domain, a.timeout)
                sim_wait = [float(m.group(1)) for l in err for m in [re.search(r"all peers discovered after (\d+) ms", l)] if m]
                trials.append({
                    "exit_code": code,
                    "episodes": len(eps),
                    # Checks the generated launch really ran N robots.
                    "agents_seen": len(eps[0]["agent_returns"]) if eps else None,
                    "steps_per_s": (summ or {}).get("steps_per_s"),
                    "action_timeouts": (summ or {}).get("action_timeouts"),
                    "discovery_ms": disc_ms,
                    "sim_wait_ms": sim_wait[0] if sim_wait else None,
                    "errors": [l for l in err if "ERROR" in l][:3],
                })
            med = lambda k: statistics.median([x[k] for x in trials if x[k] is not None] or [float("nan")])
            row = {
                "robots": n,
                "mode": mode,
                "steps_per_s_median": med("steps_per_s"),
                "discovery_ms_median": med("discovery_ms"),
                "discovery_ms": [x["discovery_ms"] for x in trials],
                "failed_runs": sum(1 for x in trials if x["exit_code"] != 0 or x["agents_seen"] != n),
                "trials": trials,
            }
            rows.append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)
            pathlib.Path(a.out).write_text(json.dumps(base, indent=1) + "\n")
    print("| robots | one host: steps/s | one host: discovery ms | N hosts: steps/s | N hosts: discovery ms |")
    print("|---|---|---|---|---|")
    for n in a.robots:
        r = {x["mode"]: x for x in rows if x["robots"] == n}
        g = lambda m, k: "-" if r.get(m, {}).get(k) is None else f"{r[m][k]:.0f}"
        print(f"| {n} | {g('one_host', 'steps_per_s_median')} | {g('one_host', 'discovery_ms_median')} | {g('hosts', 'steps_per_s_median')} | {g('hosts', 'discovery_ms_median')} |")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="table", required=True)
    l = sub.add_parser("links")
    l.add_argument("--episodes", type=int, default=50)
    l.add_argument("--loss", type=float, nargs="+", default=[0, 1, 5, 10])
    l.add_argument("--rate", nargs="+", default=["unlimited", "1mbit"])
    l.add_argument("--out", default=str(REPO / "nodes/results/fleet_links.json"))
    s = sub.add_parser("scale")
    s.add_argument("--episodes", type=int, default=10)
    s.add_argument("--trials", type=int, default=3)
    s.add_argument("--robots", type=int, nargs="+", default=[3, 5, 8])
    s.add_argument("--out", default=str(REPO / "nodes/results/fleet_scale.json"))
    for x in (l, s):
        x.add_argument("--seed", type=int, default=0)
        x.add_argument("--domain", type=int, default=170)
        x.add_argument("--timeout", type=float, default=3600)
    a = p.parse_args()
    if not LAUNCH.is_file():
        sys.exit(f"{LAUNCH} is missing: cargo build --release --workspace --bins")
    if os.geteuid() != 0:
        sys.exit("gmah-launch --hosts needs root")
    links_table(a) if a.table == "links" else scale_table(a)


if __name__ == "__main__":
    main()
