"""The benchmark cases that `run.py` runs, each in a fresh process: `python benchmarks/suite.py CASE --out FILE
[--cores 0] [--quick]`. `--cores` pins the process (and so every thread of it) to those cores before JAX starts:
the per-core view. Without it a solver uses the whole machine: jtotp its threads in one call and, beside that, a
process pool of one pinned worker per core (`JtotpPool`), and toppra a process pool of one worker per core. Every solver is warmed on the exact batch shape it is timed on; each peer's timed work is its
own (its spline knots are computed before its clock starts); repeats alternate between jtotp and the peer, and
the median and the spread (min, max) are kept. The IPM runs its tuned program (`jtotp.wait_compiled` after the
warm-up; see the README's "Compiled once per machine"), and the process sets no XLA flag.

Cases:
- throughput: retime of B candidate paths (bundled Panda, N = 100) against toppra's second-order TOPP-RA of the
  same spline on the same grid; `--limits torque` (data-sheet v/a/torque, jerk 1000) or `kinematic` (v/a, jerk
  1000); jtotp's IPM and HiGHS backends.
- latency: one path per call, warm, 20 paths, N = 100 and 30, jtotp's default backend (the IPM once its tuned
  program is on disk) and HiGHS against toppra.
- scaling: time per path against N (16 paths, kinematic v/a/j, HiGHS, and the IPM up to N = 400), the fitted
  exponents.
- gradient: `jax.vjp(motion_time)` (HiGHS forward): the forward pass and the backward pass alone (the returned
  function).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import sys
import time

import numpy as np

REPEATS = {"quick": 3, "full": 5}


def spread(values) -> dict:
    return dict(median=statistics.median(values), min=min(values), max=max(values), n=len(values))


def candidate_paths(b, seed=0):
    from jtotp.examples import example_paths

    rng = np.random.default_rng(seed)
    base = example_paths()
    return base[rng.integers(0, len(base), b)] + rng.normal(0.0, 0.05, (b,) + base.shape[1:])


def chord_knots(wps):
    """numpy's chord-length knots, as `jtotp.chord_knots` computes them, for the peers (outside their clocks)."""
    d = np.linalg.norm(np.diff(wps, axis=-2), axis=-1)
    s = np.concatenate([np.zeros(d.shape[:-1] + (1,)), np.cumsum(d, axis=-1)], axis=-1)
    return s / s[..., -1:]


class Toppra:
    """toppra's TOPP-RA (second order: velocity, acceleration and, with a robot, torque through MuJoCo C's
    mj_rne), on toppra's cubic spline of the same waypoints and knots (not-a-knot, as jtotp's) and the same grid.
    `torque`: with the bundled robot's torque limits. `pool`: worker processes, each solving a share of the paths
    (the whole-machine view)."""

    def __init__(self, limits, torque, n_grid, pool=0):
        self.args = (limits, torque, n_grid)
        self.pool = None
        if pool:
            import concurrent.futures
            import multiprocessing

            self.pool = concurrent.futures.ProcessPoolExecutor(pool, mp_context=multiprocessing.get_context("spawn"),
                                                               initializer=_toppra_init, initargs=self.args)
            list(self.pool.map(_toppra_warm, range(pool)))  # workers started, toppra imported, a path solved
            self.workers = pool
        else:
            _toppra_init(*self.args)
            _toppra_warm(0)

    def __call__(self, paths, knots):
        """(seconds, durations (B,)) of solving every path; the clock covers the solves only."""
        if self.pool is None:
            t0 = time.perf_counter()
            out = _toppra_solve(paths, knots)
            return time.perf_counter() - t0, out
        parts = np.array_split(np.arange(len(paths)), self.workers)
        t0 = time.perf_counter()
        outs = list(self.pool.map(_toppra_solve, [paths[p] for p in parts], [knots[p] for p in parts]))
        return time.perf_counter() - t0, np.concatenate(outs)


_TOPPRA = {}


def _toppra_init(limits, torque, n_grid):
    import mujoco
    import toppra
    import toppra.algorithm as ta
    import toppra.constraint as tc

    toppra.setup_logging("WARNING")
    cons = [tc.JointVelocityConstraint(np.stack([-limits["velocity"], limits["velocity"]], axis=1)),
            tc.JointAccelerationConstraint(np.stack([-limits["acceleration"], limits["acceleration"]], axis=1),
                                           discretization_scheme=tc.DiscretizationType.Interpolation)]
    if torque:
        import jtotp

        robot = jtotp.Robot.default()  # its dynamics-only MuJoCo model, the one jtotp's rows use
        model, data = robot.mj_model, mujoco.MjData(robot.mj_model)
        qi, vi = robot.qpos_index, robot.dof_index
        out = np.zeros(model.nv)

        def inverse(q, qd, qdd):
            data.qpos[qi], data.qvel[vi], data.qacc[vi] = q, qd, qdd
            mujoco.mj_fwdPosition(model, data)
            mujoco.mj_fwdVelocity(model, data)
            mujoco.mj_rne(model, data, 1, out)
            return out[vi].copy()

        t = limits["torque"]
        cons.append(tc.JointTorqueConstraint(inverse, np.stack([-t, t], axis=1), np.zeros(len(t)),
                                             discretization_scheme=tc.DiscretizationType.Interpolation))
    _TOPPRA.update(cons=cons, grid=np.linspace(0.0, 1.0, n_grid + 1), toppra=toppra, ta=ta)


def _toppra_warm(_):
    wps = candidate_paths(1, seed=99)
    return _toppra_solve(wps, chord_knots(wps))


def _toppra_solve(paths, knots):
    toppra, ta = _TOPPRA["toppra"], _TOPPRA["ta"]
    out = []
    for wp, kn in zip(paths, knots):
        algo = ta.TOPPRA(_TOPPRA["cons"], toppra.SplineInterpolator(kn, wp), gridpoints=_TOPPRA["grid"],
                         solver_wrapper="seidel")
        traj = algo.compute_trajectory(0, 0)
        out.append(traj.duration if traj is not None else np.nan)
    return np.array(out)


class JtotpPool:
    """jtotp in worker processes, one per core this process may use (logical CPUs), each pinned to its own core and
    solving its own share of the paths (`np.array_split`; share i always goes to worker i, so that each is warmed
    on the exact shape it is timed on) with the IPM and workers=1: the whole-machine view that toppra's pool has.
    Each worker returns its whole `RetimeResult` (profiles and all), concatenated in this process: the clock covers
    the transfers too. The workers run in the default configuration (no XLA flags) and load the tuned program that
    `_ipm_warm` left on disk."""

    def __init__(self, limits_kind, cores):
        import concurrent.futures
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")
        self.pools = [concurrent.futures.ProcessPoolExecutor(1, mp_context=ctx, initializer=_jtotp_init,
                                                             initargs=(core, limits_kind)) for core in cores]

    @property
    def workers(self) -> int:
        return len(self.pools)

    def __call__(self, paths):
        """(seconds, RetimeResult of every path); fewer paths than workers leave the last workers idle."""
        from jtotp import result

        t0 = time.perf_counter()
        shares = np.array_split(paths, min(self.workers, len(paths)))
        futures = [pool.submit(_jtotp_solve, share) for pool, share in zip(self.pools, shares)]
        res = result.concatenate([f.result() for f in futures])
        return time.perf_counter() - t0, res


_JTOTP = {}


def _jtotp_init(core, limits_kind):
    os.sched_setaffinity(0, {core})  # before JAX starts its threads
    import jax

    jax.config.update("jax_enable_x64", True)
    import jtotp

    robot = jtotp.Robot.default()
    limits, _ = _limits(robot, limits_kind)
    _JTOTP.update(jtotp=jtotp, limits=limits, robot=robot if limits_kind == "torque" else None)


def _jtotp_solve(paths):
    return _JTOTP["jtotp"].retime(paths, _JTOTP["limits"], robot=_JTOTP["robot"], backend="ipm", workers=1)


def _limits(robot, kind):
    lim = robot.limits.replace(jerk=1000.0, torque_rate=None)
    if kind == "kinematic":
        lim = lim.replace(torque=None)
    sheet = {k: np.asarray(getattr(lim, k), float) for k in ("velocity", "acceleration", "torque")
             if getattr(lim, k) is not None}
    return lim, sheet


def _ipm_warm(jtotp, paths, limits, robot, workers):
    """Compiles (or loads) the IPM for this exact shape, waits for its tuned program, and loads it."""
    t0 = time.perf_counter()
    jtotp.retime(paths, limits, robot=robot, backend="ipm", workers=workers)
    first = time.perf_counter() - t0
    tuned = jtotp.wait_compiled(900)
    jtotp.retime(paths, limits, robot=robot, backend="ipm", workers=workers)
    return first, tuned


def throughput(args):
    import jtotp

    robot = jtotp.Robot.default()
    limits, sheet = _limits(robot, args.limits)
    robot = robot if args.limits == "torque" else None  # with a robot, retime takes its torque limits
    workers = 1 if args.cores else None
    cores = sorted(os.sched_getaffinity(0))  # the whole machine: every core this process may use
    peer = Toppra(sheet, args.limits == "torque", 100, pool=0 if args.cores else len(cores))
    pool = None if args.cores else JtotpPool(args.limits, cores)
    rows = []
    for b in args.sizes:
        paths = candidate_paths(b)
        knots = chord_knots(paths)
        first, tuned = _ipm_warm(jtotp, paths, limits, robot, workers)
        highs = b <= args.highs_max
        if highs:
            jtotp.retime(paths, limits, robot=robot, backend="highs", workers=workers)
        peer(paths, knots)
        if pool:  # each worker warmed on its exact share, twice (the first loads its programs)
            pool(paths)
            pool(paths)
        t = {"ipm": [], "ipm_processes": [], "highs": [], "toppra": []}
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            res = jtotp.retime(paths, limits, robot=robot, backend="ipm", workers=workers)
            t["ipm"].append(time.perf_counter() - t0)
            if pool:
                seconds, res_p = pool(paths)
                t["ipm_processes"].append(seconds)
            if highs:
                t0 = time.perf_counter()
                res_h = jtotp.retime(paths, limits, robot=robot, backend="highs", workers=workers)
                t["highs"].append(time.perf_counter() - t0)
            seconds, d_peer = peer(paths, knots)
            t["toppra"].append(seconds)
        row = dict(B=b, first_call_s=first, tuned=tuned, ok=int(res.ok.sum()),
                   T_over_toppra=spread(list(res.duration / d_peer)),
                   **{k: {q: 1e3 * v / b for q, v in spread(s).items() if q != "n"} | {"n": len(s)}
                      for k, s in t.items() if s})
        if pool:
            row["ipm_processes_workers"] = min(pool.workers, b)
            # the last repeat's: the same paths in one process and in shares of the pool (NaN for failed paths)
            row["T_processes_vs_threads_max_abs"] = float(np.max(np.abs(res_p.duration - res.duration)))
        if highs:
            row["highs_ok"] = int(res_h.ok.sum())
            row["T_ipm_vs_highs_max_rel"] = float(np.max(np.abs(res.duration / res_h.duration - 1)))
        rows.append(row)
        print(json.dumps(row), flush=True)
    return dict(case="throughput", limits=args.limits, n_grid=100, rows=rows)


def latency(args):
    """One path per call, warm: jtotp's default backend, jtotp with HiGHS and toppra, each timed over the 20 paths
    in a block of its own, the three blocks alternated `args.repeats` times (calls interleaved one by one would
    time each solver with the caches and threads that the other left behind)."""
    import jtotp

    limits, sheet = _limits(jtotp.Robot.default(), "kinematic")
    robot = None  # kinematic limits only (with a robot, retime would take its torque limits too)
    paths = candidate_paths(20, seed=5)
    knots = chord_knots(paths)
    rows = []
    for n in (100, 30):
        peer = Toppra(sheet, False, n)
        warm = candidate_paths(1, seed=6)[0]  # one path of this shape: the default backend's first call starts
        jtotp.retime(warm, limits, robot=robot, n_grid=n)  # the IPM's compilation in the background
        jtotp.wait_compiled(900)
        jtotp.retime(warm, limits, robot=robot, n_grid=n)
        jtotp.retime(warm, limits, robot=robot, n_grid=n, backend="highs")
        ours, highs, theirs, T = [], [], [], []

        def clock(call):
            t0 = time.perf_counter()
            out = call()
            return time.perf_counter() - t0, out

        for rep in range(args.repeats):
            for wp in paths:
                seconds, res = clock(lambda: jtotp.retime(wp, limits, robot=robot, n_grid=n))
                ours.append(seconds)
                if rep == 0:
                    T.append(float(res.duration))
            for wp in paths:
                highs.append(clock(lambda: jtotp.retime(wp, limits, robot=robot, n_grid=n, backend="highs"))[0])
            for k, (wp, kn) in enumerate(zip(paths, knots)):
                seconds, d = peer(wp[None], kn[None])
                theirs.append(seconds)
                if rep == 0:
                    T[k] /= d[0]
        ms = lambda t: {k: 1e3 * v for k, v in spread(t).items() if k != "n"}
        rows.append(dict(N=n, jtotp_ms=ms(ours), highs_ms=ms(highs), toppra_ms=ms(theirs), T_over_toppra=spread(T),
                         paths=len(paths), repeats=args.repeats,
                         solver="ipm" if "Newton" in res.message else "highs"))
        print(json.dumps(rows[-1]), flush=True)
    return dict(case="latency", limits="bundled Panda v/a, jerk 1000 (kinematic)", rows=rows,
                protocol="blocks of 20 paths per solver, alternated; median over every call")


def scaling(args):
    import jtotp

    limits = jtotp.Limits(velocity=2.0, acceleration=10.0, jerk=1000.0)
    wps = np.random.default_rng(0).uniform(-2, 2, (16, 5, 7))
    rows = []
    for n in args.grids:
        row = dict(N=n)
        for backend in ("highs", "ipm") if n <= args.ipm_max_n else ("highs",):
            jtotp.retime(wps, limits, n_grid=n, backend=backend, workers=1)
            if backend == "ipm":
                jtotp.wait_compiled(900)
                jtotp.retime(wps, limits, n_grid=n, backend=backend, workers=1)
            times = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                res = jtotp.retime(wps, limits, n_grid=n, backend=backend, workers=1)
                times.append(time.perf_counter() - t0)
            row[f"{backend}_ms"] = 1e3 * statistics.median(times) / len(wps)
            row[f"{backend}_ok"] = int(res.ok.sum())
        rows.append(row)
        print(json.dumps(row), flush=True)
    fit = {}
    for b in ("highs", "ipm"):
        have = [r for r in rows if f"{b}_ms" in r]
        fit[b] = float(np.polyfit(np.log([r["N"] for r in have]), np.log([r[f"{b}_ms"] for r in have]), 1)[0])
    return dict(case="scaling", limits="v 2, a 10, j 1000, 16 random paths, 7 joints, one thread", rows=rows,
                exponent=fit)


def gradient(args):
    import jax
    import jax.numpy as jnp

    import jtotp

    robot = jtotp.Robot.default()
    limits = robot.limits.replace(jerk=500.0)
    rows = []
    for b in args.sizes:
        wps = jnp.asarray(candidate_paths(b, seed=7))
        f = lambda w: jtotp.motion_time(w, limits, robot=robot, backend="highs")  # one solver throughout
        with jax.enable_x64(True):
            t0 = time.perf_counter()
            T, vjp = jax.vjp(f, wps)
            jax.block_until_ready(vjp(jnp.ones_like(T)))
            first = time.perf_counter() - t0
            fwd, bwd = [], []
            for _ in range(max(args.repeats, 5)):
                t0 = time.perf_counter()
                T, vjp = jax.vjp(f, wps)
                jax.block_until_ready(T)
                fwd.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                jax.block_until_ready(vjp(jnp.ones_like(T)))
                bwd.append(time.perf_counter() - t0)
        rows.append(dict(B=b, first_s=first, forward_ms={k: 1e3 * v for k, v in spread(fwd).items() if k != "n"},
                         backward_ms={k: 1e3 * v for k, v in spread(bwd).items() if k != "n"}, n=len(fwd)))
        print(json.dumps(rows[-1]), flush=True)
    return dict(case="gradient", limits="bundled Panda data sheet (torque, torque rate), jerk 500, N = 100",
                rows=rows)


CASES = dict(throughput=throughput, latency=latency, scaling=scaling, gradient=gradient)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("case", choices=sorted(CASES))
    ap.add_argument("--out", required=True)
    ap.add_argument("--cores", type=int, nargs="*", default=None, help="pin to these cores (the per-core view)")
    ap.add_argument("--limits", choices=("torque", "kinematic"), default="torque")
    ap.add_argument("--sizes", type=int, nargs="*", default=[256])
    ap.add_argument("--grids", type=int, nargs="*", default=[50, 100, 200, 400])
    ap.add_argument("--highs-max", type=int, default=256, help="HiGHS is timed up to this B")
    ap.add_argument("--ipm-max-n", type=int, default=400, help="scaling: the IPM is timed up to this N (each N "
                                                                 "compiles its programs)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    if args.cores:
        os.sched_setaffinity(0, set(args.cores))  # before JAX starts its threads
    import jax

    jax.config.update("jax_enable_x64", True)  # this benchmark process's own setting, as a user would
    out = CASES[args.case](args)
    out.update(cores=sorted(os.sched_getaffinity(0)), pinned=bool(args.cores), argv=sys.argv[1:],
               device=str(jax.devices()[0].device_kind))
    pathlib.Path(args.out).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
