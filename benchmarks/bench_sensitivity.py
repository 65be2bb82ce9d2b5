"""Cost of the gradient: backward pass (JAX Lagrangian VJP) against the forward pass (retime + dual LP).

B = 64 paths, N = 100, 7 DOF; kinematic limits (v, a, j) and the bundled robot (data sheet, jerk 500).
The backward time is grad(motion_time) minus motion_time, both after a warm-up call (compile time apart).
Run: python benchmarks/bench_sensitivity.py
"""

import json
import pathlib
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jtotp  # noqa: E402
import jtotp.examples  # noqa: E402


def timed(fn, repeat=3):
    fn()  # warm-up: compile
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t0)
    return best


def main():
    rng = np.random.default_rng(0)
    robot = jtotp.Robot.default()
    base = jnp.asarray(jtotp.examples.example_paths())
    wps_robot = jnp.concatenate([base + rng.normal(scale=0.05, size=base.shape) for _ in range(4)])  # 64 paths
    cases = [("kinematic v/a/j", jnp.asarray(rng.uniform(-1, 1, (64, 5, 7))),
              jtotp.Limits(velocity=2.0, acceleration=10.0, jerk=1000.0), None),
             ("bundled robot, torque + jerk 500", wps_robot, robot.limits.replace(jerk=500.0), robot)]
    rows = []
    for label, wps, lim, rob in cases:
        fwd = timed(lambda: jtotp.motion_time(wps, lim, robot=rob))
        full = timed(lambda: jax.grad(lambda w: jtotp.motion_time(w, lim, robot=rob).sum())(wps))
        back = full - fwd
        rows.append(dict(case=label, B=64, N=100, forward_s=fwd, grad_s=full, backward_s=back, ratio=back / fwd))
        print(f"{label}: forward {1e3 * fwd:.1f} ms, forward+backward {1e3 * full:.1f} ms, "
              f"backward {1e3 * back:.1f} ms = {100 * back / fwd:.1f}% of forward")
    out = pathlib.Path(__file__).parent / "results"
    out.mkdir(exist_ok=True)
    (out / "sensitivity.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
