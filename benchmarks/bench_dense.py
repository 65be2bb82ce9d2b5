"""Issue 23's figures: the cost of the dense check (`retime(..., dense_check=1000.0)`) in time and in motion time.

For each backend, on the given paths (default: the 16 bundled ones, `--candidates B` for B candidate paths of
`suite.candidate_paths`), bundled robot, data-sheet limits, N = 100: the warm call with the dense check against
the same call without it and the unchecked `jerk_sides="both"` solve it starts from (on its grid, graded at the
ends: `jtotp.path.graded_grid`; each warmed on its exact batch
first; alternated repeats, median and spread), the
motion times against the unchecked solve with the paper's rows (`jerk_sides="forward"`, its distribution), the
worst dense ratio before (the unchecked `jerk_sides="both"` solve) and after, and the re-solves per path.

    python benchmarks/bench_dense.py [--backend highs ipm] [--candidates 256] [--repeats 3] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import time

import numpy as np

import jtotp
from jtotp.examples import example_paths

HERE = pathlib.Path(__file__).parent


def worst_dense(res) -> float:
    return max(max(v["ratio"] for v in res[b].check(1000.0).values()) for b in range(len(res)))


def measure(paths, robot, backend: str, repeats: int) -> dict:
    limits = robot.limits
    kw = dict(robot=robot, backend=backend)
    if backend == "ipm":
        jtotp.retime(paths, limits, **kw)
        jtotp.wait_compiled(600)  # the tuned program, as a warm user's process has it
    paper = jtotp.retime(paths, limits, jerk_sides="forward", **kw)
    checked = jtotp.retime(paths, limits, dense_check=1000.0, **kw)
    grid = np.asarray(checked.s)  # the dense check's grid (graded at the ends: `jtotp.path.graded_grid`)
    both = jtotp.retime(paths, limits, jerk_sides="both", grid=grid, **kw)
    jtotp.wait_compiled(600)  # the tuned programs of the 'both' rows and of the re-solves' batch shapes too
    both_s, paper_s, dense_s = [], [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jtotp.retime(paths, limits, **kw)  # the same call without the dense check (the paper's rows)
        paper_s.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        jtotp.retime(paths, limits, jerk_sides="both", grid=grid, **kw)  # the solve the dense check starts from
        both_s.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        checked = jtotp.retime(paths, limits, dense_check=1000.0, **kw)
        dense_s.append(time.perf_counter() - t0)
    ok = np.asarray(checked.ok) & np.asarray(paper.ok) & np.asarray(both.ok)
    extra = 100 * (checked.duration[ok] / paper.duration[ok] - 1)
    pct = lambda q, v=extra: float(np.percentile(v, q))
    extra_both = 100 * (both.duration[ok] / paper.duration[ok] - 1)
    return {"backend": backend, "paths": len(paths), "ok": int(ok.sum()),
            "grid_first_steps": np.diff(grid)[:4].tolist(),
            "paper_ms_per_path": 1e3 * float(np.median(paper_s)) / len(paths),
            "both_ms_per_path": 1e3 * float(np.median(both_s)) / len(paths),
            "dense_ms_per_path": 1e3 * float(np.median(dense_s)) / len(paths),
            "ratio": float(np.median(dense_s) / np.median(paper_s)),
            "ratio_to_both": float(np.median(dense_s) / np.median(both_s)),
            "spread_s": {"paper": [min(paper_s), max(paper_s)], "both": [min(both_s), max(both_s)],
                         "dense": [min(dense_s), max(dense_s)]},
            "T_over_paper_forward_pct": {"median": pct(50), "min": pct(0), "p90": pct(90), "max": pct(100)},
            "T_both_over_paper_forward_pct": {"median": pct(50, extra_both), "max": pct(100, extra_both)},
            "worst_dense_ratio_before": worst_dense(both), "worst_dense_ratio_after": float(np.nanmax(checked.dense_ratio)),
            "rounds": np.asarray(checked.dense_rounds).tolist()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--backend", nargs="+", default=["highs", "ipm"])
    ap.add_argument("--candidates", type=int, default=0, help="B candidate paths instead of the 16 bundled ones")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(HERE / "results" / "dense.json"))
    args = ap.parse_args()
    robot = jtotp.Robot.default()
    if args.candidates:
        from suite import candidate_paths
        paths = candidate_paths(args.candidates)
    else:
        paths = example_paths()
    rows = [measure(paths, robot, b, args.repeats) for b in args.backend]
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=HERE).stdout.strip()
    # the threads: retime's default workers (every core this process may run on) for HiGHS and the IPM
    doc = {"commit": commit, "threads": len(os.sched_getaffinity(0)), "command": "python benchmarks/bench_dense.py " + " ".join(
        f"--{k} {' '.join(map(str, v)) if isinstance(v, list) else v}" for k, v in vars(args).items()
        if k != "out" or v != ap.get_default("out")),
        "rows": rows}
    pathlib.Path(args.out).write_text(json.dumps(doc, indent=1))
    for r in rows:
        t = r["T_over_paper_forward_pct"]
        print(f"{r['backend']}: {r['paths']} paths, dense check {r['dense_ms_per_path']:.1f} ms/path against "
              f"{r['paper_ms_per_path']:.1f} without it ({r['ratio']:.2f}x; {r['ratio_to_both']:.2f}x the "
              f"jerk_sides='both' solve); T over the paper's rows: median {t['median']:+.2f}%, "
              f"max {t['max']:+.2f}%; worst dense ratio {r['worst_dense_ratio_before']:.3f} -> "
              f"{r['worst_dense_ratio_after']:.4f}; re-solves {min(r['rounds'])}-{max(r['rounds'])}")


if __name__ == "__main__":
    main()
