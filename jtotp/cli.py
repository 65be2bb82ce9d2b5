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
    runs = []
    for label, limits, dense in (("no jerk / torque-rate limit", full.replace(jerk=None, torque_rate=None), None),
                                 ("jerk + torque-rate limited", full, None),
                                 ("jerk + torque-rate + dense check", full, 1000.0)):
        if not runs:  # compile the JAX stage outside the timing
            jtotp.retime(paths, limits, n_grid=args.n_grid, robot=robot)
        t0 = time.perf_counter()
        res = jtotp.retime(paths, limits, n_grid=args.n_grid, robot=robot, dense_check=dense, progress=True)
        runs.append((label, res, time.perf_counter() - t0))
    free, jerk, dense = (r for _, r, _ in runs)
    before = [max(v["ratio"] for v in jerk[b].check(1000.0).values()) for b in range(len(paths))]
    print(f"{len(paths)} bundled paths on the bundled Franka Panda (7 joints), data-sheet limits, N = {args.n_grid}: "
          "T2 velocity/acceleration/torque; T3 also jerk and torque rate; T3d also the dense check "
          "(every limit within 0.1% at 1 kHz); dense = worst value/limit over 1 kHz samples")
    print(f"{'path':>4}  {'T2 [s]':>8}  {'T3 [s]':>8}  {'T3d [s]':>8}  {'T3/T2':>6}  {'T3d/T3':>6}  {'status':>8}  "
          f"{'LPs':>4}  {'dense T3':>8}  {'dense T3d':>9}")
    for b in range(len(paths)):
        print(f"{b:4d}  {free.duration[b]:8.4f}  {jerk.duration[b]:8.4f}  {dense.duration[b]:8.4f}  "
              f"{jerk.duration[b] / free.duration[b]:6.3f}  {dense.duration[b] / jerk.duration[b]:6.3f}  "
              f"{jtotp.Status(dense.status[b]).name:>8}  {jerk.iterations[b]:4d}  {before[b]:8.3f}  "
              f"{dense.dense_ratio[b]:9.4f}")
    for label, res, elapsed in runs:
        print(f"{label}: {len(paths) / elapsed:.1f} paths/s ({1e3 * elapsed / len(paths):.2f} ms per path), "
              f"{int(np.sum(res.ok))}/{len(paths)} OK")
    if args.out:
        out = pathlib.Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        _save_result(dense, out / "demo_result.npz", free)
        print(f"results: {out / 'demo_result.npz'} (plot one with: jtotp plot {out / 'demo_result.npz'} --index 0)")
    return 0 if all(np.all(r.ok) for _, r, _ in runs) else 1


def _save_result(res, path, free=None):
    """The grid-point profile, the limits (lower_/upper_KIND, (dof,)) and, for the plot, a jerk-free run's sdot."""
    from jtotp.limits import normalise

    fields = {k: getattr(res, k) for k in ("duration", "status", "s", "x", "sdot", "t", "q", "qd", "qdd", "jerk")}
    if res.tau is not None:
        fields["tau"] = res.tau
    if free is not None:
        fields["free_sdot"] = free.sdot
    bounds = normalise(res.limits, np.shape(res.q)[-1])
    for kind in bounds.lower:
        fields[f"lower_{kind}"], fields[f"upper_{kind}"] = bounds.lower[kind], bounds.upper[kind]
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
    dense = (args.rate or 1000.0) if args.dense_check else None
    res = jtotp.retime(wps, limits, n_grid=args.n_grid, robot=robot, dense_check=dense,
                       progress=np.ndim(wps) == 3 and len(wps) >= 32)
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
    if dense:
        ok = [r for r in items if r.ok]
        cost = [float(r.duration / r.grid_duration - 1) for r in ok if r.grid_duration > 0]
        print(f"dense check at {dense:g} Hz: worst value/limit {max((float(r.dense_ratio) for r in ok), default=0):.4f}; "
              f"motion time +{100 * max(cost, default=0):.2f}% at most (mean +{100 * np.mean(cost or [0]):.2f}%)")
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
    panels = [("qd", "velocity", "velocity [rad/s]"), ("qdd", "acceleration", "acceleration [rad/s^2]"),
              ("jerk", "jerk", "jerk [rad/s^3]")]
    if "tau" in data:
        panels.append(("tau", "torque", "torque [Nm]"))
    fig, ax = plt.subplots(1 + len(panels), 1, figsize=(8, 2.6 * (1 + len(panels))))
    if "free_sdot" in data:
        ax[0].plot(s, pick("free_sdot"), "--", color="gray", label="without jerk / torque-rate limits")
    ax[0].plot(s, sdot, color="C0", label="with them")
    ax[0].legend(fontsize=8)
    ax[0].set(xlabel="s", ylabel="sdot [1/s]", title=f"phase plane, path {args.index}, T = {t[-1]:.4f} s")
    for a, (key, kind, label) in zip(ax[1:], panels):
        values = pick(key)
        tt = t if len(values) == len(t) else t[1:len(values) + 1]
        for j in range(values.shape[1]):
            a.plot(tt, values[:, j], color=f"C{j}", lw=1.2)
            for side in ("lower", "upper"):  # each joint's limit in its colour
                lim = data.get(f"{side}_{kind}")
                if lim is not None and np.isfinite(lim[j]):
                    a.axhline(lim[j], color=f"C{j}", ls=":", lw=0.8)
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
    rt.add_argument("--dense-check", action=argparse.BooleanOptionalAction, default=True,
                    help="re-solve until samples at --rate (default 1000 Hz) are within 0.1%% of every limit "
                         "(default: on; --no-dense-check checks the limits at the grid points only)")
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
