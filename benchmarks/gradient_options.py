"""The gradient's program compiled with XLA's default LLVM optimisation and at level 0 (`jtotp._xla.GRADIENT`):
compile time (each form traced and compiled afresh, alternated) and run time for one bundled path (torque and
jerk limits, N = 100), the forms' calls alternated in one process, median and spread.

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
from jtotp import _cache, _xla, sensitivity  # noqa: E402
from jtotp.examples import example_paths  # noqa: E402

HERE = pathlib.Path(__file__).parent


def gradient_arguments(robot, limits, waypoints):
    """The arguments of the gradient's program in a `value_and_grad(motion_time)` step (captured from one)."""
    captured = {}
    program = sensitivity._gradients
    original = program._load_or_compile

    def grab(key, args, kwargs, static, tuned_process=False):
        captured.update(args=args, static=static)
        return original(key, args, kwargs, static, tuned_process)

    program._load_or_compile = grab
    try:
        program.clear_cache()
        jax.value_and_grad(lambda w: jtotp.motion_time(w, limits, robot=robot))(waypoints)
    finally:
        del program._load_or_compile
    return captured["args"], captured["static"]


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--calls", type=int, default=15)
    parser.add_argument("--out", default=str(HERE / "results"))
    args = parser.parse_args()
    robot = jtotp.Robot.default()
    limits = robot.limits.replace(jerk=np.full(7, 1000.0), torque_rate=None)
    inputs, static = gradient_arguments(robot, limits, jnp.asarray(example_paths()[0]))
    forms = {"default": dict(_xla.MJX or {}), "level 0": _xla.GRADIENT}
    compile_s, exes = {k: [] for k in forms}, {}
    for _ in range(args.rounds):
        for name, options in forms.items():
            jax.clear_caches()  # trace afresh, as a new process would
            t0 = time.perf_counter()
            lowered = jax.jit(sensitivity._lagrangian_gradients, static_argnames=("static",),
                              compiler_options=options).lower(*inputs, **static)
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
    summary = dict(forms=rows, max_abs_diff=float(jnp.max(jnp.abs(outs["default"] - outs["level 0"]))),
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
