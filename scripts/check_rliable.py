#!/usr/bin/env python3
"""Cross-check of `gmah_trainer::rliable` (issue 14) against the `rliable` Python package
(Agarwal et al. 2021) on the same fixed score sets. Prints one JSON object.

Point estimates (mean, median, IQM, optimality gap, P(X > Y), performance profiles) must agree
to 1e-9. Interval endpoints cannot agree exactly: rliable draws its resamples from numpy's global
RNG and we from a seeded ChaCha8 stream, so they are compared within a tolerance given as a
fraction of the scale of the figure (the range of the case's scores for the aggregates, 1 for the
probabilities and profile fractions). Exit status 1 if either check fails.

Usage: scripts/check_rliable.py [--reps N] (default 10000 on both sides). Creates the git-ignored
.venv-bench on first use and installs rliable from PyPI into it; rliable pins arch < 8, and
arch 7.2 does not import with pandas 3, so pandas < 3 is installed with it. No test needs this.
"""

import argparse
import importlib.metadata
import json
import os
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VENV = os.path.join(ROOT, ".venv-bench")
VPY = os.path.join(VENV, "bin", "python")
POINT_TOL = 1e-9
INTERVAL_TOL = 0.02
BAND = 0.01


def ensure_venv():
    """Re-runs this script inside .venv-bench with rliable installed."""
    if os.path.abspath(sys.prefix) == os.path.abspath(VENV):
        return
    if not os.path.exists(VPY):
        subprocess.run([sys.executable, "-m", "venv", VENV], check=True)
    probe = subprocess.run([VPY, "-c", "import rliable.library, rliable.metrics"],
                           capture_output=True)
    if probe.returncode != 0:
        subprocess.run([VPY, "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
                        "rliable", "pandas<3"], check=True)
    os.execv(VPY, [VPY, os.path.abspath(__file__), *sys.argv[1:]])


def cases():
    """Fixed score sets (num_runs x num_tasks): small seeds-like sets with ties, unequal run
    counts, several tasks, identical sets, and a large one."""
    import numpy as np

    rng = np.random.default_rng(14)
    col = lambda v: [[float(a)] for a in v]  # noqa: E731
    out = [
        # Five seeds of team returns (single task), one value tied across X and Y.
        ("five_seeds", col([4.85, 4.12, 5.20, 3.90, 4.61]), col([4.01, 4.30, 3.52, 4.61, 3.80])),
        # Integer scores with many ties, 10 runs against 7.
        ("ties_10_vs_7", col([3, 1, 4, 1, 5, 9, 2, 6, 5, 3]), col([2, 7, 1, 8, 2, 8, 1])),
        # Four tasks, 6 runs against 5.
        ("four_tasks", rng.normal(1.0, 0.5, (6, 4)).tolist(),
         rng.normal(0.8, 0.5, (5, 4)).tolist()),
        # X and Y the same: P(X > Y) = 1/2 exactly.
        ("identical", col([0.2, 0.9, 0.4]), col([0.2, 0.9, 0.4])),
        # Fifty runs each from skewed distributions.
        ("fifty_runs", col(rng.gamma(2.0, 1.0, 50)), col(rng.gamma(2.0, 0.8, 50))),
    ]
    result = []
    for name, x, y in out:
        flat = [v for row in x + y for v in row]
        lo, hi = min(flat), max(flat)
        # A grid plus the scores themselves, so the strict `score > tau` is exercised at ties.
        taus = sorted(set(np.linspace(lo - 0.5, hi + 0.5, 21).tolist() + flat))
        result.append({"name": name, "x": x, "y": y, "taus": taus})
    return result


def rliable_side(inp):
    """rliable's figures, with its bootstrap replications kept for the quantile check. This is
    what `get_interval_estimates` and `create_performance_profile` do (a `StratifiedBootstrap`,
    or a `StratifiedIndependentBootstrap` for two score sets, and `conf_int(method="percentile")`),
    called directly so the replications (`_results`) can be read."""
    import numpy as np
    from rliable import library as rly
    from rliable import metrics

    np.random.seed(inp["seed"])  # rliable's bootstrap draws from numpy's global RNG
    reps, gamma, conf = inp["reps"], inp["gamma"], inp["confidence"]

    def agg(s):
        return np.array([metrics.aggregate_mean(s), metrics.aggregate_median(s),
                         metrics.aggregate_iqm(s), metrics.aggregate_optimality_gap(s, gamma)])

    def estimate(func, *scores):
        bs = (rly.StratifiedBootstrap(scores[0]) if len(scores) == 1
              else rly.StratifiedIndependentBootstrap(*scores))
        point = np.atleast_1d(func(*scores))
        ci = bs.conf_int(func, reps=reps, size=conf, method="percentile")
        results = np.asarray(bs._results).reshape(reps, -1)
        return [([float(point[i]), float(ci[0][i]), float(ci[1][i])], results[:, i])
                for i in range(len(point))]

    out = []
    for c in inp["cases"]:
        x, y = np.array(c["x"]), np.array(c["y"])
        taus = np.array(c["taus"])

        def profile(s, taus=taus):
            return rly.score_distributions(s, taus)

        case = {"name": c["name"],
                "poi": estimate(metrics.probability_of_improvement, x, y)[0]}
        for k, s in (("x", x), ("y", y)):
            case[k] = {"agg": estimate(agg, s), "profile": estimate(profile, s)}
        out.append(case)
    return out


def direct_calls_equal_api(inp):
    """Checks on the first case that `rliable_side`'s direct calls give exactly what rliable's
    public `get_interval_estimates` and `create_performance_profile` give with the same seed."""
    import numpy as np
    from rliable import library as rly
    from rliable import metrics

    c = dict(inp["cases"][0])
    one = dict(inp, cases=[c], reps=min(inp["reps"], 500))
    direct = rliable_side(one)[0]
    x, y, taus = np.array(c["x"]), np.array(c["y"]), np.array(c["taus"])
    reps, conf, gamma = one["reps"], one["confidence"], one["gamma"]
    np.random.seed(one["seed"])
    _, poi = rly.get_interval_estimates({"xy": (x, y)}, metrics.probability_of_improvement,
                                        reps=reps, confidence_interval_size=conf)

    def agg(s):
        return np.array([metrics.aggregate_mean(s), metrics.aggregate_median(s),
                         metrics.aggregate_iqm(s), metrics.aggregate_optimality_gap(s, gamma)])

    _, ax = rly.get_interval_estimates({"x": x}, agg, reps=reps, confidence_interval_size=conf)
    _, px = rly.create_performance_profile({"x": x}, taus, reps=reps,
                                           confidence_interval_size=conf)
    same = np.allclose(np.ravel(poi["xy"]), direct["poi"][0][1:], rtol=0, atol=0)
    for i in range(4):
        same &= [ax["x"][0][i], ax["x"][1][i]] == direct["x"]["agg"][i][0][1:]
    for i in range(len(taus)):
        same &= [px["x"][0][i], px["x"][1][i]] == direct["x"]["profile"][i][0][1:]
    return bool(same)


def rust_side(inp):
    with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
        json.dump(inp, f)
        path = f.name
    try:
        cmd = ["cargo", "run", "--release", "--quiet", "-p", "gmah_trainer", "--example",
               "rliable_figures", "--", path]
        res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        if res.returncode != 0:
            sys.exit(f"rliable_figures failed:\n{res.stderr}")
        data = json.loads(res.stdout)
    finally:
        os.unlink(path)
    trip = lambda e: [e["point"], e["lower"], e["upper"]]  # noqa: E731
    out = []
    for c in data["cases"]:
        case = {"name": c["name"], "poi": trip(c["poi"])}
        for k in ("x", "y"):
            a = c[k]["aggregates"]
            case[k] = {
                "agg": [trip(a[m]) for m in ("mean", "median", "iqm", "optimality_gap")],
                "profile": [trip(e) for e in c[k]["profile"]["fraction"]],
            }
        out.append(case)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=10000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    ensure_venv()
    import arch
    import numpy
    import scipy

    inp = {"reps": args.reps, "seed": args.seed, "confidence": 0.95, "gamma": 5.0,
           "cases": cases()}
    t0 = time.time()
    ours = rust_side(inp)
    t1 = time.time()
    theirs = rliable_side(inp)
    t2 = time.time()
    api_ok = direct_calls_equal_api(inp)

    import numpy as np

    alpha = (1 - inp["confidence"]) / 2
    names = ["mean", "median", "iqm", "optimality_gap"]
    metrics = names + ["poi", "profile"]
    point = {n: 0.0 for n in metrics}
    interval = {n: 0.0 for n in metrics}
    worst = {}
    n_endpoints, n_close, n_in_band, failures = 0, 0, 0, []
    over_tol = {}  # "case: metric" -> endpoints more than INTERVAL_TOL of the scale apart
    for c_in, o, t in zip(inp["cases"], ours, theirs):
        assert o["name"] == t["name"]
        flat = [v for row in c_in["x"] + c_in["y"] for v in row]
        scale = max(flat) - min(flat)
        pairs = [("poi", o["poi"], t["poi"], 1.0)]
        for k in ("x", "y"):
            pairs += [(names[i], o[k]["agg"][i], t[k]["agg"][i], scale) for i in range(4)]
            pairs += [("profile", a, b, 1.0) for a, b in zip(o[k]["profile"], t[k]["profile"])]
        for metric, a, (b, results), sc in pairs:
            point[metric] = max(point[metric], abs(a[0] - b[0]))
            for j, level in ((1, alpha), (2, 1 - alpha)):
                n_endpoints += 1
                d = abs(a[j] - b[j]) / sc if sc > 0 else abs(a[j] - b[j])
                # Quantile check: our endpoint is one of rliable's bootstrap quantiles at a level
                # within BAND of the nominal one (robust to few runs, where the bootstrap
                # distribution has atoms and a tiny Monte-Carlo shift moves an endpoint a step).
                lo, hi = np.percentile(results, [100 * (level - BAND), 100 * (level + BAND)])
                in_band = bool(lo - 1e-12 <= a[j] <= hi + 1e-12)
                close = bool(d <= INTERVAL_TOL)
                n_close += close
                if not close:
                    key = f"{o['name']}: {metric}"
                    over_tol[key] = over_tol.get(key, 0) + 1
                n_in_band += in_band
                if not (close or in_band):
                    failures.append({"case": o["name"], "metric": metric, "ours": a,
                                     "rliable": b, "band": [float(lo), float(hi)]})
                if d > interval[metric]:
                    interval[metric] = d
                    worst[metric] = {"case": o["name"], "ours": a, "rliable": b,
                                     "rliable_quantiles_at_level_pm_band": [float(lo), float(hi)]}
    point_ok = all(v <= POINT_TOL for v in point.values())
    interval_ok = not failures
    report = {
        "rliable": importlib.metadata.version("rliable"),
        "numpy": numpy.__version__, "scipy": scipy.__version__, "arch": arch.__version__,
        "reps": args.reps, "seed": args.seed, "cases": [c["name"] for c in inp["cases"]],
        "rliable_direct_calls_equal_its_api": api_ok,
        "point_max_abs_diff": point, "point_tol": POINT_TOL, "point_ok": point_ok,
        "endpoints_compared": n_endpoints,
        "endpoints_within_tol_of_scale": n_close, "interval_tol": INTERVAL_TOL,
        "endpoints_over_tol_by_case_metric": over_tol,
        "endpoints_within_quantile_band": n_in_band, "quantile_band": BAND,
        "interval_failures": failures, "interval_ok": interval_ok,
        "interval_max_diff_over_scale": interval, "worst_interval": worst,
        "rust_seconds_incl_build": round(t1 - t0, 2), "rliable_seconds": round(t2 - t1, 2),
    }
    print(json.dumps(report, indent=1))
    sys.exit(0 if point_ok and interval_ok and api_ok else 1)


if __name__ == "__main__":
    main()
