"""Stage 1, the paths on the grid: the spline's q, q', q'' for a batch (numpy on a CPU, a compiled program on an
accelerator) and, with a robot, MJX's dynamics coefficients m, c, g at every node (and its tool site's v, a where
a tool limit is given; one JAX program each, vmapped); with the checks of the inputs they come from."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from . import _cache
from . import path as path_mod
from ._array import xp_of


def grid_points(n_grid, grid, graded: bool) -> np.ndarray:
    """`grid` checked, or `n_grid` segments: graded at the ends (`path.graded_grid`) where `graded` (`retime`'s
    dense check under third-order limits from and to rest), else equal."""
    if grid is None:
        if isinstance(n_grid, bool) or int(n_grid) != n_grid or n_grid < 2:
            raise ValueError(f"n_grid: expected an integer >= 2 (number of grid segments), got {n_grid!r}")
        return (path_mod.graded_grid if graded else path_mod.uniform_grid)(int(n_grid))
    g = np.asarray(grid, dtype=np.float64)
    if g.ndim != 1 or len(g) < 3:
        raise ValueError(f"grid: expected a 1-D array of at least 3 points in [0, 1], got shape {g.shape}")
    if not np.all(np.isfinite(g)) or not np.all(np.diff(g) > 0) or g[0] != 0.0 or g[-1] != 1.0:
        raise ValueError("grid: expected strictly increasing finite points from 0 to 1 (grid[0] = 0, grid[-1] = 1)")
    return g


def check_knots(knots, w: int):
    if knots is None:
        return None
    k = np.asarray(knots, dtype=np.float64)
    if k.shape != (w,):
        raise ValueError(f"knots: expected shape ({w},), one per waypoint, got {k.shape}")
    if not np.all(np.isfinite(k)) or not np.all(np.diff(k) > 0) or k[0] != 0.0 or k[-1] != 1.0:
        raise ValueError("knots: expected strictly increasing finite values from 0 to 1 (knots[0] = 0, knots[-1] = 1)")
    return k


def spline_of(waypoints, s, knots, bc_type):
    """The splines of paths (..., W, dof): knots (..., W) (default: chord-length, following the waypoints),
    coefficients (..., W-1, 4, dof) and their samples on s; the one definition that the solver's rows (numpy, on
    the host) and the gradient (traced) sample."""
    k = path_mod.chord_knots(waypoints) if knots is None else knots
    if k.ndim < waypoints.ndim - 1:  # given knots, shared by a batch
        k = xp_of(k).broadcast_to(k, waypoints.shape[:-1])
    c = path_mod.spline_coefficients(k, waypoints, bc_type)
    return k, c, path_mod.evaluate_spline(k, c, s)


_spline_program = _cache.Program(spline_of, "spline", static_argnames=("bc_type",))
ACCELERATOR_CHUNK = 1024  # paths per compiled spline call on an accelerator (a guess, not measured)


def spline_batch(waypoints, s, knots, bc_type):
    """`spline_of` for a batch (B, W, dof) of numpy waypoints, numpy out: numpy itself on a CPU (no compilation,
    each path's numbers whatever its batch); on an accelerator its compiled program, in calls of
    ACCELERATOR_CHUNK paths (`_cache.in_chunks`), where numpy's time on the host would grow with B."""
    if jax.default_backend() == "cpu":
        return spline_of(waypoints, s, knots, bc_type)
    k, c, p = _cache.in_chunks(_spline_program, ACCELERATOR_CHUNK, [waypoints], s, knots, bc_type=bc_type)
    return k, c, dataclasses.replace(p, s=s)  # the grid is no batched output


@dataclasses.dataclass(frozen=True)
class Samples:
    """The sampled batch in seconds: path derivatives (B, N+1, dof) and, with a robot, m, c, g (B, N+1, dof) and,
    for tool limits, the tool site's v = J q' and a = J q'' + (dJ/dq q') q' (B, N+1, 3)."""

    s: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    valid: np.ndarray
    dyn: tuple | None
    knots: np.ndarray | None = None  # (B, W', dof) per path spline, when given as waypoints (padded: see coeffs)
    coeffs: list | None = None
    tool: tuple | None = None
    friction: tuple | None = None  # the robot's (damping, frictionloss) (dof,) each, or None (`Robot.friction`)


def _merge_repeated(w: np.ndarray, valid: np.ndarray):
    """Drops consecutive repeated waypoints (zero-length chords would give repeated knots); paths keep their
    geometry. Returns the paths grouped by their new waypoint count: {W': (indices, waypoints (n, W', dof))}."""
    groups = {}
    for i, path in enumerate(w):
        keep = np.concatenate([[True], np.any(np.diff(path, axis=0) != 0, axis=1)]) if valid[i] else np.ones(len(path), bool)
        merged = path[keep] if keep.sum() >= 2 else path[[0, -1]]  # all equal: a zero-length path
        groups.setdefault(len(merged), []).append((i, merged))
    return {n: (np.array([i for i, _ in g]), np.stack([m for _, m in g])) for n, g in groups.items()}


def _check_sampled(p: path_mod.SampledPath):
    dq = np.asarray(p.dq, np.float64)
    single = dq.ndim == 2
    arrays = {name: np.asarray(getattr(p, name), np.float64) for name in ("q", "dq", "ddq")}
    arrays = {k: (v[None] if single else v) for k, v in arrays.items()}
    shape = arrays["dq"].shape
    s = np.asarray(p.s, np.float64)
    s = s[0] if s.ndim == 2 else s
    if s.ndim != 1 or len(s) != shape[1] or not np.all(np.diff(s) > 0):
        raise ValueError(f"SampledPath.s: expected a strictly increasing (N+1,) grid matching q' {shape}")
    for k, v in arrays.items():
        if v.shape != shape:
            raise ValueError(f"SampledPath.{k}: expected shape {shape[1:] if single else shape}, got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"SampledPath.{k} contains NaN or inf")
    return s, arrays["q"], arrays["dq"], arrays["ddq"], single


def sample(waypoints, knots, n_grid, grid, bc_type, robot, merge, tool: bool = False,
           graded: bool = False) -> tuple[Samples, bool]:
    splines = None
    if isinstance(waypoints, path_mod.SampledPath):
        s, q, dq, ddq, single = _check_sampled(waypoints)
        valid = np.ones(q.shape[0], bool)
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
        if robot is not None and w.shape[2] != robot.dof:
            raise ValueError(f"waypoints have {w.shape[2]} columns but the robot retimes {robot.dof} joints "
                             f"{list(robot.joint_names)}; pass one column per retimed joint")
        s = grid_points(n_grid, grid, graded)
        k = check_knots(knots, w.shape[1])
        w = np.where(valid[:, None, None], w, 0.0)
        if k is None and not merge:
            # repeated consecutive waypoints make repeated chord knots: such paths are invalid here
            repeated = np.any(np.all(np.diff(w, axis=1) == 0, axis=2), axis=1) & ~np.all(w == w[:, :1], axis=(1, 2))
            valid = valid & ~repeated
            w = np.where(valid[:, None, None], w, np.linspace(0.0, 1.0, w.shape[1])[:, None])
        groups = _merge_repeated(w, valid) if (k is None and merge) else {w.shape[1]: (np.arange(len(w)), w)}
        q, dq, ddq = (np.zeros((len(w), len(s), w.shape[2])) for _ in range(3))
        splines = [None] * len(w)
        for idx, group in groups.values():
            kn, co, p = spline_batch(group, s, k, bc_type)
            q[idx], dq[idx], ddq[idx] = p.q, p.dq, p.ddq
            for j, i in enumerate(idx):
                splines[i] = (kn[j], co[j])
    if robot is not None and q.shape[-1] != robot.dof:
        raise ValueError(f"the path has {q.shape[-1]} joints but the robot retimes {robot.dof} joints "
                         f"{list(robot.joint_names)}")
    dyn = None if robot is None else robot.coefficients(q, dq, ddq)
    tool_terms = robot.tool_coefficients(q, dq, ddq) if tool else None
    return Samples(s=s, q=q, dq=dq, ddq=ddq, valid=valid, dyn=dyn, coeffs=splines, tool=tool_terms,
                   friction=None if robot is None else robot.friction), single
