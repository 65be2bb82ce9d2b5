"""The batched interior-point backend (`jtotp.IpmBackend`) against the HiGHS backend, and the JAX stage alone.

Paths: the bundled candidates with per-path noise (normal, 0.05 rad on every waypoint); the bundled Panda's
data-sheet velocity, acceleration and torque limits and jerk 100 or 1000 rad/s^3; N = 100.
- `--highs`: both backends on the same B paths in one process (ms per path, ratio, agreement of T).
- the IPM stage alone (rows already built): paths/s for each B, with compile time apart (first call minus
  a second call). For B above `--distinct`, `--distinct` problems are tiled (the same per-path work).
- `--jax-stage B`: spline sampling and MJX dynamics coefficients for B paths (the JAX stage of `retime`).
- `--grids N...`: the IPM stage's time per path against N (kinematic v/a/j limits, jerk 1000), fitted exponent.
Run here: python benchmarks/bench_ipm.py --highs 256 1024 --ipm 1000 --jax-stage 4096 --grids 50 100 200 400 1000 2000
Run on a GPU (see benchmarks/README.md): the same script, --ipm 1000 10000 100000.
Writes results/ipm_<device>.json (or into --out).
"""

import argparse
import json
import pathlib
import time

import jax
import numpy as np

import jtotp
from jtotp import ipm
from jtotp.limits import normalise

from jtotp import constraints, samples  # noqa: E402
from suite import candidate_paths  # noqa: E402,F401  (the candidate paths of every benchmark; bench_* import it here)


def problems(paths, limits, robot, n_grid=100):
    with jax.enable_x64(True):
        batch, _ = samples.sample(paths, None, n_grid, None, "not-a-knot", robot, True)
    bounds = normalise(limits, paths.shape[-1])
    tau = constraints.time_unit(batch, bounds)
    return constraints.batch_problems(batch, np.arange(len(paths)), bounds, tau, True)


def timed(f):
    t0 = time.perf_counter()
    out = jax.block_until_ready(f())
    return out, time.perf_counter() - t0


def ipm_stage(robot, jerk, sizes, distinct, chunk):
    lim = robot.limits.replace(torque_rate=None, jerk=jerk)
    n_distinct = min(max(sizes), distinct)
    t0 = time.perf_counter()
    packed = ipm.pack(problems(candidate_paths(n_distinct), lim, robot))
    build = time.perf_counter() - t0
    rows = []
    backend = ipm.IpmBackend(chunk=chunk)
    for b in sizes:
        reps = -(-b // n_distinct)
        arrays = {k: np.concatenate([v] * reps)[:b] for k, v in packed.arrays.items()}
        run = lambda: backend.solve_packed(arrays)
        _, first = timed(run)
        out, second = timed(run)
        rows.append(dict(jerk=jerk, B=b, distinct=min(b, n_distinct), compile_s=first - second, run_s=second,
                         paths_per_s=b / second, ok=int(out["ok"].sum()), newton_mean=float(np.mean(out["newton"])),
                         newton_max=int(np.max(out["newton"])), outer_max=int(np.max(out["outer"]))))
        print(rows[-1], flush=True)
    return rows, build


def ipm_scaling(grids, b, chunk):
    """Time per path of the IPM stage against N (kinematic v/a/j limits of the core issue, jerk 1000)."""
    limits = jtotp.Limits(velocity=2.0, acceleration=10.0, jerk=1000.0)
    wps = np.random.default_rng(0).uniform(-2, 2, (b, 5, 7))
    rows = []
    backend = ipm.IpmBackend(chunk=chunk)
    for n in grids:
        arrays = ipm.pack(problems(wps, limits, None, n)).arrays
        run = lambda: backend.solve_packed(arrays)
        _, first = timed(run)
        out, second = timed(run)
        rows.append(dict(N=n, B=b, ms_per_path=1e3 * second / b, compile_s=first - second,
                         ok=int(np.sum(out["ok"])), newton_mean=float(np.mean(out["newton"]))))
        print(rows[-1], flush=True)
    ns, ms = np.array([r["N"] for r in rows]), np.array([r["ms_per_path"] for r in rows])
    return rows, float(np.polyfit(np.log(ns), np.log(ms), 1)[0]) if len(rows) > 1 else None


def versus_highs(robot, jerk, b):
    lim = robot.limits.replace(torque_rate=None, jerk=jerk)
    paths = candidate_paths(b, seed=1)
    out = {}
    for name in ("highs", "ipm"):
        jtotp.retime(paths[:32] if name == "highs" else paths, lim, robot=robot, backend=name)  # compile
        t0 = time.perf_counter()
        res = jtotp.retime(paths, lim, robot=robot, backend=name)
        out[name] = (res, time.perf_counter() - t0)
    (h, th), (p, tp) = out["highs"], out["ipm"]
    both = h.ok & p.ok
    row = dict(jerk=jerk, B=b, highs_ms_per_path=1e3 * th / b, ipm_ms_per_path=1e3 * tp / b, speedup=th / tp,
               highs_ok=int(h.ok.sum()), ipm_ok=int(p.ok.sum()),
               max_rel_diff_T=float(np.max(np.abs(p.duration[both] / h.duration[both] - 1))) if both.any() else None)
    print(row, flush=True)
    return row


def jax_stage_times(robot, paths):
    """(first, second) wall times of the sampling stage (the spline's samples, N = 100, as `retime` takes them:
    numpy on a CPU, the compiled program on an accelerator; and MJX's coefficients, JAX) on paths."""
    s = np.linspace(0.0, 1.0, 101)
    with jax.enable_x64(True):
        def run():
            p = samples.spline_batch(np.asarray(paths, np.float64), s, None, "not-a-knot")[2]
            return robot.coefficients(p.q, p.dq, p.ddq)
        _, first = timed(run)
        _, second = timed(run)
    return first, second


def jax_stage(robot, b):
    first, second = jax_stage_times(robot, candidate_paths(b))
    row = dict(B=b, N=100, states=b * 101, compile_s=first - second, run_s=second, states_per_s=b * 101 / second)
    print(row, flush=True)
    return row


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--highs", type=int, nargs="*", default=[])
    ap.add_argument("--ipm", type=int, nargs="*", default=[])
    ap.add_argument("--jax-stage", type=int, nargs="*", default=[])
    ap.add_argument("--jerks", type=float, nargs="*", default=[1000.0, 100.0])
    ap.add_argument("--grids", type=int, nargs="*", default=[], help="IPM scaling in N (B = --scaling-paths)")
    ap.add_argument("--scaling-paths", type=int, default=64)
    ap.add_argument("--distinct", type=int, default=10000)
    ap.add_argument("--chunk", type=int, default=None)
    ap.add_argument("--out", default=str(pathlib.Path(__file__).parent / "results"))
    args = ap.parse_args()
    robot = jtotp.Robot.default()
    device = jax.devices()[0].device_kind.replace(" ", "_")
    chunk = args.chunk or (1 if jax.default_backend() == "cpu" else ipm.GPU_CHUNK)
    result = dict(device=device, backend=jax.default_backend(), chunk=chunk, versus_highs=[], ipm=[], jax_stage=[])
    for jerk in args.jerks:
        for b in args.highs:
            result["versus_highs"].append(versus_highs(robot, jerk, b))
        if args.ipm:
            rows, build = ipm_stage(robot, jerk, args.ipm, args.distinct, chunk)
            result["ipm"] += rows
            result["row_build_s"] = build
    for b in args.jax_stage:
        result["jax_stage"].append(jax_stage(robot, b))
    if args.grids:
        result["scaling"], result["scaling_exponent"] = ipm_scaling(args.grids, args.scaling_paths, chunk)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"ipm_{device}.json").write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
