"""GPU throughput of the batched IPM (issue #26): end to end, the IPM stage alone, the JAX stage, against B and N.

Paths: distinct random pick-and-place-like paths (as examples/make_example_paths.py makes the bundled ones: pick,
lift and place waypoints within the Panda's joint ranges, 6 waypoints), from one seed (SEED) for every measured
set, so that a set depends on its size only (not on what ran before it), no tiling.
Limits: the bundled robot's data sheet (`jtotp.Robot.default().limits`: velocity, acceleration, torque), no
torque-rate limit, jerk 1000 or 100 rad/s^3; N = 100 unless --grids.
Every measured shape is run once before it is timed (its compilation is reported apart: first minus second).
- `--e2e B...`: `jtotp.retime(paths, limits, robot=robot, backend=IpmBackend(...))` wall time, host work included,
  with the time of each stage inside it (timing wrappers around retime's and the IPM's functions), statuses, and
  T against HiGHS (`backend="highs"`) on the first `--highs` paths.
- `--sizes B...`: the IPM stage alone on prebuilt rows (`IpmBackend(...).solve_packed(pack(problems).arrays)`).
- `--host B...`: `retime(..., backend="ipm")` with the solver replaced by a stub (fixed outputs): the host stages
  alone (per-stage times), what bounds the end-to-end rate whatever the device does.
- `--jax-stage B...`: spline sampling and `robot.coefficients` (MJX) for B paths.
- `--grids N...`: the IPM stage against N at B = --grid-paths.
- `--variant NAME=JSON`: IpmBackend options to measure (e.g. 'u16={"unroll": 16}'); default: the defaults.
Run on the GPU machine (see benchmarks/README.md, GPU):
  python benchmarks/bench_gpu.py --commit <sha> --out $OUT --e2e 1000 10000 --sizes 1000 10000 100000 ...
Quick CPU smoke run: python benchmarks/bench_gpu.py --quick
Writes <out>/gpu_<device>_<tag>.json.
"""

import argparse
import contextlib
import importlib
import json
import pathlib
import sys
import time
import traceback

import jax
import numpy as np

import jtotp
from jtotp import ipm

from bench_ipm import jax_stage_times, problems, timed  # noqa: E402 (the same rows and timer as the CPU benchmark)
from jtotp import constraints, result, samples  # noqa: E402

SEED = 101  # the seed of every measured path set (`seed` in each row)

rt = importlib.import_module("jtotp.retime")

LO = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
HI = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
HOME = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
LIFT = np.array([0, -0.15, 0, 0.2, 0, -0.05, 0])


def random_paths(b, seed):
    """(b, 6, 7) distinct pick-and-place-like paths, vectorised from examples/make_example_paths.py."""
    rng = np.random.default_rng(seed)
    u = lambda lim, *shape: rng.uniform(-lim, lim, shape)
    pick = HOME + u(0.6, b, 7) * (HI - LO) / 4
    place = HOME + u(0.6, b, 7) * (HI - LO) / 4
    lift = 0.5 * (pick + place) + u(0.15, b, 7)
    wp = np.stack([pick, pick + LIFT, lift, place + LIFT, place, place + u(0.05, b, 7)], axis=1)
    return np.clip(wp, LO + 0.05, HI - 0.05)


def limits_of(robot, jerk):
    return robot.limits.replace(torque_rate=None, jerk=jerk)


def summary(out):
    ok = np.asarray(out["ok"])
    return dict(ok=int(ok.sum()), infeasible=int(np.sum(out["infeasible"])), newton_mean=float(np.mean(out["newton"])),
                newton_max=int(np.max(out["newton"])), outer_max=int(np.max(out["outer"])),
                chunk_steps_max=int(np.max(out["chunk_steps"])), chunk_rounds_max=int(np.max(out["chunk_rounds"])))


class Stages:
    """Wall time spent in named functions of retime/ipm during a block (wrappers installed for the block)."""

    NAMES = [(samples, "sample"), (constraints, "time_unit"), (rt, "_gravity_excess"), (constraints, "batch_problems"),
             (ipm, "pack"), (ipm.IpmBackend, "solve_packed"), (ipm, "unpack"), (result, "assemble"),
             (result, "spline_fields")]

    def __init__(self):
        self.times = {}

    @contextlib.contextmanager
    def record(self):
        saved = []
        for owner, name in self.NAMES:
            f = getattr(owner, name)
            saved.append((owner, name, f))
            setattr(owner, name, self._wrap(name, f))
        try:
            yield self
        finally:
            for owner, name, f in saved:
                setattr(owner, name, f)

    def _wrap(self, name, f):
        def run(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return f(*args, **kwargs)
            finally:
                self.times[name] = self.times.get(name, 0.0) + time.perf_counter() - t0
        return run


def e2e(robot, jerk, b, opts, n_highs, seed, host_pack=False):
    if host_pack:  # the rows packed in numpy, as before issue 26
        with patched(ipm, "pack", lambda p, device=None, f=ipm.pack: f(p, device=False)):
            return dict(e2e(robot, jerk, b, opts, n_highs, seed), host_pack=True)
    lim = limits_of(robot, jerk)
    paths = random_paths(b, seed)
    backend = ipm.IpmBackend(**opts) if opts else "ipm"  # the defaults: retime(..., backend="ipm") itself
    t0 = time.perf_counter()
    jtotp.retime(paths, lim, robot=robot, backend=backend)  # compiles every shape of this run
    first = time.perf_counter() - t0
    stages = Stages()
    with stages.record():
        t0 = time.perf_counter()
        res = jtotp.retime(paths, lim, robot=robot, backend=backend)
        wall = time.perf_counter() - t0
    row = dict(kind="e2e", jerk=jerk, B=b, N=100, opts=opts, wall_s=wall, paths_per_s=b / wall,
               compile_s=first - wall, ok=int(res.ok.sum()),
               statuses={jtotp.Status(int(s)).name: int(c) for s, c in zip(*np.unique(res.status, return_counts=True))},
               newton_mean=float(np.mean(res.iterations)), newton_max=int(np.max(res.iterations)),
               stages_s={k: round(v, 4) for k, v in stages.times.items()},
               other_s=wall - sum(stages.times.values()))  # the stages timed are not nested in one another
    if n_highs:
        k = min(n_highs, b)
        jtotp.retime(paths[:2], lim, robot=robot, backend="highs")
        t0 = time.perf_counter()
        h = jtotp.retime(paths[:k], lim, robot=robot, backend="highs")
        both = h.ok & res.ok[:k]
        row.update(highs_paths=k, highs_s=time.perf_counter() - t0, highs_ok=int(h.ok.sum()), both_ok=int(both.sum()),
                   max_rel_diff_T=float(np.max(np.abs(res.duration[:k][both] / h.duration[both] - 1)))
                   if both.any() else None)
    return row


@contextlib.contextmanager
def patched(owner, name, value):
    saved = getattr(owner, name)
    setattr(owner, name, value)
    try:
        yield
    finally:
        setattr(owner, name, saved)


def host_stages(robot, jerk, b, seed):
    """e2e with `IpmBackend.solve_packed` replaced by a stub returning fixed outputs of the right shapes."""
    def stub(self, arrays):
        n, n1 = arrays["cap"].shape
        s2, s3 = arrays["a2"].shape[-2], arrays["c3"].shape[-2]
        return dict(x=np.full((n, n1), 0.1), ok=np.ones(n, bool), infeasible=np.zeros(n, bool),
                    newton=np.full(n, 40), outer=np.full(n, 3), gap=np.full(n, 1e-9), mu2=np.zeros((n, 2, s2, n1)),
                    mu3=np.zeros((n, 2, s3, n1)), mu_cap=np.zeros((n, n1)))

    lim, paths = limits_of(robot, jerk), random_paths(b, seed)
    with patched(ipm.IpmBackend, "solve_packed", stub):
        jtotp.retime(paths, lim, robot=robot, backend="ipm")
        stages = Stages()
        with stages.record():
            t0 = time.perf_counter()
            jtotp.retime(paths, lim, robot=robot, backend="ipm")
            wall = time.perf_counter() - t0
    return dict(kind="host", jerk=jerk, B=b, N=100, wall_s=wall, paths_per_s=b / wall, compile_s=0.0,
                stages_s={k: round(v, 4) for k, v in stages.times.items()}, other_s=wall - sum(stages.times.values()))


def ipm_stage(robot, jerk, b, opts, seed, n_grid=100, host_pack=False):
    lim = limits_of(robot, jerk)
    t0 = time.perf_counter()
    rows = problems(random_paths(b, seed), lim, robot, n_grid)
    arrays = ipm.pack(rows, device=False if host_pack else None).arrays
    build = time.perf_counter() - t0
    backend = ipm.IpmBackend(**opts)
    run = lambda: backend.solve_packed(arrays)
    _, first = timed(run)
    out, second = timed(run)
    return dict(kind="ipm", jerk=jerk, B=b, N=n_grid, opts=opts, host_pack=host_pack, run_s=second, paths_per_s=b / second,
                compile_s=first - second, rows_build_s=build, **summary(out))


def jax_stage(robot, b, seed):
    first, second = jax_stage_times(robot, random_paths(b, seed))
    return dict(kind="jax", B=b, N=100, states=b * 101, compile_s=first - second, run_s=second,
                paths_per_s=b / second, states_per_s=b * 101 / second)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--e2e", type=int, nargs="*", default=[])
    ap.add_argument("--sizes", type=int, nargs="*", default=[])
    ap.add_argument("--jax-stage", type=int, nargs="*", default=[])
    ap.add_argument("--host", type=int, nargs="*", default=[])
    ap.add_argument("--grids", type=int, nargs="*", default=[])
    ap.add_argument("--grid-paths", type=int, default=1000)
    ap.add_argument("--grid-jerk", type=float, default=1000.0)
    ap.add_argument("--jerks", type=float, nargs="*", default=[1000.0, 100.0])
    ap.add_argument("--highs", type=int, default=256, help="paths of the e2e set also solved by HiGHS (0: none)")
    ap.add_argument("--variant", action="append", default=[], help='NAME=JSON IpmBackend options')
    ap.add_argument("--e2e-variant", default=None, help="the variant the e2e and grid runs use (default: first)")
    ap.add_argument("--host-pack", action="store_true", help="IPM stage: rows packed in numpy (as before 26)")
    ap.add_argument("--commit", default="unknown")
    ap.add_argument("--tag", default="run")
    ap.add_argument("--quick", action="store_true", help="one small CPU smoke run")
    ap.add_argument("--out", default=str(pathlib.Path(__file__).parent / "results"))
    args = ap.parse_args()
    if args.quick:
        args.e2e, args.sizes, args.jax_stage, args.grids, args.jerks = [8], [8], [8], [50], [1000.0]
        args.highs, args.grid_paths, args.tag = 8, 4, args.tag if args.tag != "run" else "quick"
    variants = dict(v.split("=", 1) for v in args.variant) or {"default": "{}"}
    variants = {k: json.loads(v) for k, v in variants.items()}
    e2e_opts = variants[args.e2e_variant or next(iter(variants))]
    robot = jtotp.Robot.default()
    dev = jax.devices()[0]
    result = dict(device=dev.device_kind, platform=dev.platform, jax_version=jax.__version__,
                  jtotp_file=jtotp.__file__, commit=args.commit, command="python " + " ".join(sys.argv),
                  defaults=dict(GPU_CHUNK=ipm.GPU_CHUNK, GPU_UNROLL=ipm.GPU_UNROLL, GPU_SHARE=ipm.GPU_SHARE,
                                GPU_SOLVER=ipm.GPU_SOLVER, BATCHED=ipm.BATCHED), variants=variants, rows=[])
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"gpu_{dev.device_kind.replace(' ', '_')}_{args.tag}.json"
    print({k: v for k, v in result.items() if k != "rows"}, flush=True)

    def measure(f, *a, **label):
        try:
            row = f(*a)
        except Exception as e:  # e.g. out of device memory at the largest B: recorded, the run goes on
            row = dict(error=f"{type(e).__name__}: {str(e)[:500]}", **label)
            traceback.print_exc()
        row.update(label, seed=SEED)
        result["rows"].append(row)
        print(json.dumps(row), flush=True)
        path.write_text(json.dumps(result, indent=1))

    # one path set per size, whatever ran before it in the process: before, every measured set drew the next
    # seed, so that B = 1000 after B = 10000 (or N = 1000 after N = 500) timed other, harder paths
    for b in args.jax_stage:
        measure(jax_stage, robot, b, SEED)
    for b in args.host:
        measure(host_stages, robot, 1000.0, b, SEED)
    for jerk in args.jerks:
        for name, opts in variants.items():
            for b in args.sizes:
                measure(ipm_stage, robot, jerk, b, opts, SEED, 100, args.host_pack, variant=name)
        for b in args.e2e:
            measure(e2e, robot, jerk, b, e2e_opts, args.highs, SEED, args.host_pack,
                    variant=args.e2e_variant or next(iter(variants)))
    for n in args.grids:
        measure(ipm_stage, robot, args.grid_jerk, args.grid_paths, e2e_opts, SEED, n,
                variant=args.e2e_variant or next(iter(variants)))
    print("\n%-5s %-8s %6s %7s %5s %10s %8s %6s %6s" % ("kind", "variant", "jerk", "B", "N", "paths/s", "comp s", "ok",
                                                       "newton"))
    for r in result["rows"]:
        if "error" in r:
            print(r.get("kind", "?"), r.get("variant", ""), "ERROR", r["error"][:100])
            continue
        print("%-5s %-8s %6s %7d %5d %10.0f %8.1f %6s %6s" % (
            r["kind"], r.get("variant", ""), r.get("jerk", ""), r["B"], r["N"], r["paths_per_s"], r["compile_s"],
            r.get("ok", ""), round(r.get("newton_mean", 0), 1)))
    print("wrote", path)


if __name__ == "__main__":
    main()
