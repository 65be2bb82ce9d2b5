"""Command line: `jtotp demo`, `jtotp retime`, `jtotp plot` (also `python -m jtotp ...`).

Exit status: 0 when every path is OK, 1 when some failed (they are listed), 2 for bad input (one line, no
traceback).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np

EPILOG_RETIME = """example:
  jtotp retime paths.npz --robot default --jerk 500 --rate 1000 --out result.json --format json
  (paths.npz holds `waypoints` (B, W, dof) or (W, dof); a JSON input holds {"waypoints": [...]}.
   Limits not given are the robot's data sheet for --robot default; --torque defaults to the model's.)"""


class InputError(Exception):
    """Bad command-line input: reported in one line, exit status 2."""


def _vector(text):
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise InputError(f"expected a number or comma-separated numbers, got {text!r}") from None
    return values[0] if len(values) == 1 else np.array(values)


def _load_waypoints(path: str) -> np.ndarray:
    p = pathlib.Path(path)
    if not p.is_file():
        raise InputError(f"input file not found: {path}")
    try:
        if p.suffix == ".json":
            data = json.loads(p.read_text())["waypoints"]
        else:
            with np.load(p) as f:
                data = f["waypoints"]
    except (KeyError, TypeError):
        raise InputError(f"{path}: expected a 'waypoints' array (B, W, dof) or (W, dof)") from None
    except Exception as e:
        raise InputError(f"{path}: cannot read ({type(e).__name__}: {e})") from None
    return np.asarray(data, dtype=np.float64)


def _demo(args) -> int:
    import jtotp
    from jtotp.examples import example_paths

    robot = jtotp.Robot.default()
    paths = example_paths()
    full = robot.limits  # data sheet: velocity, acceleration, jerk, torque, torque rate
    rows = []
    for label, limits in (("no jerk / torque-rate limit", full.replace(jerk=None, torque_rate=None)),
                          ("jerk + torque-rate limited", full)):
        jtotp.retime(paths, limits, n_grid=args.n_grid, robot=robot)  # compile the JAX stage outside the timing
        t0 = time.perf_counter()
        res = jtotp.retime(paths, limits, n_grid=args.n_grid, robot=robot)
        rows.append((label, res, time.perf_counter() - t0))
    print(f"{len(paths)} bundled paths on the bundled Franka Panda (7 joints), data-sheet limits "
          f"(velocity, acceleration, torque; then jerk and torque rate too), N = {args.n_grid}")
    print(f"{'path':>4}  {'T 2nd order [s]':>15}  {'T 3rd order [s]':>15}  {'+%':>6}  {'status':>6}  {'LPs':>4}  "
          f"{'max |tau|/limit':>15}")
    free, jerk = rows[0][1], rows[1][1]
    for b in range(len(paths)):
        rise = 100 * (jerk.duration[b] / free.duration[b] - 1)
        load = np.max(np.abs(jerk.tau[b]) / np.asarray(full.torque))
        print(f"{b:4d}  {free.duration[b]:15.4f}  {jerk.duration[b]:15.4f}  {rise:6.2f}  "
              f"{jtotp.Status(jerk.status[b]).name:>6}  {jerk.iterations[b]:4d}  {load:15.3f}")
    for label, res, elapsed in rows:
        print(f"{label}: {len(paths) / elapsed:.1f} paths/s ({1e3 * elapsed / len(paths):.2f} ms per path), "
              f"{int(np.sum(res.ok))}/{len(paths)} OK")
    if args.out:
        out = pathlib.Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        _save_result(jerk, out / "demo_result.npz")
        print(f"results: {out / 'demo_result.npz'} (plot one with: jtotp plot {out / 'demo_result.npz'} --index 0)")
    return 0 if all(np.all(r.ok) for _, r, _ in rows) else 1


def _save_result(res, path):
    fields = {k: getattr(res, k) for k in ("duration", "status", "s", "x", "sdot", "t", "q", "qd", "qdd", "jerk")}
    if res.tau is not None:
        fields["tau"] = res.tau
    np.savez(path, message=np.array(res.message), **fields)


def _retime(args) -> int:
    import jtotp
    from jtotp import trajectory

    wps = _load_waypoints(args.input)
    robot = None
    if args.robot:
        robot = jtotp.Robot.default() if args.robot == "default" else jtotp.Robot.from_file(args.robot)
    base = robot.limits if robot is not None else jtotp.Limits()
    given = {k: _vector(getattr(args, k)) for k in ("velocity", "acceleration", "jerk", "torque", "torque_rate")}
    limits = base.replace(**{k: v for k, v in given.items() if v is not None})
    res = jtotp.retime(wps, limits, n_grid=args.n_grid, robot=robot)
    single = not res.batched
    items = [res] if single else [res[i] for i in range(len(res))]
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if args.rate:
        trajs = [r.sample(args.rate) for r in items if r.ok]
    else:  # the grid points themselves
        trajs = [trajectory.Trajectory(t=r.t, s=r.s, sdot=r.sdot, sddot=None, q=r.q, qd=r.qd,
                                       qdd=r.qdd, jerk=None, tau=r.tau, torque_rate=None,
                                       joint_names=robot.joint_names if robot else tuple(f"q{j}" for j in range(r.q.shape[1])),
                                       position_ok=None) for r in items if r.ok]
    if trajs:
        trajectory.write(trajs, str(out), args.format)
    failed = [i for i, r in enumerate(items) if not r.ok]
    print(f"{len(items) - len(failed)}/{len(items)} paths OK; motion time "
          f"{' '.join(f'{float(r.duration):.4f}' for r in items)} s; written to {out} ({args.format})")
    for i in failed:
        print(f"path {i}: {jtotp.Status(int(items[i].status)).name}: {items[i].message}")
    return 1 if failed else 0


def _plot(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = pathlib.Path(args.result)
    if not p.is_file():
        raise InputError(f"result file not found: {args.result}")
    with np.load(p) as f:
        data = {k: f[k] for k in f.files}
    batched = data["x"].ndim == 2
    n = data["x"].shape[0] if batched else 1
    if not 0 <= args.index < n:
        raise InputError(f"--index {args.index} is out of range: the result holds {n} path(s)")
    pick = (lambda k: data[k][args.index]) if batched else (lambda k: data[k])
    t, s, sdot = pick("t"), data["s"] if data["s"].ndim == 1 else pick("s"), pick("sdot")
    panels = [("qd", "velocity [rad/s]"), ("qdd", "acceleration [rad/s^2]"), ("jerk", "jerk [rad/s^3]")]
    if "tau" in data:
        panels.append(("tau", "torque [Nm]"))
    fig, ax = plt.subplots(1 + len(panels), 1, figsize=(8, 2.6 * (1 + len(panels))))
    ax[0].plot(s, sdot)
    ax[0].set(xlabel="s", ylabel="sdot [1/s]", title=f"phase plane, path {args.index}, T = {t[-1]:.4f} s")
    for a, (key, label) in zip(ax[1:], panels):
        values = pick(key)
        tt = t if len(values) == len(t) else t[1:len(values) + 1]
        a.plot(tt, values)
        a.set(xlabel="t [s]", ylabel=label)
    fig.tight_layout()
    out = args.out or str(p.with_suffix("")) + f"_{args.index}.png"
    fig.savefig(out, dpi=110)
    print(f"plot: {out}")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="jtotp", description="Jerk-limited time-optimal retiming of robot paths.")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="retime the bundled example paths on the bundled robot",
                          description="Retime the bundled example paths on the bundled Panda, without and with "
                                      "jerk and torque-rate limits. Example: jtotp demo --out out")
    demo.add_argument("--n-grid", type=int, default=100, help="grid segments in s (default 100)")
    demo.add_argument("--out", help="folder for the results (npz), optional")
    demo.set_defaults(func=_demo)
    rt = sub.add_parser("retime", help="retime waypoints from a file", epilog=EPILOG_RETIME,
                        formatter_class=argparse.RawDescriptionHelpFormatter,
                        description="Retime the paths in INPUT and write the trajectories.")
    rt.add_argument("input", help="npz or json file with 'waypoints' (B, W, dof) or (W, dof)")
    rt.add_argument("--robot", help="MJCF/URDF file, or 'default' for the bundled Panda (enables torque limits)")
    for name in ("velocity", "acceleration", "jerk", "torque", "torque-rate"):
        rt.add_argument(f"--{name}", help=f"{name} limit: one number or one per joint, comma-separated")
    rt.add_argument("--n-grid", type=int, default=100, help="grid segments in s (default 100)")
    rt.add_argument("--rate", type=float, help="sample the trajectories at this rate [Hz]; default: the grid")
    rt.add_argument("--out", required=True, help="output file")
    rt.add_argument("--format", choices=("npz", "json", "csv"), default="npz")
    rt.set_defaults(func=_retime)
    pl = sub.add_parser("plot", help="plot one retimed path of a result file",
                        description="Phase plane and joint velocity, acceleration, jerk (and torque) against time. "
                                    "Example: jtotp plot out/demo_result.npz --index 3 --out path3.png")
    pl.add_argument("result", help="a result file written by `jtotp demo --out`")
    pl.add_argument("--index", type=int, default=0)
    pl.add_argument("--out", help="PNG file (default: next to the result)")
    pl.set_defaults(func=_plot)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (InputError, ValueError, FileNotFoundError) as e:
        print(f"jtotp {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
