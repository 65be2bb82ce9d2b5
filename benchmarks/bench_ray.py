"""Ray against plain `retime` (issue 25), warm: the same paths with HiGHS on one and two single-thread Ray actors
(`jtotp.distributed.retime_ray`, shards of --shard paths), and `jtotp.retime` in this process with 1 and 2 HiGHS
threads (equal cores). Also the round trip of an empty actor call, and the bytes per path of a shard's input and
result as Ray ships them (pickled), and the overhead of one task (a one-path shard on an actor against the same
`retime` here, medians of 30), for the README's cluster sizing.

Run: python benchmarks/bench_ray.py [--paths 1024] [--n-grid 50] [--shard 64] [--repeats 2]. Each case warms up
first (64 paths here, or a shard on each of its actors), then the cases run in turn, --repeats rounds; each case's best run counts (the machine may be shared: the load average is
recorded around each run). Writes results/ray.json.
"""

import argparse
import dataclasses
import json
import os
import pathlib
import pickle
import platform
import sys
import time

import numpy as np
import ray

import jtotp
from jtotp import distributed

HERE = pathlib.Path(__file__).parent
sys.path.insert(0, str(HERE))
from bench_ipm import candidate_paths  # noqa: E402


def timed(f, repeats):
    runs = []
    for _ in range(repeats):
        load = os.getloadavg()[0]
        t0 = time.perf_counter()
        out = f()
        runs.append(dict(seconds=time.perf_counter() - t0, load_before=load, load_after=os.getloadavg()[0]))
    return out, runs


SPIN = "import time; t = time.perf_counter(); x = sum(range(30_000_000)); print(time.perf_counter() - t)"


def contention() -> float:
    """Time of two busy processes at once over one alone: 1 on an idle 2-core machine, 2 when it gives one core."""
    import subprocess

    spin = lambda n: [subprocess.Popen([sys.executable, "-c", SPIN], stdout=subprocess.PIPE, text=True)
                      for _ in range(n)]
    alone = float(spin(1)[0].communicate()[0])
    return max(float(p.communicate()[0]) for p in spin(2)) / alone


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--paths", type=int, default=1024)
    ap.add_argument("--n-grid", type=int, default=50)
    ap.add_argument("--shard", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    robot = jtotp.Robot.default()
    paths = candidate_paths(args.paths)
    limits = robot.limits.replace(jerk=np.full(7, 1000.0), torque_rate=None)
    kw = dict(n_grid=args.n_grid, backend="highs")
    before = contention()
    ray.init(num_cpus=2, include_dashboard=False)
    cases = {
        "local_1_thread": lambda w: jtotp.retime(w, limits, robot=robot, workers=1, **kw),
        "local_2_threads": lambda w: jtotp.retime(w, limits, robot=robot, workers=2, **kw),
        "ray_1_actor": lambda w: distributed.retime_ray(w, limits, robot=robot, shard=args.shard, actors=1, **kw),
        "ray_2_actors": lambda w: distributed.retime_ray(w, limits, robot=robot, shard=args.shard, actors=2, **kw),
    }
    robot_ref = ray.put(robot)
    kw1 = dict(kw, workers=1)

    def warm(name):
        """Compiled (or loaded) programs in this process, or in every actor of the case (a shard each)."""
        if name.startswith("local"):
            return cases[name](paths[:64])
        pool = distributed._pool(ray, int(name.split("_")[1]), 1, 0, args.paths)
        ray.get([a.retime.remote(paths[:args.shard], limits, robot_ref, kw1) for a in pool])

    for name in cases:
        warm(name)
    runs, results = {name: [] for name in cases}, {}
    for _ in range(args.repeats):  # the cases in turn, so that a change of the machine's load meets them all
        for name, f in cases.items():
            results[name], run = timed(lambda: f(paths), 1)
            runs[name] += run
    out = {}
    for name in cases:
        best = min(r["seconds"] for r in runs[name])
        out[name] = dict(runs=runs[name], best_s=best, paths_per_s=args.paths / best)
        print(f"{name}: {best:.2f} s, {args.paths / best:.1f} paths/s (loads "
              f"{[round(r['load_before'], 2) for r in runs[name]]})", flush=True)
    ref = results["local_1_thread"]
    for name, res in results.items():
        assert np.array_equal(res.status, ref.status), name
        out[name]["max_abs_dT_vs_local"] = float(np.nanmax(np.abs(res.duration - ref.duration)))
    actor = distributed._pool(ray, 1, 1, 0, 1)[0]
    ray.get(actor.ping.remote())
    t0 = time.perf_counter()
    for _ in range(200):
        ray.get(actor.ping.remote())
    ping = (time.perf_counter() - t0) / 200
    one = lambda f: np.median([timed(f, 1)[1][0]["seconds"] for _ in range(30)])
    task = one(lambda: ray.get(actor.retime.remote(paths[:1], limits, robot_ref, kw1))) - one(
        lambda: jtotp.retime(paths[:1], limits, robot=robot, **kw1))
    shard = dataclasses.replace(results["ray_1_actor"], robot=None)
    n_shards = -(-args.paths // args.shard)
    summary = dict(
        speedup_2_actors_vs_1=out["ray_1_actor"]["best_s"] / out["ray_2_actors"]["best_s"],
        overhead_ray_1_vs_local_1=out["ray_1_actor"]["best_s"] / out["local_1_thread"]["best_s"] - 1,
        overhead_ray_2_vs_local_2=out["ray_2_actors"]["best_s"] / out["local_2_threads"]["best_s"] - 1,
        seconds_per_path_1_thread=out["local_1_thread"]["best_s"] / args.paths,
        ping_round_trip_s=ping,
        overhead_per_task_s=task,
        overhead_per_shard_s=(out["ray_1_actor"]["best_s"] - out["local_1_thread"]["best_s"]) / n_shards,
        bytes_in_per_path=len(pickle.dumps(paths)) / args.paths,
        bytes_out_per_path=len(pickle.dumps(shard)) / args.paths,
    )
    summary["contention_before_after"] = [before, contention()]
    print(json.dumps(summary, indent=1))
    doc = dict(paths=args.paths, n_grid=args.n_grid, shard=args.shard, repeats=args.repeats,
               limits="data sheet velocity/acceleration/torque, jerk 1000, no torque rate", backend="highs",
               cpus=os.cpu_count(), machine=platform.processor() or platform.machine(), ray=ray.__version__,
               note="this 2-core machine is shared with other work: see each run's load average and "
                    "summary.contention_before_after (two busy processes' time over one's: 1 idle, 2 one core)",
               cases=out, summary=summary)
    (HERE / "results").mkdir(exist_ok=True)
    (HERE / "results" / "ray.json").write_text(json.dumps(doc, indent=1) + "\n")
    distributed.release()
    ray.shutdown()


if __name__ == "__main__":
    main()
