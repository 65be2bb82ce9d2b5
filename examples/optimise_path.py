"""Gradient-based path optimisation: optax (adam) moves the interior waypoints of a path for the bundled robot
to minimise motion time + a penalty on deviation from the original waypoints (endpoints fixed).

The gradient of the motion time with respect to the waypoints comes from jtotp.motion_time (envelope theorem on
the converged SLP, with the robot's torque limits). Run: python examples/optimise_path.py [--steps 25] [--out DIR]
"""

import argparse
import pathlib
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402

import jtotp  # noqa: E402
from jtotp.examples import example_paths  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=25)
    ap.add_argument("--penalty", type=float, default=2.0, help="weight of the squared deviation [s / rad^2]")
    ap.add_argument("--out", default="out")
    args = ap.parse_args()

    robot = jtotp.Robot.default()
    limits = robot.limits.replace(jerk=500.0)  # data sheet, with a tighter jerk limit so that jerk matters
    w0 = jnp.asarray(example_paths()[0])
    interior0 = w0[1:-1]

    def loss(interior):
        w = jnp.concatenate([w0[:1], interior, w0[-1:]])
        T = jtotp.motion_time(w, limits, robot=robot)
        return T + args.penalty * jnp.sum((interior - interior0) ** 2), T

    opt = optax.adam(0.02)
    interior, state = interior0, opt.init(interior0)
    history = []
    t_start = time.perf_counter()
    for step in range(args.steps + 1):
        (value, T), grad = jax.value_and_grad(loss, has_aux=True)(interior)
        history.append(float(T))
        print(f"step {step:3d}  T = {float(T):.5f} s  loss = {float(value):.5f}")
        if step == args.steps:
            break
        updates, state = opt.update(grad, state)
        interior = optax.apply_updates(interior, updates)
    elapsed = time.perf_counter() - t_start

    final = np.asarray(jnp.concatenate([w0[:1], interior, w0[-1:]]))
    res = jtotp.retime(final, limits, robot=robot)
    inside = bool(np.all(res.q >= robot.position_lower) and np.all(res.q <= robot.position_upper))
    print(f"T: {history[0]:.5f} s -> {float(res.duration):.5f} s ({100 * (float(res.duration) / history[0] - 1):+.2f}%), "
          f"status {res.status.name}, path inside the joint range: {inside}, {elapsed:.1f} s")
    assert res.ok and inside and float(res.duration) < history[0]

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    start = jtotp.retime(np.asarray(w0), limits, robot=robot)
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    ax[0].plot(history, marker="o")
    ax[0].set(xlabel="adam step", ylabel="motion time T [s]", title="motion time during optimisation")
    for r, label in ((start, "original"), (res, "optimised")):
        ax[1].plot(r.s, r.sdot, label=f"{label}, T = {float(r.duration):.3f} s")
    ax[1].set(xlabel="s", ylabel="sdot [1/s]", title="phase plane")
    ax[1].legend()
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out / "optimise_path.png", dpi=120)
    print(f"plot: {out / 'optimise_path.png'}")


if __name__ == "__main__":
    main()
