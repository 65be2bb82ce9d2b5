"""`retime`: the public entry point. Samples the paths, builds each path's rows, runs the SLP, assembles results.

Internally every path is solved in its own time unit (nondimensionalised): limits (v, a, j) in a unit of tau
seconds become (v tau, a tau^2, j tau^3), with tau chosen so that x is of order one. The problem is invariant
under this scaling, so very short paths and very loose or tight limits stay well conditioned.
"""

from __future__ import annotations

import concurrent.futures
import functools
import os

import jax
import jax.numpy as jnp
import numpy as np

from . import path as path_mod
from . import rows, slp, timing
from .backend import HighsBackend, LPStatus
from .limits import Limits, normalise
from .result import RetimeResult, Status


def _grid(n_grid, grid) -> np.ndarray:
    if grid is None:
        if int(n_grid) != n_grid or n_grid < 2:
            raise ValueError(f"n_grid: expected an integer >= 2 (number of grid segments), got {n_grid!r}")
        return path_mod.uniform_grid(int(n_grid))
    g = np.asarray(grid, dtype=np.float64)
    if g.ndim != 1 or len(g) < 3:
        raise ValueError(f"grid: expected a 1-D array of at least 3 points in [0, 1], got shape {g.shape}")
    if not np.all(np.isfinite(g)) or not np.all(np.diff(g) > 0) or g[0] != 0.0 or g[-1] != 1.0:
        raise ValueError("grid: expected strictly increasing finite points from 0 to 1 (grid[0] = 0, grid[-1] = 1)")
    return g


def _check_knots(knots, w: int):
    if knots is None:
        return None
    k = np.asarray(knots, dtype=np.float64)
    if k.shape != (w,):
        raise ValueError(f"knots: expected shape ({w},), one per waypoint, got {k.shape}")
    if not np.all(np.isfinite(k)) or not np.all(np.diff(k) > 0) or k[0] != 0.0 or k[-1] != 1.0:
        raise ValueError("knots: expected strictly increasing finite values from 0 to 1 (knots[0] = 0, knots[-1] = 1)")
    return k


@functools.partial(jax.jit, static_argnames="bc_type")
def _sample_batch(waypoints, s, knots, bc_type):
    return jax.vmap(lambda w: path_mod.sample_spline(w, s, knots, bc_type))(waypoints)


def _time_unit(dq, ddq, bounds) -> np.ndarray:
    """Per-path time unit tau (B,): x_scale = median over nodes of the tightest single-node estimate of x."""
    mag = lambda kind: np.minimum(-bounds.lower[kind], bounds.upper[kind])
    v, a, j = mag("velocity"), mag("acceleration"), mag("jerk")
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        adq, addq = np.abs(dq), np.abs(ddq)
        caps = np.stack([(v / adq) ** 2, a / (adq + addq), (j / (adq + addq)) ** (2 / 3)], axis=-1)
        caps = np.where(np.isnan(caps), np.inf, caps).min(axis=(-1, -2))  # (B, N+1)
    caps = np.where(np.isfinite(caps) & (caps > 0), caps, np.nan)
    scale = np.nanmedian(np.where(np.all(np.isnan(caps), axis=1, keepdims=True), 1.0, caps), axis=1)
    return 1.0 / np.sqrt(scale)


def _problems(dq, ddq, delta, bounds, tau, boundary_jerk):
    """One `slp.Problem` per path, in each path's own time unit (numpy, float64)."""
    a_self, a_other = rows.acceleration_terms(dq, ddq, delta)
    jerk_coef = rows.jerk_terms(a_self, a_other)
    scaled = [bounds.scaled(t) for t in tau]
    per_path = lambda kind, side: np.stack([getattr(b, side)[kind] for b in scaled])  # (B, dof)
    cap = rows.velocity_cap(dq, per_path("velocity", "lower"), per_path("velocity", "upper"))
    if boundary_jerk and bounds.has("jerk"):
        first, last = rows.boundary_jerk_caps(a_self, a_other, delta, per_path("jerk", "lower"),
                                              per_path("jerk", "upper"))
        cap[:, 1] = np.minimum(cap[:, 1], first)
        cap[:, -2] = np.minimum(cap[:, -2], last)
    return [slp.Problem(delta=delta, a_self=a_self[b], a_other=a_other[b], x_cap=cap[b],
                        acc_lower=sb.lower["acceleration"], acc_upper=sb.upper["acceleration"],
                        jerk_lower=sb.lower["jerk"], jerk_upper=sb.upper["jerk"], jerk_coef=jerk_coef[b])
            for b, sb in enumerate(scaled)]


def _status(sol: slp.Solution) -> tuple[Status, str]:
    if sol.converged:
        return Status.OK, f"converged: model gap {sol.gap:.1e} after {sol.iterations} LPs"
    if sol.lp_status == LPStatus.INFEASIBLE:
        return Status.INFEASIBLE, "the limits admit no motion along this path"
    if sol.lp_status == LPStatus.ERROR:
        return Status.SOLVER_ERROR, f"the LP solver failed after {sol.iterations} LPs; best feasible iterate kept"
    return Status.MAX_ITER, f"iteration cap reached (gap {sol.gap:.1e}); best feasible iterate kept"


def retime(waypoints, limits: Limits, knots=None, n_grid: int = 100, grid=None, boundary_jerk: bool = True,
           bc_type: str = "not-a-knot", *, tol: float = 1e-9, max_iter: int = 100, backend=None,
           workers: int | None = None) -> RetimeResult:
    """Time-optimal, rest-to-rest retiming of one path (W, dof) or a batch (B, W, dof) of paths.

    `waypoints` may also be a `SampledPath` (then `knots`, `n_grid`, `grid` and `bc_type` are not used).
    Limits: see `Limits`. The path is `scipy.interpolate.CubicSpline(knots, waypoints, bc_type, axis=0)` with
    chord-length knots by default; the grid is `n_grid` equal steps in s, or `grid`. With `boundary_jerk` the
    acceleration ramps from and to zero at the ends within the jerk limit. `tol` is the relative model gap at
    which the SLP stops; `max_iter` caps the LPs per path; `workers` threads solve LPs in parallel.
    """
    if bc_type not in path_mod.BC_TYPES:
        raise ValueError(f"bc_type: expected one of {path_mod.BC_TYPES}, got {bc_type!r}")
    backend = backend or HighsBackend()
    with jax.enable_x64(True):
        if isinstance(waypoints, path_mod.SampledPath):
            sampled, single = _check_sampled(waypoints)
            s = np.asarray(sampled.s, np.float64)
            s = s if s.ndim == 1 else s[0]
            valid = np.ones(sampled.dq.shape[0], bool)
        else:
            w = np.asarray(waypoints, dtype=np.float64)
            if w.ndim not in (2, 3):
                raise ValueError(f"waypoints: expected shape (W, dof) or (B, W, dof), got {w.shape}")
            single = w.ndim == 2
            w = w[None] if single else w
            if w.shape[1] < 2:
                raise ValueError(f"waypoints: a path needs at least 2 waypoints, got {w.shape[1]}")
            valid = np.all(np.isfinite(w), axis=(1, 2))
            if single and not valid[0]:
                raise ValueError("waypoints contain NaN or inf")
            s = _grid(n_grid, grid)
            k = _check_knots(knots, w.shape[1])
            sampled = _sample_batch(jnp.asarray(np.where(valid[:, None, None], w, 0.0)), jnp.asarray(s),
                                    None if k is None else jnp.asarray(k), bc_type)
        dof = sampled.dq.shape[-1]
        bounds = normalise(limits, dof)
        if not any(bounds.has(kind) for kind in ("velocity", "acceleration", "jerk")):
            raise ValueError("limits: at least one of velocity, acceleration or jerk must be given, "
                             "else the motion time is zero (the problem is unbounded)")
        delta = np.diff(s)
        dq, ddq = np.asarray(sampled.dq), np.asarray(sampled.ddq)
        tau = _time_unit(dq, ddq, bounds)
        problems = _problems(dq, ddq, delta, bounds, tau, boundary_jerk)

    moving = valid & (np.max(np.abs(dq), axis=(1, 2)) > 0)

    def run(b):
        if not moving[b]:
            return None
        return slp.solve(problems[b], backend, tol=tol, max_iter=max_iter)

    workers = workers or os.cpu_count() or 1
    if workers > 1 and len(problems) > 1:
        with concurrent.futures.ThreadPoolExecutor(workers) as pool:
            sols = list(pool.map(run, range(len(problems))))
    else:
        sols = [run(b) for b in range(len(problems))]
    return _assemble(sampled, s, problems, sols, tau, valid, single)


def _check_sampled(p: path_mod.SampledPath):
    dq = np.asarray(p.dq, np.float64)
    single = dq.ndim == 2
    arrays = {name: np.asarray(getattr(p, name), np.float64) for name in ("q", "dq", "ddq")}
    arrays = {k: (v[None] if single else v) for k, v in arrays.items()}
    shape = arrays["dq"].shape
    s = np.asarray(p.s, np.float64)
    if s.ndim != 1 or len(s) != shape[1] or not np.all(np.diff(s) > 0):
        raise ValueError(f"SampledPath.s: expected a strictly increasing (N+1,) grid matching q' {shape}")
    for k, v in arrays.items():
        if v.shape != shape:
            raise ValueError(f"SampledPath.{k}: expected shape {shape[1:] if single else shape}, got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"SampledPath.{k} contains NaN or inf")
    return path_mod.SampledPath(s=s, q=arrays["q"], dq=arrays["dq"], ddq=arrays["ddq"]), single


def _assemble(sampled, s, problems, sols, tau, valid, single) -> RetimeResult:
    q, dq = np.asarray(sampled.q), np.asarray(sampled.dq)
    n1, dof = len(s), dq.shape[-1]
    fields = {k: [] for k in ("duration", "status", "message", "iterations", "gap", "x", "sdot", "t", "qd", "qdd",
                              "jerk", "jerk_start", "jerk_end")}
    for b, (p, sol) in enumerate(zip(problems, sols)):
        if not valid[b]:
            status, msg, x, it, gap = Status.INVALID_INPUT, "waypoints contain NaN or inf", np.zeros(n1), 0, np.nan
        elif sol is None:
            status, msg, x, it, gap = Status.OK, "the path has zero length", np.zeros(n1), 0, 0.0
        else:
            status, msg = _status(sol)
            x, it, gap = sol.x, sol.iterations, sol.gap
        # back to seconds: x' = x tau^2
        x_si = x / tau[b] ** 2
        dt = timing.segment_times(x, p.delta) * tau[b]
        dt = np.where(np.isfinite(dt), dt, 0.0)
        qdd = slp.accelerations(p, x) / tau[b] ** 2
        with np.errstate(divide="ignore", invalid="ignore"):
            h = timing.mean_steps(dt)[:, None]
            jerk = np.where(h > 0, np.diff(qdd[:-1], axis=0) / np.where(h > 0, h, 1.0), 0.0)
            ramp = lambda a, d: np.where(d > 0, a / np.where(d > 0, d / 2, 1.0), 0.0)
            j_start = ramp(qdd[0], dt[0])
            j_end = np.stack([ramp(qdd[-2], dt[-1]), ramp(qdd[-1], dt[-1])])
        values = dict(duration=float(dt.sum()), status=int(status), message=msg, iterations=it, gap=gap, x=x_si,
                      sdot=np.sqrt(x_si), t=np.concatenate([[0.0], np.cumsum(dt)]), qd=dq[b] * np.sqrt(x_si)[:, None],
                      qdd=qdd, jerk=jerk, jerk_start=j_start, jerk_end=j_end)
        for k, v in values.items():
            fields[k].append(v)
    out = {k: (v[0] if single else (tuple(v) if k == "message" else np.asarray(v))) for k, v in fields.items()}
    if single:
        out["status"] = Status(out["status"])
        out = {k: (np.asarray(v) if k not in ("message", "status") else v) for k, v in out.items()}
    return RetimeResult(s=s, q=q[0] if single else q, **out)
