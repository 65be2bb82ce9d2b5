"""Command line: `jtotp demo` (or `python -m jtotp demo`) retimes the bundled example paths."""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np


def _demo(args) -> int:
    import jtotp
    from jtotp.examples import example_paths

    robot = jtotp.Robot.default()
    paths = example_paths()
    full = robot.limits  # data sheet: velocity, acceleration, jerk, torque, torque rate
    rows = []
    for label, limits in (("no jerk / torque-rate limit", full.replace(jerk=None, torque_rate=None)),
                          ("jerk + torque-rate limited", full)):
        jtotp.retime(paths, limits, n_grid=args.n_grid, robot=robot)  # compile the JAX stage outside the timing
        t0 = time.perf_counter()
        res = jtotp.retime(paths, limits, n_grid=args.n_grid, robot=robot)
        rows.append((label, res, time.perf_counter() - t0))
    print(f"{len(paths)} bundled paths on the bundled Franka Panda (7 joints), data-sheet limits "
          f"(velocity, acceleration, torque; then jerk and torque rate too), N = {args.n_grid}")
    print(f"{'path':>4}  {'T 2nd order [s]':>15}  {'T 3rd order [s]':>15}  {'+%':>6}  {'status':>6}  {'LPs':>4}  "
          f"{'max |tau|/limit':>15}")
    free, jerk = rows[0][1], rows[1][1]
    for b in range(len(paths)):
        rise = 100 * (jerk.duration[b] / free.duration[b] - 1)
        load = np.max(np.abs(jerk.tau[b]) / np.asarray(full.torque))
        print(f"{b:4d}  {free.duration[b]:15.4f}  {jerk.duration[b]:15.4f}  {rise:6.2f}  "
              f"{jtotp.Status(jerk.status[b]).name:>6}  {jerk.iterations[b]:4d}  {load:15.3f}")
    for label, res, elapsed in rows:
        print(f"{label}: {len(paths) / elapsed:.1f} paths/s ({1e3 * elapsed / len(paths):.2f} ms per path), "
              f"{int(np.sum(res.ok))}/{len(paths)} OK")
    return 0 if all(np.all(r.ok) for _, r, _ in rows) else 1


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="jtotp", description="Jerk-limited time-optimal retiming of robot paths.")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="retime the bundled example paths with and without jerk limits",
                          description="Retime the bundled example paths. Example: jtotp demo --n-grid 200")
    demo.add_argument("--n-grid", type=int, default=100, help="grid segments in s (default 100)")
    demo.set_defaults(func=_demo)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
