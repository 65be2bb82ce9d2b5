"""Command line: `jtotp demo`, `jtotp retime`, `jtotp plot` (also `python -m jtotp ...`).

Exit status: 0 when every path is OK (and, with a robot, inside its joint ranges), 1 when some failed or leave
the joint ranges (they are listed), 2 for bad input (one line, no traceback).
"""

from __future__ import annotations

import argparse
import csv
import importlib.resources
import json
import pathlib
import sys
import time

import numpy as np

EPILOG_RETIME = """examples:
  jtotp retime paths.npz --robot default --jerk 500 --rate 1000 --out result.json
  jtotp retime 'paths/*.parquet' --robot default --ray --out results/      (on Ray, Parquet in and out)
  (the format comes from the suffix of --out, or --format; paths.npz holds `waypoints` (B, W, dof) or (W, dof);
   a JSON input holds {"waypoints": [...]}.
   Limits not given are the robot's data sheet for --robot default; --torque defaults to the model's.)"""


FORMATS = ("npz", "json", "csv")
PLOT_NEEDS = 'jtotp plot needs matplotlib: pip install "jtotp[plot]"'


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


def _describe_shape(shape) -> str:
    return "a number" if shape == () else f"a list of shape {shape}"


def _nested_shape(x, where: str, file: str) -> tuple:
    """The shape of nested JSON lists of numbers; InputError naming the file and the first entry that is ragged or
    not a number."""
    if isinstance(x, list):
        shapes = [_nested_shape(v, f"{where}[{i}]", file) for i, v in enumerate(x)]
        for i, sh in enumerate(shapes[1:], 1):
            if sh != shapes[0]:
                raise InputError(f"{file}: 'waypoints' is ragged: {where}[{i}] is {_describe_shape(sh)} but "
                                 f"{where}[0] is {_describe_shape(shapes[0])} (expected (B, W, dof) or (W, dof))")
        return (len(x),) + (shapes[0] if shapes else ())
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise InputError(f"{file}: {where} is {json.dumps(x)[:40]}, not a number")
    return ()


def _load_waypoints(path: str) -> np.ndarray:
    p = pathlib.Path(path)
    if not p.is_file():
        raise InputError(f"input file not found: {path}")
    if p.suffix.lower() == ".json":
        try:
            doc = json.loads(p.read_text())
        except (ValueError, UnicodeDecodeError) as e:
            raise InputError(f"{path}: not valid JSON ({e})") from None
        if not isinstance(doc, dict) or "waypoints" not in doc:
            raise InputError(f'{path}: expected an object {{"waypoints": [...]}} with (B, W, dof) or (W, dof) numbers')
        _nested_shape(doc["waypoints"], "waypoints", path)
        return np.asarray(doc["waypoints"], dtype=np.float64)
    try:
        with np.load(p) as f:
            if "waypoints" not in f.files:
                raise InputError(f"{path}: expected a 'waypoints' array (B, W, dof) or (W, dof); it holds {f.files}")
            data = f["waypoints"]
    except InputError:
        raise
    except ValueError as e:
        if "allow_pickle" in str(e):
            raise InputError(f"{path}: 'waypoints' is an object array (ragged or not numbers); save a numeric "
                             "(B, W, dof) or (W, dof) array") from None
        raise InputError(f"{path}: cannot read as npz ({e})") from None
    except Exception as e:
        raise InputError(f"{path}: cannot read as npz ({type(e).__name__}: {e})") from None
    if data.dtype.kind not in "biuf":
        raise InputError(f"{path}: 'waypoints' holds {data.dtype} values, expected numbers")
    return np.asarray(data, dtype=np.float64)


def _load_robot(arg: str, tool_site: str | None = None, friction: bool = True):
    import xml.etree.ElementTree as ET

    import jtotp

    if arg == "default":
        return jtotp.Robot.default() if tool_site is None else jtotp.Robot.from_file(
            str(importlib.resources.files("jtotp").joinpath("data/panda.xml")), tool_site=tool_site)
    if not pathlib.Path(arg).is_file():
        raise InputError(f"--robot: robot model file not found: {arg}")
    try:
        root = ET.parse(arg).getroot().tag
    except (ET.ParseError, UnicodeDecodeError) as e:
        raise InputError(f"--robot {arg}: not an MJCF or URDF model (not XML: {e})") from None
    if root not in ("mujoco", "robot"):
        raise InputError(f"--robot {arg}: not an MJCF or URDF model (its root element is <{root}>, expected "
                         "<mujoco> or <robot>)")
    return jtotp.Robot.from_file(arg, tool_site=tool_site, friction=friction)


def _output_format(out: str, fmt: str | None) -> str:
    """The format: --format, else the suffix of --out; refuses a suffix of another format, or no format at all."""
    suffix = pathlib.Path(out).suffix.lower().lstrip(".")
    if fmt is None:
        if suffix not in FORMATS:
            raise InputError(f"--out {out}: cannot tell the format from its suffix; name it .npz, .json or .csv, "
                             "or pass --format")
        return suffix
    if suffix in FORMATS and suffix != fmt:
        raise InputError(f"--out {out} ends in .{suffix} but --format is {fmt}; make them agree")
    return fmt


def _demo(args) -> int:
    import jtotp
    from jtotp import trajectory
    from jtotp.examples import example_paths

    out = pathlib.Path(args.out) if args.out else None
    if out is not None and out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: not a folder")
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
    outside = [b for b in range(len(paths)) if not dense.position_ok[b]]
    print(f"joint ranges: {len(paths) - len(outside)}/{len(paths)} paths inside"
          + "".join(f"\npath {b}: {trajectory.describe_position(dense.position_violation[b])}" for b in outside))
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        result = out / "demo_result.npz"
        trajectory.write_result(dense, str(result), "npz", rate_hz=1000.0,
                                extra={"free_s": free.s, "free_sdot": free.sdot})
        print(f"results: {result} (1 kHz samples of the dense-checked run; layout: README, Command line)")
        try:
            plt = _pyplot()
        except InputError as e:
            print(f"plots skipped: {e}")
        else:
            for b in range(len(paths)):
                _plot_path(plt, _read_path(str(result), b), b, str(out / f"demo_path{b}.png"))
            print(f"plots: {out / 'demo_path0.png'} ... {out / f'demo_path{len(paths) - 1}.png'}")
    return 0 if all(np.all(r.ok) for _, r, _ in runs) and not outside else 1


def _limits(args, robot):
    import jtotp

    base = robot.limits if robot is not None else jtotp.Limits()
    given = {k: _vector(getattr(args, k)) for k in ("velocity", "acceleration", "jerk", "torque", "torque_rate",
                                                    "torque_speed_slope")}
    for k in ("tool_speed", "tool_acceleration"):
        value = _vector(getattr(args, k))
        if np.ndim(value):
            raise InputError(f"--{k.replace('_', '-')}: expected one number, got {getattr(args, k)!r}")
        given[k] = value
    return base.replace(**{k: v for k, v in given.items() if v is not None})


def _distributed(address):
    """jtotp.distributed, connected to Ray at `address` ('' or None: RAY_ADDRESS or a new local Ray)."""
    try:
        from jtotp import distributed

        distributed.connect(address or None)
    except ImportError as e:
        raise InputError(str(e)) from None
    return distributed


def _retime_parquet(args) -> int:
    """Parquet files (a `waypoints` column, any others passed through) retimed on Ray into Parquet files in the
    folder --out (`jtotp.distributed.retime_dataset`): streamed, so the set may be larger than memory."""
    import glob

    if args.ray is None:
        raise InputError(f"{args.input}: Parquet inputs are retimed on Ray; add --ray [ADDRESS]")
    files = sorted(glob.glob(args.input)) if glob.has_magic(args.input) else [args.input]
    if not files or not all(pathlib.Path(f).exists() for f in files):
        raise InputError(f"input not found: {args.input}")
    out = pathlib.Path(args.out)
    if args.format or out.suffix.lower().lstrip(".") in FORMATS or (out.exists() and not out.is_dir()):
        raise InputError(f"--out {out}: Parquet inputs give Parquet files in a folder; name a folder (no --format)")
    if out.is_dir() and any(out.iterdir()):
        raise InputError(f"--out {out}: the folder is not empty; name a new or empty one")
    robot = _load_robot(args.robot, args.tool_site, args.friction) if args.robot else None
    limits = _limits(args, robot)
    ends = _ends(args)
    distributed = _distributed(args.ray)
    import pyarrow.parquet as pq
    import ray

    ds = ray.data.read_parquet(files)
    if "waypoints" not in ds.schema().names:
        raise InputError(f"{args.input}: expected a 'waypoints' column of (W, dof) arrays; it has {ds.schema().names}")
    dense = (args.rate or 1000.0) if args.dense_check else None
    distributed.retime_dataset(ds, limits, robot=robot, rate_hz=args.rate, n_grid=args.n_grid,
                               dense_check=dense, backend=args.backend, **ends).write_parquet(str(out))
    table = pq.read_table(out, columns=["status_name", "message"]).to_pydict()
    failed = [(st, msg) for st, msg in zip(table["status_name"], table["message"]) if st != "OK"]
    n = len(table["status_name"])
    print(f"{n - len(failed)}/{n} paths OK; written to {out}/ (parquet, one row per path, the input's other columns "
          "kept)")
    for st, msg in failed[:20]:
        print(f"{st}: {msg}")
    if len(failed) > 20:
        print(f"... and {len(failed) - 20} more")
    return 1 if failed else 0


def _ends(args) -> dict:
    """--start-speed / --end-speed as `retime`'s start_speed / end_speed (checked as there: `ends.check_state`),
    --start-acceleration / --end-acceleration as its start_acceleration / end_acceleration (dof,) (checked against
    each path by `retime`, before its solve)."""
    from jtotp import ends

    for flag in ("start_speed", "end_speed"):
        speed = getattr(args, flag)
        try:
            ends.check_state(speed, flag, (), False)
        except ValueError:
            raise InputError(f"--{flag.replace('_', '-')}: expected a speed >= 0 [rad/s], got {speed!r}") from None
    accelerations = {}
    for flag in ("start_acceleration", "end_acceleration"):
        text = getattr(args, flag)
        try:
            accelerations[flag] = None if text is None else np.atleast_1d(_vector(text))
        except InputError:
            raise InputError(f"--{flag.replace('_', '-')}: expected joint accelerations [rad/s^2], one per joint, "
                             f"comma-separated, got {text!r}") from None
    return dict(start_speed=args.start_speed, end_speed=args.end_speed, **accelerations)


def _retime(args) -> int:
    import jtotp
    from jtotp import trajectory

    if args.input.lower().endswith(".parquet") or pathlib.Path(args.input).is_dir():
        return _retime_parquet(args)
    fmt = _output_format(args.out, args.format)
    if pathlib.Path(args.out).resolve() == pathlib.Path(args.input).resolve():
        raise InputError(f"--out is the input file ({args.input}); name another file")
    wps = _load_waypoints(args.input)
    if (wps.ndim == 3 and wps.shape[0] == 0) or wps.shape == (0,):
        raise InputError(f"{args.input}: the batch is empty ('waypoints' has shape {wps.shape}); "
                         "give at least one path")
    if args.tool_site and not args.robot:
        raise InputError("--tool-site needs --robot")
    robot = _load_robot(args.robot, args.tool_site, args.friction) if args.robot else None
    limits = _limits(args, robot)
    dense = (args.rate or 1000.0) if args.dense_check else None
    ends = _ends(args)
    if args.ray is not None:  # one path goes as a batch of one
        batch = wps if wps.ndim == 3 else wps[None]
        ends.update({k: None if v is None else np.broadcast_to(v, (len(batch),) + v.shape)  # per path on Ray
                     for k, v in ends.items() if k.endswith("acceleration")})
        res = _distributed(args.ray).retime_ray(batch, limits, robot=robot,
                                                n_grid=args.n_grid, dense_check=dense, backend=args.backend, **ends)
        res = res if wps.ndim == 3 else res[0]
    else:
        res = jtotp.retime(wps, limits, n_grid=args.n_grid, robot=robot, dense_check=dense, backend=args.backend,
                           progress=np.ndim(wps) == 3 and len(wps) >= 32, **ends)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    trajectory.write_result(res, str(out), fmt, rate_hz=args.rate)
    items = [res[i] for i in range(len(res))] if res.batched else [res]
    failed = [i for i, r in enumerate(items) if not r.ok]
    outside = [i for i, r in enumerate(items) if r.ok and r.position_ok is False]
    times = " ".join(f"{float(r.duration):.4f}" if r.ok else "failed" for r in items)
    note = f" ({len(outside)} outside the joint range)" if outside else ""
    print(f"{len(items) - len(failed)}/{len(items)} paths OK{note}; motion time [s]: {times}; written to {out} ({fmt})")
    if dense:
        ok = [r for r in items if r.ok and float(r.duration) > 0]  # a path of zero length has no samples to check
        cost = [float(r.duration / r.grid_duration - 1) for r in ok if r.grid_duration > 0]
        if ok:
            print(f"dense check at {dense:g} Hz: worst value/limit {max(float(r.dense_ratio) for r in ok):.4f}; "
                  f"motion time +{100 * max(cost, default=0):.2f}% at most (mean +{100 * np.mean(cost or [0]):.2f}%)")
        else:
            print(f"dense check at {dense:g} Hz: no path to check (none is OK with a nonzero length)")
    for i in sorted(failed + outside):
        r = items[i]
        if i in failed:
            print(f"path {i}: {jtotp.Status(int(r.status)).name}: {r.message}")
        else:
            print(f"path {i}: OK but {trajectory.describe_position(r.position_violation)}")
    return 1 if failed or outside else 0


def _pyplot():
    try:
        import matplotlib
    except ImportError:
        raise InputError(PLOT_NEEDS) from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _read_path(file: str, index: int) -> dict:
    """Path `index` of a file written by `jtotp retime` (npz, json or csv) or `jtotp demo`: t, s, sdot, qd, qdd,
    jerk and tau (None where absent), limits {kind: (lower, upper)}, free_s/free_sdot (demo) and joint names."""
    p = pathlib.Path(file)
    if not p.is_file():
        raise InputError(f"result file not found: {file}")
    kind = p.suffix.lower().lstrip(".")
    not_ours = InputError(f"{file}: not a result written by jtotp retime or jtotp demo")
    limits, free = {}, (None, None)
    try:
        if kind == "json":
            doc = json.loads(p.read_text())
            paths = doc["trajectories"]
            n = len(paths)
            _check_index(index, n)
            e = paths[index]
            status, message, points = e["status"], e["message"], e["points"]
            if not points:
                raise InputError(f"path {index} of {file} has no samples: {status}: {message}")
            arr = lambda key: np.array([pt[key] for pt in points], float)
            data = dict(t=arr("time_from_start"), qd=arr("velocities"), qdd=arr("accelerations"),
                        tau=arr("effort") if "effort" in points[0] else None, s=np.array(e["s"], float),
                        sdot=np.array(e["sdot"], float), jerk=None if e.get("jerk") is None else np.array(e["jerk"]))
            names = e["joint_names"]
            for k, v in doc.get("limits", {}).items():  # null: no limit; (B, dof) lists: per-path limits
                lo, hi = (np.array(v[side], dtype=object) for side in ("lower", "upper"))
                lo = np.where(lo == None, -np.inf, lo).astype(float)  # noqa: E711
                hi = np.where(hi == None, np.inf, hi).astype(float)  # noqa: E711
                limits[k] = (lo[index] if lo.ndim == 2 else lo, hi[index] if hi.ndim == 2 else hi)
        elif kind == "csv":
            with open(p, newline="") as f:
                rows = list(csv.reader(f))
            header, rows = rows[0], rows[1:]
            if header[:3] != ["path", "status", "message"] or "t" not in header:
                raise not_ours
            col = {h: i for i, h in enumerate(header)}
            indices = sorted({int(r[0]) for r in rows})
            _check_index(index, len(indices))
            mine = [r for r in rows if int(r[0]) == index]
            if mine[0][col["t"]] == "":
                raise InputError(f"path {index} of {file} has no samples: {mine[0][1]}: {mine[0][2]}")
            names = [h[2:] for h in header if h.startswith("q_")]
            get = lambda h: np.array([float(r[col[h]]) for r in mine])
            joints = lambda k: np.stack([get(f"{k}_{n}") for n in names], 1) if f"{k}_{names[0]}" in col else None
            data = dict(t=get("t"), s=get("s"), sdot=get("sdot"), qd=joints("qd"), qdd=joints("qdd"),
                        jerk=joints("jerk"), tau=joints("tau"))
        else:
            with np.load(p) as f:
                if "lengths" not in f.files or "t" not in f.files:
                    raise not_ours
                z = {k: f[k] for k in f.files}
            n = len(z["lengths"])
            _check_index(index, n)
            m = int(z["lengths"][index])
            if m == 0:
                raise InputError(f"path {index} of {file} has no samples: {z['status_name'][index]}: "
                                 f"{z['message'][index]}")
            data = {k: z[k][index, :m] if k in z else None for k in ("t", "s", "sdot", "qd", "qdd", "jerk", "tau")}
            names = list(z["joint_names"])
            for k in [k[6:] for k in z if k.startswith("lower_")]:
                lo, hi = z[f"lower_{k}"], z[f"upper_{k}"]
                limits[k] = (lo[index] if lo.ndim == 2 else lo, hi[index] if hi.ndim == 2 else hi)
            if "free_sdot" in z:
                free = (z["free_s"], z["free_sdot"][index])
    except InputError:
        raise
    except (KeyError, IndexError, TypeError, ValueError, AttributeError, OSError) as e:
        raise InputError(f"{file}: not a result written by jtotp retime or jtotp demo ({type(e).__name__}: {e})") \
            from None
    return dict(data, limits=limits, free_s=free[0], free_sdot=free[1], names=names)


def _check_index(index: int, n: int) -> None:
    if not 0 <= index < n:
        raise InputError(f"--index {index} is out of range: the result holds {n} path(s)")


def _plot_path(plt, d: dict, index: int, out: str) -> None:
    panels = [(k, kind, label) for k, kind, label in
              (("qd", "velocity", "velocity [rad/s]"), ("qdd", "acceleration", "acceleration [rad/s^2]"),
               ("jerk", "jerk", "jerk [rad/s^3]"), ("tau", "torque", "torque [Nm]")) if d[k] is not None]
    fig, ax = plt.subplots(1 + len(panels), 1, figsize=(8, 2.6 * (1 + len(panels))))
    if d["free_sdot"] is not None:
        ax[0].plot(d["free_s"], d["free_sdot"], "--", color="gray", label="without jerk / torque-rate limits")
    ax[0].plot(d["s"], d["sdot"], color="C0", label="with them" if d["free_sdot"] is not None else "retimed")
    ax[0].legend(fontsize=8)
    t = d["t"]
    ax[0].set(xlabel="s", ylabel="sdot [1/s]", title=f"phase plane, path {index}, T = {t[-1]:.4f} s")
    for a, (key, kind, label) in zip(ax[1:], panels):
        values = d[key]
        peak = float(np.max(np.abs(values), initial=0.0)) or 1.0
        lims = d["limits"].get(kind, ())
        far = False
        for j in range(values.shape[1]):
            a.plot(t, values[:, j], color=f"C{j}", lw=1.2, label=d["names"][j])
            for lim in lims:  # each joint's limit in its colour, where it is not far off the data's scale
                if np.isfinite(lim[j]) and abs(lim[j]) <= 2.5 * peak:
                    a.axhline(lim[j], color=f"C{j}", ls=":", lw=0.8)
                far |= bool(np.isfinite(lim[j]) and abs(lim[j]) > 2.5 * peak)
        if far:
            a.text(0.01, 0.97, "limits beyond 2.5x the largest value not drawn", transform=a.transAxes, fontsize=7,
                   va="top", color="gray")
        a.set(xlabel="t [s]", ylabel=label)
    ax[1].legend(fontsize=7, ncol=min(7, len(d["names"])), loc="lower left", bbox_to_anchor=(0, 1), frameon=False)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def _plot(args) -> int:
    plt = _pyplot()
    data = _read_path(args.result, args.index)
    out = args.out or str(pathlib.Path(args.result).with_suffix("")) + f"_{args.index}.png"
    _plot_path(plt, data, args.index, out)
    print(f"plot: {out}")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="jtotp", description="Jerk-limited time-optimal retiming of robot paths.")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="retime the bundled example paths on the bundled robot",
                          description="Retime the bundled example paths on the bundled Panda, without and with "
                                      "jerk and torque-rate limits, then with the dense check. With --out DIR: "
                                      "DIR/demo_result.npz (1 kHz samples, as `jtotp retime --rate 1000` writes "
                                      "them) and a plot per path, DIR/demo_path<i>.png. Example: jtotp demo --out out")
    demo.add_argument("--n-grid", type=int, default=100, help="grid segments in s (default 100)")
    demo.add_argument("--out", help="folder for the results (demo_result.npz) and plots (demo_path<i>.png), optional")
    demo.set_defaults(func=_demo)
    rt = sub.add_parser("retime", help="retime waypoints from a file", epilog=EPILOG_RETIME,
                        formatter_class=argparse.RawDescriptionHelpFormatter,
                        description="Retime the paths in INPUT and write the trajectories.")
    rt.add_argument("input", help="npz or json file with 'waypoints' (B, W, dof) or (W, dof); with --ray also Parquet "
                                  "files (a file, a folder or a quoted glob 'paths/*.parquet') with a 'waypoints' "
                                  "column of (W, dof) arrays")
    rt.add_argument("--robot", help="MJCF/URDF file, or 'default' for the bundled Panda (enables torque limits)")
    for name in ("velocity", "acceleration", "jerk", "torque", "torque-rate"):
        rt.add_argument(f"--{name}", help=f"{name} limit: one number or one per joint, comma-separated")
    rt.add_argument("--torque-speed-slope", help="the torque limit falls by this times |qd| [N m s/rad]: one number "
                    "or one per joint, comma-separated (needs --robot)")
    rt.add_argument("--friction", action=argparse.BooleanOptionalAction, default=True,
                    help="add the model's joint damping and frictionloss to the torque (default: on)")
    rt.add_argument("--tool-speed", help="limit on the speed of the robot's tool site [m/s] (needs --robot)")
    rt.add_argument("--tool-acceleration", help="limit on the acceleration of the robot's tool site [m/s^2]")
    rt.add_argument("--tool-site", help="the model's site that --tool-speed/--tool-acceleration bound (default: "
                                        "the bundled robot's flange)")
    rt.add_argument("--start-speed", type=float, help="start moving: joint speed |qd| [rad/s] along the path's "
                    "tangent at its start (default: at rest; with jerk limits its acceleration is the path's at "
                    "that constant speed)")
    rt.add_argument("--end-speed", type=float, help="end moving: joint speed |qd| [rad/s] along the tangent at "
                    "the path's end (default: at rest). Both apply to every path, with --ray too; Parquet inputs "
                    "may instead hold per-path columns start_speed / end_speed")
    for end in ("start", "end"):
        rt.add_argument(f"--{end}-acceleration", help=f"joint accelerations qdd [rad/s^2] at the path's {end}, one per "
                        "joint, comma-separated (default: the path's at constant speed; at rest zero). Along the "
                        "path qdd = q'' sdot^2 + q' sddot: its part off the tangent q' must be q'' sdot^2 (from rest: "
                        "none); every path, with --ray too (Parquet inputs may hold per-path columns "
                        f"{end}_acceleration). A list that starts below zero needs '=': --{end}-acceleration=-1,2,...")
    rt.add_argument("--n-grid", type=int, default=100, help="grid segments in s (default 100)")
    rt.add_argument("--rate", type=float, help="sample the trajectories at this rate [Hz]; default: the grid")
    rt.add_argument("--dense-check", action=argparse.BooleanOptionalAction, default=True,
                    help="re-solve until samples at --rate (default 1000 Hz) are within 0.1%% of every limit "
                         "(default: on; --no-dense-check checks the limits at the grid points only)")
    rt.add_argument("--out", required=True, help="output file; its suffix (.npz, .json, .csv) gives the format "
                                                  "unless --format is given; for Parquet inputs a folder")
    rt.add_argument("--backend", choices=("highs", "ipm"), default=None,
                    help="the LP backend (default: as retime's backend=None, see the README's Backends)")
    rt.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                    help="retime on Ray (pip install \"jtotp[ray]\"): at ADDRESS (as ray.init), else RAY_ADDRESS "
                         "or a new local Ray; Parquet inputs stream through Ray Data into Parquet files in --out")
    rt.add_argument("--format", choices=FORMATS, default=None,
                    help="npz, json (ROS JointTrajectory-like) or csv; default: from the suffix of --out (a "
                         "suffix of another format is refused). Every format holds every input path in order, "
                         "with its index, status and message (layouts: README, Command line)")
    rt.set_defaults(func=_retime)
    pl = sub.add_parser("plot", help="plot one retimed path of a result file",
                        description="Phase plane and joint velocity, acceleration, jerk (and torque) against time. "
                                    "Example: jtotp plot out/demo_result.npz --index 3 --out path3.png")
    pl.add_argument("result", help="a file written by `jtotp retime` (npz, json or csv) or `jtotp demo --out`")
    pl.add_argument("--index", type=int, default=0,
                    help="which path: its index in the input batch, from 0 (default 0)")
    pl.add_argument("--out", help="PNG file (default: next to the result)")
    pl.set_defaults(func=_plot)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (InputError, ValueError, FileNotFoundError) as e:
        print(f"jtotp {args.command}: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
