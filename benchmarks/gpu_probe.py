"""Latency of the IPM's pieces on one device (issue #26): one vmapped Newton step, the banded factorisation alone,
a subproblem's opening and closing, for B paths (bundled robot, data sheet, jerk 1000, N = 100), by variant.

  python benchmarks/gpu_probe.py --sizes 10000 100000 --unrolls 1 8 101 --out $OUT
Each piece is jitted alone, run once (compilation), then timed over --reps calls (block_until_ready at the end).
Writes <out>/probe_<device>.json.
"""

import argparse
import json
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import jtotp
from jtotp import ipm

sys.path.insert(0, str(pathlib.Path(__file__).parent))
import bench_gpu  # noqa: E402


def clock(f, reps):
    out = jax.block_until_ready(f())
    t0 = time.perf_counter()
    for _ in range(reps):
        out = f()
    jax.block_until_ready(out)
    return (time.perf_counter() - t0) / reps


def probe(robot, b, unrolls, solvers, reps):
    lim = bench_gpu.limits_of(robot, 1000.0)
    arrays_np = ipm.pack(bench_gpu.problems(bench_gpu.random_paths(b, 7), lim, robot)).arrays
    rows = []
    with jax.enable_x64(True):
        arrays = jax.device_put({k: jnp.asarray(v) for k, v in arrays_np.items()})
        plan = ipm._Plan.of(arrays_np, ipm.ROWS_PER_NODE)
        st = jax.jit(jax.vmap(lambda a: ipm._initial(a, plan)))(arrays)
        open_ = jax.jit(jax.vmap(lambda a, st: ipm._open(a, st, plan, 0, plan.first)))
        t_open = clock(lambda: open_(arrays, st), reps)
        sub, c, found = open_(arrays, st)
        close = jax.jit(jax.vmap(lambda a, st, sub, c, f: ipm._close(a, st, sub, c, f, plan, 0, 30, 1e-9)))
        t_close = clock(lambda: close(arrays, st, sub, c, found), reps)
        rows.append(dict(B=b, piece="open stage 0", s=t_open))
        rows.append(dict(B=b, piece="close stage 0", s=t_close))
        print(rows[-2], rows[-1], flush=True)
        n1 = arrays_np["cap"].shape[-1]
        rng = np.random.default_rng(0)
        diag = jnp.asarray(4.0 + rng.uniform(size=(b, n1)))
        o1, o2 = jnp.asarray(rng.uniform(-1, 1, (b, n1 - 1))), jnp.asarray(rng.uniform(-1, 1, (b, n1 - 2)))
        rhs = jnp.asarray(rng.normal(size=(b, n1)))
        for u in unrolls:
            step = jax.jit(jax.vmap(lambda sub, c, d: ipm._centre_step(sub, c, d, 1e-9, u)))
            t = clock(lambda: step(sub, c, arrays["delta"]), reps)
            rows.append(dict(B=b, piece="newton step", unroll=u, s=t))
            print(rows[-1], flush=True)
            fac = jax.jit(jax.vmap(lambda d, a1, a2, r: ipm._band_apply(ipm._band_factor(d, a1, a2, r, u)[0], r, u)))
            t = clock(lambda: fac(diag, o1, o2, rhs), reps)
            rows.append(dict(B=b, piece="band factor + solve", unroll=u, s=t))
            print(rows[-1], flush=True)
        step = jax.jit(jax.vmap(lambda sub, c, d: ipm._centre_step(sub, c, d, 1e-9, 1, "cr")))
        t = clock(lambda: step(sub, c, arrays["delta"]), reps)
        rows.append(dict(B=b, piece="newton step cr", s=t))
        print(rows[-1], flush=True)
        for name in solvers:
            f = getattr(ipm, name)
            sol = jax.jit(jax.vmap(lambda d, a1, a2, r: f(d, a1, a2, r)))
            t = clock(lambda: sol(diag, o1, o2, rhs), reps)
            ref = jax.vmap(lambda d, a1, a2, r: ipm._band_apply(ipm._band_factor(d, a1, a2, r)[0], r))(diag, o1, o2, rhs)
            err = float(jnp.max(jnp.abs(sol(diag, o1, o2, rhs) - ref)) / jnp.max(jnp.abs(ref)))
            rows.append(dict(B=b, piece=name, s=t, rel_err=err))
            print(rows[-1], flush=True)
    return rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="*", default=[10000])
    ap.add_argument("--unrolls", type=int, nargs="*", default=[1, 8, 101])
    ap.add_argument("--solvers", nargs="*", default=[], help="other banded solvers in jtotp.ipm to time")
    ap.add_argument("--reps", type=int, default=10)
    ap.add_argument("--commit", default="unknown")
    ap.add_argument("--out", default=".")
    args = ap.parse_args()
    robot = jtotp.Robot.default()
    dev = jax.devices()[0]
    result = dict(device=dev.device_kind, jax_version=jax.__version__, commit=args.commit,
                  command="python " + " ".join(sys.argv), rows=[])
    for b in args.sizes:
        result["rows"] += probe(robot, b, args.unrolls, args.solvers, args.reps)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"probe_{dev.device_kind.replace(' ', '_')}.json").write_text(json.dumps(result, indent=1))
    for r in result["rows"]:
        print("%7d %-22s %6s %10.3f ms" % (r["B"], r["piece"], r.get("unroll", ""), 1e3 * r["s"]))


if __name__ == "__main__":
    main()
