"""Time to first result (issue 22): what a user meets cold, each case in a fresh process, wall time from the
process's start (interpreter, imports and compilation included) to the result.

1. `retime` of 256 bundled-robot candidate paths (data-sheet velocity, acceleration and torque limits, jerk
   1000, N = 100), with an empty jtotp cache: backend="highs", then the default backend (which solves with HiGHS
   and compiles the IPM in a background process, see README); then, once that background compilation ended
   (its wait is reported), the default backend again in a second process on the same cache. The first two run
   alternated, three times each (once with --quick), each on an empty cache of its own: the median's wall time
   and the spread are reported, and the ratio of the medians.
2. `jax.value_and_grad(motion_time)` on one bundled path with torque and jerk limits: the first step in a fresh
   process (empty cache), then a 16-step descent on varying waypoints in the same process (each later step's
   time, median and worst). Twice: bundled path 0 with the data sheet's torque limits, which no row reaches
   (none of the 16 bundled paths' torque rows is active at jerk 1000, so the step needs no reverse pass through
   MJX); and "active torque", path 5 with half of them, where torque rows are active and the step runs (and
   first compiles) that pass. The first process's forward solves are HiGHS's (the IPM's tuned program is not on
   disk yet; its first step starts that compilation in the background); each case then runs again in a second
   process on the same cache once that compilation ended, where the default backend solves with the IPM.

Run: python benchmarks/bench_first_call.py [--quick] (quick: B = 64 and 8 descent steps). Writes
results/raw/first_call.json (or into --out), where `run.py` reads it. Timings vary with the machine's load: the cases run one after another, each alone.
"""

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

HERE = pathlib.Path(__file__).parent

RETIME = """
import sys, time
t0 = time.perf_counter()
import numpy as np, jtotp
sys.path.insert(0, {here!r})
from bench_ipm import candidate_paths
robot = jtotp.Robot.default()
paths = candidate_paths({b})
limits = robot.limits.replace(jerk=1000.0, torque_rate=None)
t1 = time.perf_counter()
res = jtotp.retime(paths, limits, robot=robot, backend={backend!r})
t2 = time.perf_counter()
print({{"import_s": t1 - t0, "retime_s": t2 - t1, "ok": int(res.ok.sum()), "n": len(paths),
        "solver": "ipm" if "Newton" in res.message[0] else "highs", "sum_T": float(res.duration.sum())}})
"""

GRADIENT = """
import sys, time
t0 = time.perf_counter()
import numpy as np, jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
import jtotp
from jtotp.examples import example_paths
robot = jtotp.Robot.default()
limits = robot.limits.replace(jerk=np.full(7, 1000.0), torque_rate=None, torque={scale} * robot.limits.torque)
w0 = jnp.asarray(example_paths()[{path}])
step = jax.value_and_grad(lambda w: jtotp.motion_time(w, limits, robot=robot))
rng = np.random.default_rng(0)
times = []
for k in range({steps} + 1):
    w = w0.at[1:-1].add(jnp.asarray(rng.normal(0, 0.02, (w0.shape[0] - 2, w0.shape[1]))) * (k > 0))
    t1 = time.perf_counter()
    T, g = step(w)
    g.block_until_ready()
    times.append(time.perf_counter() - t1)
print({{"import_s": t1 - t0 - sum(times[:-1]), "first_s": times[0], "later_s": times[1:], "T": float(T)}})
"""


def child(code, cache, env=None, cwd=None):
    """Runs code in a fresh interpreter with JTOTP_CACHE_DIR=cache (in `cwd`: `python -c` puts the working folder
    first on the path); its printed dict and the wall time."""
    env = dict(os.environ, JTOTP_CACHE_DIR=str(cache), **(env or {}))
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=cwd, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    return {**eval(out.stdout.strip().splitlines()[-1]), "wall_s": wall}


def wait_background(cache, limit=900.0):
    """Waits (at most `limit` s) until no background compilation runs in `cache`; returns the seconds waited."""
    t0 = time.perf_counter()
    while list(cache.glob("*.compiling")) and time.perf_counter() - t0 < limit:
        time.sleep(1.0)
    return time.perf_counter() - t0


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", default=str(HERE / "results" / "raw"))
    args = parser.parse_args()
    b, steps, repeats = (64, 8, 1) if args.quick else (256, 16, 3)
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        # alternated (ABBA...), each run in a fresh process on an empty cache of its own: single pairs of the same
        # HiGHS solves differed either way by more than the ratio asked for (the machine's swings)
        runs = {"highs, empty cache": [], "default, empty cache": []}
        for rep in range(repeats):
            order = (("highs", "highs, empty cache"), (None, "default, empty cache"))[::1 if rep % 2 == 0 else -1]
            for backend, name in order:
                cache = tmp / f"{name}-{rep}"
                runs[name].append(child(RETIME.format(here=str(HERE), b=b, backend=backend), cache))
                print(name, rep, runs[name][-1], flush=True)
                if backend is None:  # its background compilation ends before the next run starts
                    waited = wait_background(cache)
                    if rep == 0:
                        rows["background compile, waited"] = {
                            "wall_s": waited, "programs": sorted(p.name.split("-")[0] for p in cache.glob("*.bin"))}
        for name, values in runs.items():
            ranked = sorted(values, key=lambda run: run["wall_s"])  # the median run, and the spread
            rows[name] = {**ranked[len(ranked) // 2], "wall_min_s": ranked[0]["wall_s"],
                          "wall_max_s": ranked[-1]["wall_s"], "runs": values}
        # a second process on the first default run's cache, once its background compilation ended
        rows["default, second process"] = child(RETIME.format(here=str(HERE), b=b, backend=None),
                                                tmp / "default, empty cache-0")
        print("default, second process", rows["default, second process"], flush=True)
        grads = {}
        for name, path, scale in (("gradient", 0, 1.0), ("gradient, active torque", 5, 0.5)):
            code = GRADIENT.format(steps=steps, path=path, scale=scale)
            grads[name] = child(code, tmp / name)
            print(name, grads[name], flush=True)
            waited = wait_background(tmp / name)
            grads[name + ", second process"] = {**child(code, tmp / name), "background_wait_s": waited}
    for name, grad in grads.items():
        later = sorted(grad["later_s"])
        grad.update(later_median_s=later[len(later) // 2], later_max_s=later[-1])
        print(name, grad)
    summary = dict(B=b, steps=steps, retime=rows, **grads,
                   ratio_default_to_highs=rows["default, empty cache"]["wall_s"] / rows["highs, empty cache"]["wall_s"],
                   command="python benchmarks/bench_first_call.py" + (" --quick" if args.quick else ""))
    out = pathlib.Path(args.out) / ("first_call_quick.json" if args.quick else "first_call.json")
    out.write_text(json.dumps(summary, indent=1))
    print(f"written to {out}")


if __name__ == "__main__":
    main()
