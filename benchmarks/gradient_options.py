"""The gradient's reverse pass through MJX (`Robot.pull_back_program`, the part of a gradient step that
`jtotp._xla.GRADIENT` compiles at LLVM's optimisation level 0) compiled with XLA's default and at level 0: compile
time (each form traced and compiled afresh, alternated) and run time of one call on the states of one bundled path
(N = 100: 101 states in calls of `Robot.vjp_chunk`), the forms' calls alternated in one process, median and spread.

Run: python benchmarks/gradient_options.py [--rounds 2] [--calls 15]. Writes results/gradient_options.json.
"""

import argparse
import json
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import jtotp  # noqa: E402
from jtotp import _cache, _xla, samples  # noqa: E402
from jtotp.examples import example_paths  # noqa: E402

HERE = pathlib.Path(__file__).parent


def pull_back_arguments(robot, waypoints):
    """The pull-back's inputs for one path: its states (q, q', q'') on the default grid, in the chunk size of a
    gradient step, and cotangents of m, c, g (random: the run time does not depend on them)."""
    b, _ = samples.sample(waypoints, None, 100, None, "not-a-knot", None, merge=False)
    n = robot.vjp_chunk
    states = [np.asarray(a[0, :n]) for a in (b.q, b.dq, b.ddq)]
    states = [np.concatenate([a, np.repeat(a[:1], n - len(a), 0)]) for a in states]  # padded as in_chunks does
    cot = list(np.random.default_rng(0).normal(size=(3, n, robot.dof)))
    return states + cot, -(-len(b.s) // n)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--calls", type=int, default=15)
    parser.add_argument("--out", default=str(HERE / "results"))
    args = parser.parse_args()
    robot = jtotp.Robot.default()
    inputs, calls_per_path = pull_back_arguments(robot, example_paths()[0])
    fn = robot.pull_back_program().fn
    forms = {"default": dict(_xla.MJX or {}), "level 0": _xla.GRADIENT}
    compile_s, exes = {k: [] for k in forms}, {}
    for _ in range(args.rounds):
        for name, options in forms.items():
            jax.clear_caches()  # trace afresh, as a new process would
            t0 = time.perf_counter()
            lowered = jax.jit(fn, compiler_options=options).lower(*inputs)
            t1 = time.perf_counter()
            exes[name] = lowered.compile()
            compile_s[name].append((t1 - t0, time.perf_counter() - t1))
    run_s = {k: [] for k in forms}
    for _ in range(args.calls):
        for name, exe in exes.items():
            jax.block_until_ready(exe(*inputs))
            t0 = time.perf_counter()
            jax.block_until_ready(exe(*inputs))
            run_s[name].append(time.perf_counter() - t0)
    outs = {name: exe(*inputs)[0] for name, exe in exes.items()}
    rows = {name: dict(lower_s=[c[0] for c in compile_s[name]], compile_s=[c[1] for c in compile_s[name]],
                       run_ms_median=1e3 * float(np.median(run_s[name])),
                       run_ms_spread=[1e3 * min(run_s[name]), 1e3 * max(run_s[name])]) for name in forms}
    summary = dict(forms=rows, states_per_call=robot.vjp_chunk, calls_per_path=calls_per_path,
                   max_abs_diff=float(jnp.max(jnp.abs(outs["default"] - outs["level 0"]))),
                   run_ratio=rows["level 0"]["run_ms_median"] / rows["default"]["run_ms_median"],
                   compile_ratio=float(np.median(rows["level 0"]["compile_s"]) / np.median(rows["default"]["compile_s"])),
                   command="python benchmarks/gradient_options.py", jax=jax.__version__,
                   programs_compiled=list(_cache.COMPILED))
    print(json.dumps(summary, indent=1))
    out = pathlib.Path(args.out) / "gradient_options.json"
    out.write_text(json.dumps(summary, indent=1))
    print(f"written to {out}")


if __name__ == "__main__":
    main()
