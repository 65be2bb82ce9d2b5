"""Where the dense check's cost comes from (issue 23): the motion time of each row set, and where the samples
exceed the limits before the repair.

On the 16 bundled paths (bundled robot, data-sheet limits, N = 100, HiGHS), against the unchecked solve with the
paper's rows on equal steps (`jerk_sides="forward"`, the reference of issue 23's +1%):

- motion time (median and max over the paths, in %) and worst 1 kHz sample ratio per limit kind of: the paper's
  rows on the dense check's grid (graded at the ends), the "both" rows there (what the dense check solves first),
  and the same two without the torque-rate limit (against the paper's rows without it);
- every 1 kHz sample of the "both" solve over 1 + `--over` (default 0.02) of a limit, split by whether it lies
  within one grid step (in s) of an interior knot of the path's cubic spline, where q''' jumps: the torque rate
  dT/dt holds c'(s) sdot^3 with c = M q'' + C q', so it jumps there too, inside a segment, where no row sees it;
  beside them, the share of all samples that lie that close to a knot.

    python benchmarks/dense_sources.py [--over 0.02] [--out results/dense_sources.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import subprocess

import numpy as np

import jtotp
from jtotp import trajectory
from jtotp.examples import example_paths
from jtotp.path import graded_grid

HERE = pathlib.Path(__file__).parent


def worst_ratios(res) -> dict:
    out = {}
    for b in range(len(res)):
        for kind, v in res[b].check(1000.0).items():
            out[kind] = max(out.get(kind, 0.0), v["ratio"])
    return {k: round(v, 4) for k, v in out.items()}


def cost(res, ref) -> dict:
    """The motion time over the reference's, in %, over the paths where both are OK."""
    ok = np.asarray(res.ok) & np.asarray(ref.ok)
    extra = 100 * (np.asarray(res.duration)[ok] / np.asarray(ref.duration)[ok] - 1)
    return {"median_pct": float(np.median(extra)), "max_pct": float(extra.max()), "ok": int(ok.sum())}


def near_knot(s, knots, s_grid):
    """Whether each sample's s (M,) lies within one grid step (its own segment's) of an interior spline knot."""
    if not len(knots):
        return np.zeros(len(s), bool)
    seg = np.clip(np.searchsorted(s_grid, s) - 1, 0, len(s_grid) - 2)
    return np.min(np.abs(knots[None, :] - s[:, None]), axis=1) < np.diff(s_grid)[seg]


def excess_near_knots(res, over: float) -> dict:
    """The samples over 1 + over of a limit, by kind, within one grid step of an interior spline knot or not;
    `all_samples_near_knot`: the share of all samples that lie there (what a count without a cause would give)."""
    counts, near_all, total = {}, 0, 0
    for b in range(len(res)):
        r = res[b]
        samples = trajectory.sample(r, 1000.0)
        # trajectory's per-sample ratios (the public `check` gives only each kind's worst)
        ratios = trajectory._ratios(r, samples)
        near = near_knot(samples.s, np.asarray(r.knots)[1:-1], np.asarray(r.s))
        near_all, total = near_all + int(near.sum()), total + len(near)
        for kind, (ratio, _) in ratios.items():
            worst = ratio.max(axis=1)
            c = counts.setdefault(kind, {"near_knot": 0, "near_knot_worst": 0.0, "elsewhere": 0,
                                         "elsewhere_worst": 0.0})
            for i in np.flatnonzero(worst > 1 + over):
                side = "near_knot" if near[i] else "elsewhere"
                c[side] += 1
                c[side + "_worst"] = round(max(c[side + "_worst"], float(worst[i])), 4)
    counts = {k: c for k, c in counts.items() if c["near_knot"] or c["elsewhere"]}
    return dict(counts, all_samples_near_knot=round(near_all / max(total, 1), 4))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--over", type=float, default=0.02)
    ap.add_argument("--out", default=str(HERE / "results" / "dense_sources.json"))
    args = ap.parse_args()
    robot = jtotp.Robot.default()
    paths = example_paths()
    kw = dict(robot=robot, backend="highs")
    rows = []
    for name, limits in (("data sheet", robot.limits),
                         ("data sheet without the torque-rate limit", dataclasses.replace(robot.limits,
                                                                                          torque_rate=None))):
        paper = jtotp.retime(paths, limits, jerk_sides="forward", **kw)
        grid = graded_grid(100)  # the dense check's grid, graded at the ends
        row = {"limits": name, "paper_equal_steps": {"worst_ratio": worst_ratios(paper)}}
        for sides in ("forward", "both"):
            res = jtotp.retime(paths, limits, jerk_sides=sides, grid=grid, **kw)
            row[f"{sides}_graded"] = dict(cost(res, paper), worst_ratio=worst_ratios(res))
            if sides == "both":
                row["both_graded"]["excess_samples"] = excess_near_knots(res, args.over)
        rows.append(row)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=HERE).stdout.strip()
    doc = {"commit": commit, "command": "python benchmarks/dense_sources.py" +
           (f" --over {args.over}" if args.over != ap.get_default("over") else ""),
           "paths": len(paths), "n_grid": 100, "backend": "highs", "rows": rows}
    pathlib.Path(args.out).write_text(json.dumps(doc, indent=1))
    for row in rows:
        print(row["limits"])
        for key in ("forward_graded", "both_graded"):
            r = row[key]
            print(f"  {key}: T {r['median_pct']:+.2f}% median (max {r['max_pct']:+.2f}%), worst {r['worst_ratio']}")
        excess = dict(row["both_graded"]["excess_samples"])
        share = excess.pop("all_samples_near_knot")
        for kind, c in excess.items():
            print(f"  both_graded samples over {1 + args.over:g} ({kind}): {c['near_knot']} within a grid step of a "
                  f"knot (worst {c['near_knot_worst']}), {c['elsewhere']} elsewhere (worst {c['elsewhere_worst']}); "
                  f"{100 * share:.1f}% of all samples lie that close to a knot")


if __name__ == "__main__":
    main()
