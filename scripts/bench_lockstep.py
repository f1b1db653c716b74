#!/usr/bin/env python3
"""Lines up the per-step marks the nodes wrote (gmah_nodes::step_trace, GMAH_STEP_TRACE_DIR) into
where a lockstep step's time goes, and prints one JSON object (medians in microseconds over all
steps and robots; `scripts/bench-lockstep` runs the graph and calls this).

Per step t and robot i, in the order of SPEC 4.2:
  sim_viz            sim: the visualization samples (poses, markers) built and published
  sim_publish        sim: state and 3 observations published (serialisation + DDS write)
                     (older builds did the visualization first, newer ones after the
                     observations: then it is not on the critical path)
  hop_obs            sim published -> robot i has its observation (DDS, wake-ups, decode)
  robot_report       robot: observation -> status published
  hop_status         robot published status -> coordinator has it
  coord_decide       coordinator: status (and observation) in -> command decided
  coord_publish      coordinator: command decided -> published
  hop_command        coordinator published -> robot has the command
  robot_decide       robot: command -> action decided
  robot_publish      robot: action decided -> published
  hop_action         robot published -> sim has the action
  sim_wait_last      sim: first robot's action in -> last robot's action in
  sim_step           sim: last action in -> next step begins (env step, bookkeeping)
  step               sim: step begins -> next step begins
critical_path: per step, the chain through the robot whose action came last, summed; its
segments add up to that step's time (the remainder is `unaccounted`).
"""
import collections
import glob
import json
import os
import statistics
import sys


def median(xs):
    return statistics.median(xs) if xs else None


def main(trace_dir, extra):
    marks = collections.defaultdict(dict)  # (episode, step) -> {(event, agent): ns}
    for path in glob.glob(os.path.join(trace_dir, "*.jsonl")):
        with open(path) as f:
            for line in f:
                m = json.loads(line)
                key = (m["episode"], m["step"])
                ev = (m["event"], m["agent"])
                # First time only (a retransmitted or duplicate sample marks again).
                marks[key].setdefault(ev, m["ns"])
    seg = collections.defaultdict(list)
    crit = collections.defaultdict(list)
    keys = sorted(marks)
    begins = {k: marks[k].get(("sim_begin", 255)) for k in keys}
    steps = 0
    for idx, k in enumerate(keys):
        mk = marks[k]
        b = mk.get(("sim_begin", 255))
        viz = mk.get(("sim_viz", 255))
        pub = mk.get(("sim_published", 255))
        nxt = None
        if idx + 1 < len(keys) and keys[idx + 1][0] == k[0]:
            nxt = begins[keys[idx + 1]]
        if None in (b, viz, pub):
            continue
        # Older builds published the visualization first, newer ones after the lockstep
        # samples (then it is off the critical path).
        viz_first = viz <= pub
        seg["sim_viz"].append(viz - b if viz_first else viz - pub)
        seg["sim_publish"].append(pub - viz if viz_first else pub - b)
        acts = {}
        chains = {}
        for i in range(0, 254):
            g = lambda e: mk.get((e, i))
            r_obs, r_st, r_cmd, r_dec, r_act = (g("robot_obs"), g("robot_status"), g("robot_command"),
                                                g("robot_decided"), g("robot_action"))
            c_obs, c_st, c_dec, c_cmd = g("coord_obs"), g("coord_status"), g("coord_decided"), g("coord_command")
            s_act = g("sim_action")
            if r_obs is None and s_act is None:
                if i > 16:
                    break
                continue
            chain = [
                ("hop_obs", pub, r_obs),
                ("robot_report", r_obs, r_st),
                ("hop_status", r_st, c_st),
                ("coord_decide", None if c_st is None else max(c_st, c_obs or c_st), c_dec),
                ("coord_publish", c_dec, c_cmd),
                ("hop_command", c_cmd, r_cmd),
                ("robot_decide", r_cmd, r_dec),
                ("robot_publish", r_dec, r_act),
                ("hop_action", r_act, s_act),
            ]
            ok = all(a is not None and z is not None for _, a, z in chain)
            for name, a, z in chain:
                if a is not None and z is not None:
                    seg[name].append(z - a)
            if c_obs is not None:
                seg["hop_obs_to_coordinator"].append(c_obs - pub)
            if s_act is not None:
                acts[i] = s_act
            if ok:
                chains[i] = chain
        if not acts or nxt is None:
            continue
        first, last = min(acts.values()), max(acts.values())
        seg["sim_wait_last"].append(last - first)
        seg["sim_step"].append(nxt - last)
        seg["step"].append(nxt - b)
        steps += 1
        lastbot = max(acts, key=acts.get)
        if lastbot in chains:
            if viz_first:
                parts = [("sim_viz", viz - b), ("sim_publish", pub - viz)]
            else:
                parts = [("sim_viz", 0), ("sim_publish", pub - b)]
            parts += [(n, z - a) for n, a, z in chains[lastbot]]
            parts.append(("sim_step", nxt - last))
            total = nxt - b
            for n, v in parts:
                crit[n].append(v)
            crit["unaccounted"].append(total - sum(v for _, v in parts))
    us = lambda v: None if v is None else round(v / 1000.0, 2)
    step_med = median(seg["step"])
    out = {
        "steps": steps,
        "steps_per_s_from_median_step": None if not step_med else round(1e9 / step_med, 1),
        "median_us": {n: us(median(v)) for n, v in sorted(seg.items())},
        "critical_path_median_us": {n: us(median(v)) for n, v in crit.items()},
    }
    out.update(extra)
    print(json.dumps(out))


if __name__ == "__main__":
    extra = json.loads(sys.argv[2]) if len(sys.argv) > 2 else {}
    main(sys.argv[1], extra)
