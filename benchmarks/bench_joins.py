"""Joining segments inside jerk- and velocity-limited phases: how many joins of one path retime (issue 27).

A random 3-joint path (6 waypoints, scipy's cubic spline over uniform knots, sampled at N = 400), velocity
(1, 1.5, 2), acceleration (-4, 6), jerk 30, HiGHS. It is split at every 5th node k = 10..390: the first segment
ends in the whole's time-law state at node k (its speed, and sddot the mean of the two sides' u), the second
starts from the first's end state as its result gives it. Each join is counted as OK (both segments OK, with
their total time against the whole's) or by the first failing segment's message, in classes. Not timed.

    python benchmarks/bench_joins.py [--out benchmarks/results/joins.json]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess

import numpy as np
from scipy.interpolate import CubicSpline

import jtotp

HERE = pathlib.Path(__file__).parent


def classify(message: str) -> str:
    for key, words in (("velocity cap", "faster than the"), ("given acceleration beyond a limit", "end state itself"),
                       ("jerk row", "jerk limit")):
        if words in message:
            return key
    return "other"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(HERE / "results" / "joins.json"))
    args = ap.parse_args()
    w = np.random.default_rng(3).uniform(-1, 1, (6, 3))
    s = np.linspace(0.0, 1.0, 401)
    spline = CubicSpline(np.linspace(0.0, 1.0, len(w)), w)
    q, dq, ddq = spline(s), spline(s, 1), spline(s, 2)
    lim = jtotp.Limits(velocity=[1.0, 1.5, 2.0], acceleration=(-4.0, 6.0), jerk=30.0)
    whole = jtotp.retime(jtotp.SampledPath(s, q, dq, ddq), lim, backend="highs")
    assert whole.ok, whole.message
    u = np.diff(whole.x) / (2 * np.diff(s))

    def part(sl, lo, hi):
        return jtotp.SampledPath((s[sl] - lo) / (hi - lo), q[sl], dq[sl] * (hi - lo), ddq[sl] * (hi - lo) ** 2)

    joins = []
    for k in range(10, 391, 5):
        qd, qdd = dq[k] * np.sqrt(whole.x[k]), ddq[k] * whole.x[k] + dq[k] * 0.5 * (u[k - 1] + u[k])
        first, second = part(slice(0, k + 1), 0.0, s[k]), part(slice(k, None), s[k], 1.0)
        one = jtotp.retime(first, lim, end_velocity=qd, end_acceleration=qdd, backend="highs")
        row = dict(k=k)
        if one.ok:
            a_end = first.ddq[-1] * one.x[-1] + first.dq[-1] * one.end_sddot[1]
            two = jtotp.retime(second, lim, start_velocity=one.qd[-1], start_acceleration=a_end, backend="highs")
            if two.ok:
                row.update(outcome="OK", total_over_whole=(float(one.duration) + float(two.duration))
                           / float(whole.duration))
            else:
                row.update(outcome=classify(two.message), segment="second", message=two.message)
        else:
            row.update(outcome=classify(one.message), segment="first", message=one.message)
        joins.append(row)
        print(k, row["outcome"], row.get("total_over_whole", row.get("message")), flush=True)
    counts = {}
    for r in joins:
        counts[r["outcome"]] = counts.get(r["outcome"], 0) + 1
    ok = [r["total_over_whole"] for r in joins if r["outcome"] == "OK"]
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=HERE).stdout.strip()
    out = dict(command="python benchmarks/bench_joins.py", commit=commit, joins=len(joins), counts=counts,
               total_over_whole=dict(min=min(ok), max=max(ok)) if ok else None, rows=joins)
    pathlib.Path(args.out).write_text(json.dumps(out, indent=1))
    print(json.dumps(dict(counts=counts, total_over_whole=out["total_over_whole"])))


if __name__ == "__main__":
    main()
