"""Batch throughput (the batch-engine issue): jtotp against toppra on the same paths, stage times, scaling in N.

Case 1 (paper-like): the bundled Panda, B in {1, 16, 64, 256, 1024} candidate paths (the bundled ones with
normal noise of 0.05 rad per waypoint), N = 100, velocity/acceleration/torque limits from the model, jerk 1000.
jtotp (HiGHS backend, `--workers` threads; and the IPM backend, all cores) against toppra (second order only: velocity,
acceleration, and torque through its inverse-dynamics constraint with MuJoCo C's mj_rne) in the same process;
the IPM and toppra are timed as the median of REPEATS alternated runs, HiGHS once.
Stage times come from a single-thread profile of B = 64 (cProfile, by function). Peak memory is the process's
maximum resident set size.
Case 3: time per path against N in {50, ..., 2000} (16 paths, kinematic v/a/j limits of the core issue, jerk
1000), and the fitted exponent of time per path ~ N^p.

Run: python benchmarks/bench_batch.py [--sizes 1 16 64 256 1024] [--grids 50 100 200 400 1000 2000]
Writes results/batch.json and batch.md.
"""

import argparse
import cProfile
import json
import pathlib
import pstats
import resource
import time

import jax
import numpy as np

import jtotp
from bench_ipm import candidate_paths  # the same candidate paths in both benchmarks
from suite import Toppra, chord_knots


def toppra_time(peer, paths):
    """(seconds, durations) of toppra (`suite.Toppra`: its own work only, the knots computed before its clock)."""
    return peer(paths, chord_knots(paths))


STAGES = {"LP solve (HiGHS run)": ("highspy._core.run",),
          "LP assembly": ("highspy._core.addRows", "highspy._core.addVars", "highspy._core.changeColsCost"),
          "line search": ("_line_search",), "JAX stage (spline, MJX)": ("_sample",)}
# plus the cumulative time of the numpy-side row building and in-place updates (they call no other stage)
ASSEMBLY_CUM = ("_problems", "_second_rows", "_third_rows", "_cut_rows", "_relinearise")


def stage_profile(robot, limits, b):
    paths = candidate_paths(b, seed=3)
    jtotp.retime(paths, limits, robot=robot, workers=1, backend="highs")
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.runcall(jtotp.retime, paths, limits, robot=robot, workers=1, backend="highs")
    total = time.perf_counter() - t0
    stats = pstats.Stats(prof).stats
    out = {}
    match = lambda name, names: any(n in name for n in names)
    for stage, names in STAGES.items():
        # tottime of the HiGHS calls; cumtime for the stage entry points, which contain no other stage
        key = "cum" if stage in ("line search", "JAX stage (spline, MJX)") else "tot"
        out[stage] = sum((v[3] if key == "cum" else v[2]) for (f, _, name), v in stats.items() if match(name, names))
    out["LP assembly"] += sum(v[3] for (f, _, name), v in stats.items() if name in ASSEMBLY_CUM)
    out["other (loop, cuts, results)"] = total - sum(out.values())
    return {k: 1e3 * v / b for k, v in out.items()}, 1e3 * total / b


REPEATS = 3  # the IPM and toppra: the median of this many alternated runs (run-to-run spread here: 10-30%)


def case1(robot, sizes, workers):
    limits = robot.limits.replace(jerk=1000.0, torque_rate=None)
    free = limits.replace(jerk=None)
    rows = []
    sheet = {k: np.asarray(getattr(free, k), float) for k in ("velocity", "acceleration", "torque")}
    peer = Toppra(sheet, True, 100)  # the bundled robot's torque rows; imported and warmed outside the timings
    for b in sizes:
        paths = candidate_paths(b)
        highs = dict(robot=robot, workers=workers, backend="highs")
        jtotp.retime(paths, limits, **highs)  # compiles the JAX stage for this B
        t0 = time.perf_counter()
        res = jtotp.retime(paths, limits, **highs)
        t_jtotp = time.perf_counter() - t0
        t0 = time.perf_counter()
        res_free = jtotp.retime(paths, free, **highs)
        t_free = time.perf_counter() - t0
        jtotp.retime(paths, limits, robot=robot, backend="ipm")  # compile for this B
        t_ipm, t_toppra = [], []
        for _ in range(REPEATS):  # alternated, so that the machine's drift meets both
            t0 = time.perf_counter()
            res_ipm = jtotp.retime(paths, limits, robot=robot, backend="ipm")
            t_ipm.append(time.perf_counter() - t0)
            t, d_toppra = toppra_time(peer, paths)
            t_toppra.append(t)
        t_ipm, t_toppra = float(np.median(t_ipm)), float(np.median(t_toppra))
        rows.append(dict(B=b, jtotp_ms=1e3 * t_jtotp / b, jtotp_jerk_free_ms=1e3 * t_free / b,
                         ipm_ms=1e3 * t_ipm / b, toppra_ms=1e3 * t_toppra / b,
                         throughput_vs_toppra=t_toppra / t_jtotp, ipm_throughput_vs_toppra=t_toppra / t_ipm,
                         ok=int(res.ok.sum()), ipm_ok=int(res_ipm.ok.sum()), lps_mean=float(res.iterations.mean()),
                         lps_max=int(res.iterations.max()),
                         T_jerk_over_toppra=float(np.nanmean(res.duration / d_toppra)),
                         T_free_over_toppra=float(np.nanmean(res_free.duration / d_toppra)),
                         peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024))
        print(rows[-1], flush=True)
    return rows


def case3(grids):
    limits = jtotp.Limits(velocity=2.0, acceleration=10.0, jerk=1000.0)
    wps = np.random.default_rng(0).uniform(-2, 2, (16, 5, 7))
    rows = []
    for n in grids:
        jtotp.retime(wps, limits, n_grid=n, workers=1, backend="highs")  # compiles the spline sampling for this N
        t0 = time.perf_counter()
        res = jtotp.retime(wps, limits, n_grid=n, workers=1, backend="highs")
        rows.append(dict(N=n, ms_per_path=1e3 * (time.perf_counter() - t0) / len(wps), ok=int(res.ok.sum()),
                         lps_mean=float(res.iterations.mean())))
        print(rows[-1], flush=True)
    ns, ms = np.array([r["N"] for r in rows]), np.array([r["ms_per_path"] for r in rows])
    exponent = float(np.polyfit(np.log(ns), np.log(ms), 1)[0])
    return rows, exponent


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="*", default=[1, 16, 64, 256, 1024])
    ap.add_argument("--grids", type=int, nargs="*", default=[50, 100, 200, 400, 1000, 2000])
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--out", default=str(pathlib.Path(__file__).parent / "results"))
    args = ap.parse_args()
    jax.config.update("jax_enable_x64", True)
    robot = jtotp.Robot.default()
    limits = robot.limits.replace(jerk=1000.0, torque_rate=None)
    stages, total = stage_profile(robot, limits, 64)
    print("stages (ms per path, 1 thread, B = 64):", stages, flush=True)
    rows1 = case1(robot, args.sizes, args.workers)
    rows3, exponent = case3(args.grids) if args.grids else ([], None)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "batch.json").write_text(json.dumps(dict(case1=rows1, stages_ms_per_path=stages, stages_total=total,
                                                    case3=rows3, exponent=exponent), indent=1))
    lines = ["# Batch throughput on this 2-core machine", "",
             "Case 1: bundled Panda, N = 100, model v/a/torque limits, jerk 1000; toppra: second order only.", "",
             "| B | jtotp HiGHS ms/path | jtotp IPM ms/path | jerk-free HiGHS ms/path | toppra ms/path | "
             "throughput vs toppra (HiGHS / IPM) | LPs mean/max | peak RSS MB |", "|---|---|---|---|---|---|---|---|"]
    for r in rows1:
        lines.append(f"| {r['B']} | {r['jtotp_ms']:.2f} | {r['ipm_ms']:.2f} | {r['jtotp_jerk_free_ms']:.2f} | "
                     f"{r['toppra_ms']:.2f} | {r['throughput_vs_toppra']:.2f}x / {r['ipm_throughput_vs_toppra']:.2f}x | "
                     f"{r['lps_mean']:.1f}/{r['lps_max']} | {r['peak_rss_mb']:.0f} |")
    lines += ["", "Stages (single thread, B = 64, ms per path, from a profile): " +
              ", ".join(f"{k} {v:.2f}" for k, v in stages.items()) + f"; total {total:.2f}"]
    if rows3:
        lines += ["", "Case 3: kinematic v/a/j, 16 paths, 1 thread; fitted exponent of ms/path ~ N^p: "
                  f"p = {exponent:.2f}", "", "| N | ms/path | LPs mean |", "|---|---|---|"]
        lines += [f"| {r['N']} | {r['ms_per_path']:.1f} | {r['lps_mean']:.1f} |" for r in rows3]
    (out / "batch.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
