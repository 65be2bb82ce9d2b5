"""Core retimer benchmark: time per path and LP iterations next to toppra (second order) on the same paths.

Cases of the core issue: 7-DOF random paths, v = 2, a = 10, waypoints in [-2, 2] and [-0.2, 0.2], N = 100;
jerk-free and jerk in {100, 1000, 10000}. toppra (seidel, Interpolation) solves the jerk-free problem only.
Run: python benchmarks/bench_core.py [--paths 32] [--workers 1]
"""

import argparse
import json
import pathlib
import time

import jax
import numpy as np

import jtotp
from suite import chord_knots


def toppra_setup(wp, knots, s, v, a):
    import toppra
    import toppra.algorithm as ta
    import toppra.constraint as tc

    dof = wp.shape[1]
    cons = [tc.JointVelocityConstraint(np.tile([[-v, v]], (dof, 1))),
            tc.JointAccelerationConstraint(np.tile([[-a, a]], (dof, 1)),
                                           discretization_scheme=tc.DiscretizationType.Interpolation)]
    return ta.TOPPRA(cons, toppra.SplineInterpolator(knots, wp), gridpoints=s, solver_wrapper="seidel")


def main():
    jax.config.update("jax_enable_x64", True)
    ap = argparse.ArgumentParser()
    ap.add_argument("--paths", type=int, default=32)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--n-grid", type=int, default=100)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    s = np.linspace(0, 1, args.n_grid + 1)
    out = []
    for scale in (2.0, 0.2):
        wps = rng.uniform(-scale, scale, (args.paths, 5, 7))
        knots = chord_knots(wps)  # numpy, before the clock: toppra's timed work is its own
        toppra_setup(wps[0], knots[0], s, 2.0, 10.0).compute_parameterization(0, 0)  # warm-up
        t0 = time.perf_counter()
        for w, kn in zip(wps, knots):
            toppra_setup(w, kn, s, 2.0, 10.0).compute_parameterization(0, 0)
        t_toppra = (time.perf_counter() - t0) / args.paths
        for jerk in (None, 100.0, 1000.0, 10000.0):
            lim = jtotp.Limits(velocity=2.0, acceleration=10.0, jerk=jerk)
            jtotp.retime(wps, lim, n_grid=args.n_grid, workers=args.workers)  # compile outside the timing
            t0 = time.perf_counter()
            res = jtotp.retime(wps, lim, n_grid=args.n_grid, workers=args.workers)
            t = (time.perf_counter() - t0) / args.paths
            row = dict(scale=scale, jerk=jerk, ms_per_path=1e3 * t, toppra_ms_per_path=1e3 * t_toppra,
                       ratio_to_toppra=t / t_toppra, lps_mean=float(res.iterations.mean()),
                       lps_max=int(res.iterations.max()), ok=int(res.ok.sum()), paths=args.paths)
            out.append(row)
            print(f"scale {scale:3.1f} jerk {str(jerk):>7}: {row['ms_per_path']:7.2f} ms/path, "
                  f"LPs mean {row['lps_mean']:.1f} max {row['lps_max']:3d}, OK {row['ok']}/{args.paths}; "
                  f"toppra {row['toppra_ms_per_path']:.2f} ms/path (x{row['ratio_to_toppra']:.1f})")
    res_dir = pathlib.Path(__file__).parent / "results"
    res_dir.mkdir(exist_ok=True)
    (res_dir / "core.json").write_text(json.dumps(dict(workers=args.workers, n_grid=args.n_grid, rows=out), indent=1))


if __name__ == "__main__":
    main()
