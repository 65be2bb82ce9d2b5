"""`retime`: the public entry point. Samples the paths, builds each path's rows, runs the SLP, assembles results.

Internally every path is solved in its own time unit (nondimensionalised): limits (v, a, j) in a unit of tau
seconds become (v tau, a tau^2, j tau^3) (torque terms likewise, see `Bounds.scaled`), with tau chosen so that x
is of order one. The problem is invariant under this scaling, so very short paths and very loose or tight limits
stay well conditioned.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np

from . import path as path_mod
from . import _cache, constraints, slp, timing, trajectory
from .backend import HighsBackend, LPStatus
from .ipm import IpmBackend
from .limits import KINDS, Limits, normalise
from .result import RetimeResult, Status


def _grid(n_grid, grid) -> np.ndarray:
    if grid is None:
        if isinstance(n_grid, bool) or int(n_grid) != n_grid or n_grid < 2:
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


def _spline_samples(waypoints, s, knots, bc_type):
    """Knots (B, W), coefficients (B, W-1, 4, dof) and samples on s of each path's spline."""
    def one(w):
        k = path_mod.chord_knots(w) if knots is None else knots
        c = path_mod.spline_coefficients(k, w, bc_type)
        return k, c, path_mod.evaluate_spline(k, c, s)

    return jax.vmap(one)(waypoints)


_sample_batch = _cache.Program(_spline_samples, "spline", static_argnames=("bc_type",))


@dataclasses.dataclass(frozen=True)
class _Batch:
    """The sampled batch in seconds: path derivatives (B, N+1, dof) and, with a robot, m, c, g (B, N+1, dof)."""

    s: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    valid: np.ndarray
    dyn: tuple | None
    knots: np.ndarray | None = None  # (B, W', dof) per path spline, when given as waypoints (padded: see coeffs)
    coeffs: list | None = None


def _time_unit(b: _Batch, bounds) -> np.ndarray:
    """Per-path time unit tau (B,): 1 / sqrt of the median over nodes of the tightest single-node estimate of x."""
    mag = lambda kind: np.minimum(-bounds.lower[kind], bounds.upper[kind])[..., None, :]  # (B or 1, 1, dof)
    v, a, j = mag("velocity"), mag("acceleration"), mag("jerk")
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        adq, addq = np.abs(b.dq), np.abs(b.ddq)
        caps = [(v / adq) ** 2, a / (adq + addq), (j / (adq + addq)) ** (2 / 3)]
        if b.dyn is not None:
            m, c, g = b.dyn
            caps.append(np.maximum(mag("torque") - np.abs(g), 0.0) / (np.abs(m) + np.abs(c)))
        caps = np.stack(caps, axis=-1)
        caps = np.where(np.isnan(caps), np.inf, caps).min(axis=(-1, -2))  # (B, N+1)
    caps = np.where(np.isfinite(caps) & (caps > 0), caps, np.nan)
    scale = np.nanmedian(np.where(np.all(np.isnan(caps), axis=1, keepdims=True), 1.0, caps), axis=1)
    return 1.0 / np.sqrt(scale)


def _problems(b: _Batch, idx, bounds, tau, boundary_jerk: bool, derate=None,
              jerk_sides: str = "forward") -> constraints.Problem:
    """The rows of paths idx (n,), each in its own time unit tau[idx], built for all of them at once: one
    Problem whose arrays lead with the path axis (delta, the grid's, is shared); `.take(k)` is path idx[k]'s.
    A joint limited in some of the paths only has infinite bounds in the others. `derate` (optional, one per
    path) maps a limit kind to per-node factors (N+1, dof) in (0, 1] on its bounds (the dense-check repair)."""
    idx = np.asarray(idx)
    sb = bounds.take(idx).scaled(tau[idx][:, None])  # (n, dof) bounds
    n1, dof = len(b.s), b.dq.shape[-1]
    shrunk = {kind for d in (derate or ()) for kind in d}
    factor = {kind: np.stack([d.get(kind, np.ones((n1, dof))) for d in derate]) for kind in shrunk}
    lower = {kind: v[:, None] * factor.get(kind, 1.0) for kind, v in sb.lower.items()}  # (n, 1 or N+1, dof)
    upper = {kind: v[:, None] * factor.get(kind, 1.0) for kind, v in sb.upper.items()}
    dq = b.dq[idx]
    quantities = {"path": constraints.Affine(dq, b.ddq[idx], np.zeros_like(dq))}
    kinds = KINDS
    if b.dyn is not None:  # tau - g = (c x + m u) / tau^2 in seconds: g is scaled by tau^2 with the rest
        m, c, g = (d[idx] for d in b.dyn)
        quantities["torque"] = constraints.Affine(m, c, g * (tau[idx] ** 2)[:, None, None])
    else:
        kinds = tuple(k for k in KINDS if k not in ("torque", "torque_rate"))
    names = constraints.families(kinds, jerk_sides, boundary_jerk)
    return constraints.problem(quantities, np.diff(b.s), lower, upper, names)


JERK_SIDES = constraints.JERK_SIDES
IPM_MIN_BATCH = 256  # on a CPU, backend=None takes the IPM from this many paths on (see the README)


@dataclasses.dataclass(frozen=True)
class _WhenCompiled:
    """`backend=None` on a CPU for IPM_MIN_BATCH paths or more: the IPM where its program for the batch's rows is
    compiled (in this process or in jtotp's disk cache), else HiGHS, while a detached low-priority process
    compiles the IPM's program into the disk cache for the next call. A first call is never slower than HiGHS;
    each call uses one solver for all its paths."""

    ipm: IpmBackend = IpmBackend()

    def choose(self, problems: constraints.Problem):
        if self.ipm.ready(problems):
            return self.ipm
        self.ipm.compile_in_background(problems)
        return HighsBackend()


def _backend(backend, n_paths: int, third_order: str = "slp"):
    """A backend strategy object from None / "highs" / "ipm" / an instance. None: the IPM on an accelerator; on a
    CPU for batches of IPM_MIN_BATCH paths or more the IPM once it is compiled (`_WhenCompiled`); otherwise (and
    for the one-shot baselines, which need it) HiGHS."""
    if backend is None:
        if third_order != "slp" or (jax.default_backend() == "cpu" and n_paths < IPM_MIN_BATCH):
            return HighsBackend()
        return IpmBackend() if jax.default_backend() != "cpu" else _WhenCompiled()
    if backend == "highs":
        return HighsBackend()
    if backend == "ipm":
        return IpmBackend()
    if isinstance(backend, str):
        raise ValueError(f"backend: expected 'highs', 'ipm' or a backend object, got {backend!r}")
    return backend


def _gravity_excess(b: _Batch, bounds, nodes=None) -> list:
    """Per path (B,): (node, joint, limit) of the first node (of `nodes`, default all; in node-then-joint order)
    where gravity alone exceeds the path's torque limit, or None; computed for the whole batch at once."""
    n = len(b.valid)
    if b.dyn is None:
        return [None] * n
    lo, hi = (np.broadcast_to(v["torque"], (n, b.dq.shape[-1]))[:, None] for v in (bounds.lower, bounds.upper))
    g = b.dyn[2] if nodes is None else b.dyn[2][:, nodes]
    over = ((g > hi) | (g < lo)).reshape(n, -1)
    first = np.argmax(over, axis=1)
    out = [None] * n
    for i in np.flatnonzero(over.any(axis=1)):
        k, j = divmod(int(first[i]), g.shape[-1])
        out[i] = (k if nodes is None else nodes[k]), j, (hi if g[i, k, j] > 0 else lo)[i, 0, j]
    return out


def _status(sol: slp.Solution, note: str) -> tuple[Status, str]:
    if sol.converged:
        return Status.OK, f"converged: model gap {sol.gap:.1e} after {sol.iterations} {sol.counted}"
    if sol.lp_status == LPStatus.INFEASIBLE:
        return Status.INFEASIBLE, "no speed profile satisfies the limits along this path" + note
    if sol.lp_status == LPStatus.ERROR:
        return Status.SOLVER_ERROR, (f"the LP solver failed after {sol.iterations} {sol.counted}; best feasible "
                                     "iterate kept")
    return Status.MAX_ITER, f"iteration cap reached (gap {sol.gap:.1e}); best feasible iterate kept"


def _merge_repeated(w: np.ndarray, valid: np.ndarray):
    """Drops consecutive repeated waypoints (zero-length chords would give repeated knots); paths keep their
    geometry. Returns the paths grouped by their new waypoint count: {W': (indices, waypoints (n, W', dof))}."""
    groups = {}
    for i, path in enumerate(w):
        keep = np.concatenate([[True], np.any(np.diff(path, axis=0) != 0, axis=1)]) if valid[i] else np.ones(len(path), bool)
        merged = path[keep] if keep.sum() >= 2 else path[[0, -1]]  # all equal: a zero-length path
        groups.setdefault(len(merged), []).append((i, merged))
    return {n: (np.array([i for i, _ in g]), np.stack([m for _, m in g])) for n, g in groups.items()}


def _sample(waypoints, knots, n_grid, grid, bc_type, robot, merge) -> tuple[_Batch, bool]:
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
        s = _grid(n_grid, grid)
        k = _check_knots(knots, w.shape[1])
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
            # padded to a power of two with copies of its first path: few compiled shapes across batch sizes
            padded = np.concatenate([group, np.repeat(group[:1], (1 << (len(group) - 1).bit_length()) - len(group), 0)])
            kn, co, p = _sample_batch(jnp.asarray(padded), jnp.asarray(s), None if k is None else jnp.asarray(k),
                                      bc_type=bc_type)
            q[idx], dq[idx], ddq[idx] = (np.asarray(a)[:len(group)] for a in (p.q, p.dq, p.ddq))
            kn, co = np.asarray(kn)[:len(group)], np.asarray(co)[:len(group)]  # one transfer, not one per path
            for j, i in enumerate(idx):
                splines[i] = (kn[j], co[j])
    if robot is not None and q.shape[-1] != robot.dof:
        raise ValueError(f"the path has {q.shape[-1]} joints but the robot retimes {robot.dof} joints "
                         f"{list(robot.joint_names)}")
    dyn = None if robot is None else robot.coefficients(q, dq, ddq)
    return _Batch(s=s, q=q, dq=dq, ddq=ddq, valid=valid, dyn=dyn, coeffs=splines), single


def retime(waypoints, limits: Limits, knots=None, n_grid: int = 100, grid=None, boundary_jerk: bool = True,
           bc_type: str = "not-a-knot", *, robot=None, tol: float = 1e-9, max_iter: int = 100, backend=None,
           workers: int | None = None, dense_check: float | None = None, dense_tol: float = 1e-3,
           dense_rounds: int = 50, progress: bool = False, third_order: str = "slp",
           jerk_sides: str | None = None) -> RetimeResult:
    res = solve_batch(waypoints, limits, knots, n_grid, grid, boundary_jerk, bc_type, robot=robot, tol=tol,
                      max_iter=max_iter, backend=backend, workers=workers, merge_repeated=True,
                      dense_check=dense_check, dense_tol=dense_tol, dense_rounds=dense_rounds,
                      progress=progress, third_order=third_order, jerk_sides=jerk_sides)[0]
    return dataclasses.replace(res, **trajectory.position_fields(res))  # the robot's joint ranges (trajectory.py)


def solve_batch(waypoints, limits: Limits, knots=None, n_grid: int = 100, grid=None, boundary_jerk: bool = True,
                bc_type: str = "not-a-knot", *, robot=None, tol: float = 1e-9, max_iter: int = 100, backend=None,
                workers: int | None = None, duals: bool = False, merge_repeated: bool = False,
                dense_check: float | None = None, dense_tol: float = 1e-3, dense_rounds: int = 50,
                progress: bool = False, third_order: str = "slp", jerk_sides: str | None = None):
    """Time-optimal, rest-to-rest retiming of one path (W, dof) or a batch (B, W, dof) of paths.

    `waypoints` may also be a `SampledPath` (then `knots`, `n_grid`, `grid` and `bc_type` are not used).
    Limits: see `Limits`; with a `robot` (`jtotp.Robot`), torque and torque-rate limits apply too, and
    `limits.torque=None` takes the model's own torque limits (`robot.torque_source` says from where).
    The path is `scipy.interpolate.CubicSpline(knots, waypoints, bc_type, axis=0)` with chord-length knots by
    default (consecutive repeated waypoints are merged first); the grid is `n_grid` equal steps in s, or `grid`.
    With `boundary_jerk` the acceleration ramps from and to zero at the ends within the jerk limit.
    A node's acceleration (and torque) is two-valued: qdd_k^+ with the next segment's sddot u_k, qdd_k^- with
    u_{k-1}. `jerk_sides="forward"` limits the paper's discrete jerk, the change of qdd^+ over the mean step;
    "both" limits that of qdd^- too. The sampled trajectory's jerk mixes a node's jump with the next segment's
    change of acceleration, which "forward" leaves free: on COPP's protocol paths at 1000 intervals the samples'
    jerk reaches 2.95x the limit ("both": 1.55x, at +0.06% motion time; see the README). Default (None): "both"
    with `dense_check`, else "forward". `tol` is the relative model gap at which the SLP stops;
    `max_iter` caps the LPs per path; `workers` threads solve the paths' LPs in parallel (default: all cores).
    `backend`: "highs", "ipm", a backend object, or None: the IPM on an accelerator and for batches of
    `IPM_MIN_BATCH` paths or more on a CPU, else HiGHS (`tol` and `max_iter` are HiGHS's; the IPM has its own).

    `dense_check=rate_hz` makes the sampled trajectories (`res[i].sample(rate_hz)`) respect every limit to
    `dense_tol`: a path whose dense samples exceed a limit by more is re-solved with that limit's bounds shrunk
    at the nodes next to the excess, by the measured ratio, up to `dense_rounds` times (then MAX_ITER).
    `res.grid_duration` is the motion time before the repair (with the same `jerk_sides`), `res.dense_ratio` the
    final worst ratio.
    `progress` shows a progress bar (tqdm, on stderr when it is a terminal). `third_order` = "tangent" or
    "pseudo" replaces the method by a one-shot baseline of the paper's evaluation (see `slp.solve`).
    """
    if third_order not in slp.THIRD_ORDER:
        raise ValueError(f"third_order: expected one of {slp.THIRD_ORDER}, got {third_order!r}")
    if jerk_sides is None:
        jerk_sides = "forward" if dense_check is None else "both"
    if jerk_sides not in JERK_SIDES:
        raise ValueError(f"jerk_sides: expected one of {JERK_SIDES}, got {jerk_sides!r}")
    if dense_check is not None:
        if isinstance(waypoints, path_mod.SampledPath):
            raise ValueError("dense_check needs the spline: pass waypoints, not a SampledPath")
        if not dense_check > 0 or not dense_tol > 0 or int(dense_rounds) != dense_rounds or dense_rounds < 0:
            raise ValueError(f"dense_check (rate in Hz) and dense_tol must be positive and dense_rounds a "
                             f"non-negative integer, got {dense_check!r}, {dense_tol!r}, {dense_rounds!r}")
    if bc_type not in path_mod.BC_TYPES:
        raise ValueError(f"bc_type: expected one of {path_mod.BC_TYPES}, got {bc_type!r}")
    if robot is not None and limits is not None and isinstance(limits, Limits) and limits.torque is None:
        limits = limits.replace(torque=robot.limits.torque)
    # the limits are checked against the waypoints' shape before anything is sampled or compiled
    shape = np.shape(waypoints.dq if isinstance(waypoints, path_mod.SampledPath) else waypoints)
    if len(shape) == 3 and shape[0] == 0:
        raise ValueError(f"waypoints: the batch is empty (shape {shape}); pass at least one path")
    if len(shape) in (2, 3):
        bounds = normalise(limits, shape[-1], n_paths=shape[0] if len(shape) == 3 else 1)
        if not any(bounds.has(kind) for kind in ("velocity", "acceleration", "jerk")):
            raise ValueError("limits: at least one of velocity, acceleration or jerk must be given, "
                             "else the motion time is zero (the problem is unbounded)")
        if robot is None and (bounds.has("torque") or bounds.has("torque_rate")):
            raise ValueError("limits: torque and torque_rate limits need a robot (pass robot=jtotp.Robot...)")
    with jax.enable_x64(True):
        batch, single = _sample(waypoints, knots, n_grid, grid, bc_type, robot, merge_repeated)
    backend = _backend(backend, len(batch.valid), third_order)
    if getattr(backend, "batched", False) and third_order != "slp":
        raise ValueError(f"third_order={third_order!r} (a baseline) needs backend='highs'")
    dof = batch.dq.shape[-1]
    invalid_message = ("waypoints contain NaN or inf" if merge_repeated or knots is not None else
                       "waypoints contain NaN or inf, or repeated consecutive waypoints (merge them)")
    tau = _time_unit(batch, bounds)
    names = robot.joint_names if robot is not None else tuple(f"q{j}" for j in range(dof))
    moving = batch.valid & (np.max(np.abs(batch.dq), axis=(1, 2)) > 0)

    holding = _gravity_excess(batch, bounds, nodes=[0, len(batch.s) - 1])  # at the ends, where the path rests
    excesses = _gravity_excess(batch, bounds)

    def screen(i):
        """Path i's final (None, status, message) when there is nothing to solve, else None."""
        if not batch.valid[i]:
            return None, Status.INVALID_INPUT, invalid_message
        held = holding[i]
        if held:
            node, j, lim = held
            return None, Status.INFEASIBLE, (
                f"the robot cannot hold still at node {node} (s = {batch.s[node]:g}): gravity torque "
                f"{batch.dyn[2][i][node, j]:.4g} at joint {names[j]!r} exceeds its limit {lim:.4g}")
        if not moving[i]:
            return None, Status.OK, "the path has zero length"
        return None

    def build(items):
        """The problems of items (i,) or (i, derate), as one batched Problem."""
        derate = [item[1] if len(item) > 1 else {} for item in items]
        return _problems(batch, [item[0] for item in items], bounds, tau, boundary_jerk, derate, jerk_sides)

    def finish_one(i, p, sol):
        excess = excesses[i]
        note = "" if excess is None else (f"; gravity torque {batch.dyn[2][i][excess[0], excess[1]]:.4g} at joint "
                                          f"{names[excess[1]]!r}, node {excess[0]} exceeds its limit")
        status, message = _status(sol, note)
        if duals and status == Status.OK and sol.duals is None:  # never a silent zero gradient
            status, message = Status.SOLVER_ERROR, (f"{message}, but the solve for its KKT multipliers failed: no "
                                                    "gradient (the profile and motion time are valid)")
        return (p, sol), status, message

    def guarded(f):
        def run(*args):
            try:
                return f(*args)
            except Exception as e:  # one path's failure must not take the batch down
                return None, Status.SOLVER_ERROR, f"solver failure: {type(e).__name__}: {e}"
        return run

    def solve_one(i, derate=None):
        done = screen(i)
        if done is not None:
            return done
        p = build([(i, derate or {})]).take(0)
        return finish_one(i, p, slp.solve(p, backend, tol=tol, max_iter=max_iter, duals=duals,
                                          third_order=third_order))

    workers = workers or os.cpu_count() or 1
    pool = None
    try:
        def solve_all(items, desc="retime"):
            nonlocal backend, pool
            if isinstance(backend, _WhenCompiled):  # chosen once per call, on the first items (all paths)
                todo = [item for item in items if screen(item[0]) is None]
                backend = backend.choose(build(todo)) if todo else HighsBackend()
            if getattr(backend, "batched", False):  # every path's problem in one call of the backend
                return _solve_batched(items, guarded(screen), build, guarded(finish_one), backend, duals)
            if pool is None and workers > 1 and len(items) > 1:
                pool = concurrent.futures.ThreadPoolExecutor(workers)
            run = guarded(solve_one)
            outs = pool.map(lambda a: run(*a), items) if pool else (run(*a) for a in items)
            if progress:
                import tqdm

                outs = tqdm.tqdm(outs, total=len(items), desc=desc, unit="path", leave=False, disable=None)
            return list(outs)

        outs = solve_all([(i,) for i in range(len(batch.valid))])
        finish = lambda outs: dataclasses.replace(_assemble(batch, outs, tau, single), limits=limits, robot=robot,
                                                  **_spline_fields(batch, single))
        res = finish(outs)
        if dense_check is not None:
            outs, res = _dense_repair(res, outs, solve_all, finish, single, dense_check, dense_tol, dense_rounds)
    finally:
        if pool:
            pool.shutdown()
    multipliers = _multipliers(batch, outs, tau, family_names(limits, robot is not None, jerk_sides, boundary_jerk)) if duals else None
    return res, multipliers


retime.__doc__ = solve_batch.__doc__  # solve_batch is retime's work, with the duals for the sensitivity


def _solve_batched(items, screen, build, finish_one, backend, duals):
    """Solves the items' problems, built together, in one call of a batched backend (e.g. `IpmBackend`)."""
    outs = [screen(item[0]) for item in items]
    todo = [k for k, out in enumerate(outs) if out is None]
    if not todo:
        return outs
    try:
        problems = build([items[k] for k in todo])
        sols = backend.solve_batch(problems, duals=duals)
    except Exception as e:  # the batch's failure is each path's status, not an exception out of retime
        for k in todo:
            outs[k] = None, Status.SOLVER_ERROR, f"solver failure: {type(e).__name__}: {e}"
        return outs
    for j, (k, sol) in enumerate(zip(todo, sols)):
        outs[k] = finish_one(items[k][0], problems.take(j), sol)
    return outs


def _dense_repair(res, outs, solve_all, finish, single, rate_hz, tol, rounds):
    """Re-solves the paths whose dense samples exceed a limit by more than `tol`, with that limit's bounds shrunk
    at the nodes next to each excess by the measured ratio (cumulatively), until every dense ratio <= 1 + tol."""
    n = len(outs)
    item = (lambda r, i: r) if single else (lambda r, i: r[i])
    derate, hits = [{} for _ in range(n)], [{} for _ in range(n)]
    ratio, used = np.full(n, np.nan), np.zeros(n, dtype=np.int64)
    grid_duration = np.array(res.duration, dtype=np.float64, ndmin=1)
    pending = [i for i, o in enumerate(outs) if o[1] == Status.OK and o[0] is not None]
    for round_ in range(rounds + 1):
        redo = []
        for i in pending:
            nodes = trajectory.node_ratios(item(res, i), rate_hz)
            ratio[i] = max((float(v.max()) for v in nodes.values()), default=0.0)
            if ratio[i] <= 1 + tol:
                continue
            if round_ == rounds:
                outs[i] = (outs[i][0], Status.MAX_ITER, f"dense check: worst ratio {ratio[i]:.4f} after {rounds} "
                                                       "rounds of shrinking the limits; last profile kept")
                continue
            for kind, v in nodes.items():
                f, n_hit = derate[i].get(kind, np.ones_like(v)), hits[i].get(kind, np.zeros_like(v))
                over = v > 1 + tol
                # shrink by the excess; where a bound was shrunk before and still fails, by a growing power of it
                # (the excess there is partly caused by neighbouring rows, so the plain ratio converges slowly)
                derate[i][kind] = np.where(over, f / (v * (1 + tol)) ** (1 + n_hit), f)
                hits[i][kind] = n_hit + over
            redo.append(i)
        if not redo:
            break
        for i, out in zip(redo, solve_all([(i, derate[i]) for i in redo], f"dense check, round {round_ + 1}")):
            used[i] += 1
            if out[1] != Status.OK:
                out = (out[0], out[1], f"{out[2]} (after shrinking the limits for the dense check, round {used[i]})")
            outs[i] = out
        pending = [i for i in redo if outs[i][1] == Status.OK]
        res = finish(outs)
    for i, (solved, status, msg) in enumerate(outs):
        if status == Status.OK and np.isfinite(ratio[i]):
            cost = 100 * (float(np.atleast_1d(res.duration)[i]) / grid_duration[i] - 1) if grid_duration[i] > 0 else 0.0
            outs[i] = (solved, status, f"{msg}; dense check at {rate_hz:g} Hz: worst ratio {ratio[i]:.4f} after "
                                       f"{used[i]} re-solves, motion time +{cost:.2f}%")
    res = finish(outs)
    extra = dict(grid_duration=grid_duration, dense_ratio=ratio, dense_rounds=used)
    if single:
        extra = {k: v[0] for k, v in extra.items()}
    return outs, dataclasses.replace(res, **extra)


def _spline_fields(batch: _Batch, single: bool) -> dict:
    """Knots/coefficients per path; merged paths have fewer waypoints, so a batch keeps them as tuples."""
    if batch.coeffs is None:
        return {}
    knots, coeffs = tuple(c[0] for c in batch.coeffs), tuple(c[1] for c in batch.coeffs)
    return dict(knots=knots[0], coeffs=coeffs[0]) if single else dict(knots=knots, coeffs=coeffs)


def family_names(limits: Limits, robot: bool, jerk_sides: str, boundary_jerk: bool) -> tuple:
    """The constraint families (`constraints.families`) of the limits that are given (not None); the torque
    terms only with a robot. They name the multipliers that the sensitivity receives."""
    kinds = [k for k in KINDS if getattr(limits, k) is not None and (robot or k not in ("torque", "torque_rate"))]
    return constraints.families(kinds, jerk_sides, boundary_jerk)


def _multipliers(batch: _Batch, outs, tau, names) -> dict:
    """KKT multipliers in seconds, per family, (B, ...) arrays shaped as `constraints.multiplier_shapes`; zero
    for paths that are not OK (their gradient is then zero). A row written G <= 0 in scaled units equals
    tau^2 G in seconds and T = tau T', hence multiplier = tau^3 x scaled multiplier."""
    n1, dof = len(batch.s), batch.dq.shape[-1]
    out = {k: np.zeros((len(outs),) + f) for k, f in constraints.multiplier_shapes(names, n1, dof).items()}
    for i, (solved, status, _) in enumerate(outs):
        if solved is None or status != Status.OK:
            continue
        p, sol = solved
        f3 = tau[i] ** 3
        cap, *rows = constraints.active(p, sol.x)  # an inactive row's multiplier is 0 (not the solver's noise)
        out["cap"][i] = f3 * sol.duals.cap * cap
        for fam, mult, on in zip(p.second + p.third, sol.duals.second + sol.duals.third, rows[0] + rows[1]):
            out[fam.name][i][0][:, fam.joints] = f3 * mult[0] * on[0]
            out[fam.name][i][1][:, fam.joints] = f3 * mult[1] * on[1]
    return out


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


def _assemble(batch: _Batch, outs, tau, single) -> RetimeResult:
    """The result of every path, computed for all of them at once from their profiles x (in seconds)."""
    b, n1 = len(outs), len(batch.s)
    delta = np.diff(batch.s)
    x, iterations = np.zeros((b, n1)), np.zeros(b, dtype=np.int64)
    status = np.array([int(st) for _, st, _ in outs])
    gap = np.where(status == Status.OK, 0.0, np.nan)
    for i, (solved, _, _) in enumerate(outs):
        if solved is not None:
            sol = solved[1]
            x[i], iterations[i], gap[i] = sol.x / tau[i] ** 2, sol.iterations, sol.gap  # seconds: x' = x tau^2
    dt = timing.segment_times(x, delta)
    dt = np.where(np.isfinite(dt), dt, 0.0)
    quantities = {"path": constraints.Affine(batch.dq, batch.ddq, np.zeros_like(batch.dq))}
    names = ("acceleration", "jerk", "jerk_ramps")
    if batch.dyn is not None:
        m, c, g = batch.dyn
        quantities["torque"], names = constraints.Affine(m, c, g), names + ("torque",)
    vals = constraints.values(quantities, delta, x, names)
    qdd, jerk, torque = vals["acceleration"], vals["jerk"], vals.get("torque")
    jerk_start, jerk_end = vals["jerk_ramps"]
    t = np.concatenate([np.zeros((b, 1)), np.cumsum(dt, axis=1)], axis=1)
    t[:, -1] = dt.sum(axis=1)  # the duration itself (pairwise summation), not the running sum's rounding of it
    sdot = np.sqrt(x)
    fields = dict(duration=t[:, -1], status=status, iterations=iterations, gap=gap, x=x, sdot=sdot, t=t,
                  qd=batch.dq * sdot[..., None], qdd=qdd, jerk=jerk, jerk_start=jerk_start, jerk_end=jerk_end,
                  tau=torque)
    messages = tuple(msg for _, _, msg in outs)
    if single:
        fields = {k: None if v is None else np.asarray(v[0]) for k, v in fields.items()}
        fields["status"] = Status(int(fields["status"]))
        return RetimeResult(s=batch.s, q=batch.q[0], message=messages[0], **fields)
    return RetimeResult(s=batch.s, q=batch.q, message=messages, **fields)
