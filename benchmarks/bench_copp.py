"""COPP's published protocol: jtotp against copp-py's TOPP2-RA, TOPP3-LP and TOPP3-SOCP on the same paths.

7 DOF, 50 waypoints per joint uniform in [-0.5, 0.5), 1000 grid intervals, v = 1, a = 5, j = 50, each limit
scaled per joint and sign by a uniform factor in [0.9, 1.1) (asymmetric limits). All solvers get the same
spline (jtotp's chord-length cubic spline) sampled on the same grid: q, q', q'', q''' for COPP.

The motion times are not directly comparable: COPP limits the instantaneous jerk at the nodes after one
linearisation around the TOPP2 profile; jtotp limits the paper's discrete jerk (the change of acceleration over
the mean step). So the dense check is put next to them: q(t) = path(s(t)) sampled at 1 kHz from each solver's
own time law, velocity/acceleration/jerk by central differences of q, worst |value| / limit.

Each jtotp configuration is run once on the first path before the timings (compilation apart).
Run: python benchmarks/bench_copp.py [--paths 100] [--n-grid 1000] [--out DIR]   (--paths 20 for a quick run)
Writes benchmarks/results/copp_n{N}.json and .md (or into --out).
"""

import argparse
import json
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

import jtotp
from jtotp import path as path_mod
from jtotp import trajectory

RATE = 1000.0


def protocol(n_paths, seed=0):
    rng = np.random.default_rng(seed)
    wps = rng.uniform(-0.5, 0.5, (n_paths, 50, 7))
    scale = lambda: rng.uniform(0.9, 1.1, (n_paths, 2, 7))
    limits = [{k: (-base * f[:, 0], base * f[:, 1]) for k, base, f in
               (("velocity", 1.0, fv), ("acceleration", 5.0, fa), ("jerk", 50.0, fj))}
              for fv, fa, fj in [(scale(), scale(), scale())]][0]
    return wps, [{k: (v[0][i], v[1][i]) for k, v in limits.items()} for i in range(n_paths)]


def uniform_times(duration):
    """A uniform 1/RATE grid from 0 past the end (the robot rests at s = 1 after it), so differences stay uniform."""
    return np.arange(0.0, duration + 3.0 / RATE, 1.0 / RATE)


def dense_ratios(knots, coeffs, s, lim):
    """Worst |value| / limit over samples q(t) = path(s(t)) on `uniform_times`, by central differences of q."""
    with jax.enable_x64(True):
        q = np.asarray(path_mod.evaluate_spline(jnp.asarray(knots), jnp.asarray(coeffs), jnp.asarray(s)).q)
    h = 1.0 / RATE
    q = np.concatenate([q[:1], q[:1], q])  # at rest before the motion
    values = {"velocity": (q[3:-1] - q[1:-3]) / (2 * h),
              "acceleration": (q[3:-1] - 2 * q[2:-2] + q[1:-3]) / h**2,
              "jerk": (q[4:] - 2 * q[3:-1] + 2 * q[1:-3] - q[:-4]) / (2 * h**3)}
    out = {}
    for kind, v in values.items():
        lo, hi = lim[kind]
        out[kind] = float(np.max(np.where(v >= 0, v / hi, v / lo)))
    return out


def copp_solve(s, q, dq, ddq, dddq, lim):
    import copp_py as copp

    robot = copp.Robot(7)
    robot.append_s(s)
    robot.set_q(q, dq, ddq, 0, dddq=dddq)
    n = len(s)
    robot.add_velocity_limits(lim["velocity"][1], lim["velocity"][0], start_idx_s=0, length=n)
    robot.add_acceleration_limits(lim["acceleration"][1], lim["acceleration"][0], start_idx_s=0, length=n)
    robot.add_jerk_limits(lim["jerk"][1], lim["jerk"][0], start_idx_s=0, length=n)
    out = {}
    t0 = time.perf_counter()
    a2 = copp.solver.topp2_ra.solve(copp.solver.topp2_ra.Problem(robot.constraints, idx_s_interval=(0, n - 1),
                                                                 a_boundary=(0.0, 0.0)))
    t_ra = time.perf_counter() - t0
    out["TOPP2-RA"] = dict(seconds=t_ra, duration=float(copp.interpolation.s_to_t_topp2(s, a2)[0]))
    for name, mod in (("TOPP3-LP", copp.solver.topp3_lp), ("TOPP3-SOCP", copp.solver.topp3_socp)):
        t0 = time.perf_counter()
        try:
            prof = mod.solve(mod.Problem(robot.constraints, a2, idx_s_start=0))
            elapsed = time.perf_counter() - t0 + t_ra  # TOPP3 needs the TOPP2 profile first
            prof.force_positive_a(s)
            T, t_s = copp.interpolation.s_to_t_topp3(s, prof)
            t = uniform_times(T)
            st = copp.interpolation.t_to_s_topp3_samples(s, prof, t_s, t[t <= T])
        except Exception as e:  # a peer's failure is reported, not fatal
            out[name] = dict(seconds=time.perf_counter() - t0, error=f"{type(e).__name__}: {str(e).splitlines()[0]}")
            continue
        st = np.concatenate([st, np.ones(np.sum(t > T))])  # at rest at the end after T
        out[name] = dict(seconds=elapsed, duration=float(T), s_of_t=np.nan_to_num(st, nan=1.0))
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--paths", type=int, default=100)
    ap.add_argument("--n-grid", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--out", default=str(pathlib.Path(__file__).parent / "results"))
    args = ap.parse_args()
    wps, limits = protocol(args.paths)
    s = np.linspace(0.0, 1.0, args.n_grid + 1)
    for dense, sides in ((None, "forward"), (None, "both"), (RATE, "both")):  # warm-up: compiled for this shape
        jtotp.retime(wps[0], jtotp.Limits(**limits[0]), grid=s, dense_check=dense, workers=args.workers,
                     jerk_sides=sides, backend="highs")
    rows = []
    for i in range(args.paths):
        lim = limits[i]
        jl = jtotp.Limits(**lim)
        with jax.enable_x64(True):
            p = path_mod.sample_spline(jnp.asarray(wps[i]), jnp.asarray(s))
            q, dq, ddq, dddq = (np.asarray(a) for a in (p.q, p.dq, p.ddq, p.dddq))
        row = {"path": i}
        row["copp"] = copp_solve(s, q, dq, ddq, dddq, lim)
        for label, dense, sides in (("jtotp", None, "forward"), ("jtotp both", None, "both"),
                                    ("jtotp dense", RATE, "both")):
            t0 = time.perf_counter()
            res = jtotp.retime(wps[i], jl, grid=s, dense_check=dense, workers=args.workers, jerk_sides=sides,
                               backend="highs")
            elapsed = time.perf_counter() - t0
            s_of_t = trajectory.time_law(res, uniform_times(res.duration))[0]
            row[label] = dict(seconds=elapsed, duration=float(res.duration), status=res.status.name,
                              rounds=None if dense is None else int(res.dense_rounds),
                              dense=dense_ratios(res.knots, res.coeffs, s_of_t, lim))
        for name, r in row["copp"].items():
            if "s_of_t" in r:
                r["dense"] = dense_ratios(res.knots, res.coeffs, r.pop("s_of_t"), lim)
        rows.append(row)
        print(i, {k: (v["duration"], round(v["seconds"], 3)) for k, v in row.items() if k not in ("path", "copp")},
              {k: (v.get("duration"), round(v["seconds"], 3)) for k, v in row["copp"].items()}, flush=True)
    batched(wps, limits, s, rows, args)
    write(rows, args)


def batched(wps, limits, s, rows, args):
    """jtotp on all paths in one call, each with its own limits ((B, dof) arrays), on the IPM backend. A first
    call of each configuration compiles (timed apart: it includes one solve). Per-path seconds: call time / B."""
    per_path = jtotp.Limits(**{k: tuple(np.stack([lim[k][side] for lim in limits]) for side in (0, 1))
                               for k in limits[0]})
    t0 = time.perf_counter()
    jtotp.retime(wps, per_path, grid=s, backend="ipm")  # the spline sampling's batch shape and the IPM
    jtotp.retime(wps[:1], per_path.path(0), grid=s, backend="ipm", jerk_sides="both")  # the IPM with both
    compile_s = time.perf_counter() - t0
    for label, dense, sides in (("jtotp batch (IPM)", None, "forward"), ("jtotp dense batch (IPM)", RATE, "both")):
        t0 = time.perf_counter()
        res = jtotp.retime(wps, per_path, grid=s, dense_check=dense, workers=args.workers, jerk_sides=sides,
                           backend="ipm")
        elapsed = (time.perf_counter() - t0) / len(wps)
        for i, row in enumerate(rows):
            r = res[i]
            s_of_t = trajectory.time_law(r, uniform_times(r.duration))[0]
            row[label] = dict(seconds=elapsed, duration=float(r.duration), status=r.status.name,
                              rounds=None if dense is None else int(r.dense_rounds), compile_seconds=compile_s,
                              dense=dense_ratios(r.knots, r.coeffs, s_of_t, limits[i]))
        print(label, f"{1e3 * elapsed:.1f} ms per path; first calls (compilation) {compile_s:.1f} s",
              flush=True)


def write(rows, args):
    solvers = ["jtotp", "jtotp both", "jtotp dense", "jtotp batch (IPM)", "jtotp dense batch (IPM)"] + list(rows[0]["copp"])
    get = lambda r, name: r[name] if name in r else r["copp"][name]
    summary = {}
    for name in solvers:
        entries = [get(r, name) for r in rows if "error" not in get(r, name) and get(r, name).get("status", "OK") == "OK"]
        summary[name] = dict(
            ok=len(entries), ms_per_path=1e3 * float(np.mean([e["seconds"] for e in entries])) if entries else None,
            mean_duration=float(np.mean([e["duration"] for e in entries])) if entries else None,
            worst_dense={k: float(np.max([e["dense"][k] for e in entries])) for k in ("velocity", "acceleration", "jerk")}
            if entries and "dense" in entries[0] else None)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = dict(paths=len(rows), n_grid=args.n_grid, rate_hz=RATE, machine="2-core CPU (this repo's CI machine class)")
    stem = f"copp_n{args.n_grid}"
    (out / f"{stem}.json").write_text(json.dumps(dict(meta=meta, summary=summary, rows=rows), indent=1))
    ref = summary["TOPP3-SOCP"]["ms_per_path"]
    lines = [f"# COPP protocol: {len(rows)} paths, 7 DOF, 50 waypoints, {args.n_grid} intervals, v/a/j = 1/5/50 x U[0.9, 1.1)",
             "", "Dense ratios: worst |value| / limit over q(t) sampled at 1 kHz, central differences of q.",
             "Motion times are not directly comparable (COPP: node jerk after one linearisation; jtotp: discrete jerk).",
             "jtotp: the paper's jerk rows (forward node accelerations); jtotp both: jerk_sides='both' (the rows of",
             "the accelerations from the left too); jtotp dense: dense_check at 1 kHz (with jerk_sides='both').",
             "jtotp: one retime call per path, HiGHS; batch (IPM): one call for all paths, each with its own limits,",
             f"IPM backend, ms/path = the call's time / B (first calls, compilation and one solve: {rows[0]['jtotp batch (IPM)']['compile_seconds']:.1f} s).", "",
             "| solver | OK | ms/path | speed-up vs TOPP3-SOCP | mean T [s] | dense v | dense a | dense j |",
             "|---|---|---|---|---|---|---|---|"]
    for name, sm in summary.items():
        d = sm["worst_dense"] or {}
        speed = f"{ref / sm['ms_per_path']:.1f}x" if sm["ms_per_path"] and ref else "-"
        ms = f"{sm['ms_per_path']:.1f}" if sm["ms_per_path"] else "-"
        mt = f"{sm['mean_duration']:.4f}" if sm["mean_duration"] else "-"
        lines.append(f"| {name} | {sm['ok']}/{len(rows)} | {ms} | {speed} | {mt} | "
                     + " | ".join(f"{d[k]:.3f}" if k in d else "-" for k in ("velocity", "acceleration", "jerk")) + " |")
    (out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
