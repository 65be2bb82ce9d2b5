"""Loop trips of one vmapped chunk (device-independent): how many Newton-step iterations and subproblem rounds a
chunk of B paths runs, against the per-path Newton steps, for several `share`s (issue #26). On an accelerator
each trip costs a latency whatever B is, so these counts, times a trip's latency (gpu_probe.py), predict the
chunk's time. Runs on a CPU: python benchmarks/chunk_trips.py --chunk 256 --shares 0.03125 0.125 0.25 0.5
Writes results/chunk_trips.json (or --out).
"""
import argparse
import json
import pathlib
import sys
import time

import jax
import numpy as np

import jtotp
from jtotp import ipm

sys.path.insert(0, str(pathlib.Path(__file__).parent))
import bench_gpu  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--chunk", type=int, default=256)
    ap.add_argument("--shares", type=float, nargs="*", default=[1 / 32, 1 / 8, 1 / 4, 1 / 2])
    ap.add_argument("--jerks", type=float, nargs="*", default=[1000.0, 100.0])
    ap.add_argument("--solver", default="cr")
    ap.add_argument("--commit", default="unknown")
    ap.add_argument("--out", default=str(pathlib.Path(__file__).parent / "results"))
    args = ap.parse_args()
    robot = jtotp.Robot.default()
    result = dict(device=jax.devices()[0].device_kind, jax_version=jax.__version__, commit=args.commit,
                  command="python " + " ".join(sys.argv), rows=[])
    arrays = {j: ipm.pack(bench_gpu.problems(bench_gpu.random_paths(args.chunk, 31), bench_gpu.limits_of(robot, j),
                                             robot), device=False).arrays for j in args.jerks}
    for share in args.shares:
        for jerk in args.jerks:
            t0 = time.perf_counter()
            out = ipm.IpmBackend(chunk=args.chunk, share=share, solver=args.solver).solve_packed(arrays[jerk])
            row = dict(jerk=jerk, B=args.chunk, share=share, solver=args.solver, wall_s=time.perf_counter() - t0,
                       ok=int(out["ok"].sum()), newton_mean=float(np.mean(out["newton"])),
                       newton_max=int(np.max(out["newton"])), chunk_steps=int(np.max(out["chunk_steps"])),
                       chunk_rounds=int(np.max(out["chunk_rounds"])))
            print(json.dumps(row), flush=True)
            result["rows"].append(row)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "chunk_trips.json").write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
