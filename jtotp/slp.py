"""The globalised sequential LP for one path (host side, numpy + an LP backend).

Variables: y = x_1..x_{N-1} (x_0 = x_N = 0 are fixed), epigraph times t_0..t_{N-1}, and with jerk limits the
linearised mean steps w_0..w_{N-2}. The model is

    min sum_k t_k   s.t.   t_k >= every tangent cut of dt_k collected so far       (dt_k convex: cuts stay valid)
                           acceleration rows (linear), x_k <= velocity/boundary caps  (exact)
                           w_k = tangent of h_k at the current iterate xbar           (re-linearised each step)
                           jerk_lower w_k <= qdd_{k+1} - qdd_k <= jerk_upper w_k       (fixed coefficients)

Because h_k is convex its tangent lies below it, so every LP solution satisfies the true jerk rows, and so does
every point between it and xbar (both lie in the same polytope). Each step does an exact line search on the
true time from the feasible iterate; the first step from the jerk-free optimum (infeasible) is taken whole.
It stops when the model gap (T(xbar) - LP value) / T(xbar) is below `tol`.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.optimize import brentq

from . import timing
from .backend import CSR, LPStatus


@dataclasses.dataclass(frozen=True)
class Problem:
    """One path's discretised problem in nondimensional units (numpy, float64).

    delta: (N,) grid steps; a_self, a_other: (N+1, dof) acceleration terms (see `rows.acceleration_terms`);
    x_cap: (N+1,) exact upper bounds on x (velocity, boundary ramps); acc_*/jerk_*: (dof,) bounds (+-inf: none).
    """

    delta: np.ndarray
    a_self: np.ndarray
    a_other: np.ndarray
    x_cap: np.ndarray
    acc_lower: np.ndarray
    acc_upper: np.ndarray
    jerk_lower: np.ndarray
    jerk_upper: np.ndarray
    jerk_coef: np.ndarray  # (N-1, 3, dof), see `rows.jerk_terms`

    @property
    def n(self) -> int:
        return len(self.delta)

    @property
    def jerk_joints(self) -> np.ndarray:
        return np.flatnonzero(np.isfinite(self.jerk_lower) | np.isfinite(self.jerk_upper))


@dataclasses.dataclass(frozen=True)
class Solution:
    x: np.ndarray  # (N+1,) with x_0 = x_N = 0
    lp_status: str  # LPStatus of the last LP
    converged: bool
    iterations: int
    gap: float


def accelerations(p: Problem, x: np.ndarray) -> np.ndarray:
    """qdd at the nodes (N+1, dof)."""
    other = np.concatenate([x[1:], x[-2:-1]])
    return p.a_self * x[:, None] + p.a_other * other[:, None]


def jerk_feasible(p: Problem, x: np.ndarray, rtol: float = 1e-9) -> bool:
    """Do the true (nonlinear) jerk rows hold at x?"""
    jj = p.jerk_joints
    if not len(jj) or p.n < 2:
        return True
    diff = np.diff(accelerations(p, x)[:-1, jj], axis=0)
    h = timing.mean_steps(timing.segment_times(x, p.delta))[:, None]
    scale = np.abs(p.jerk_upper[jj]) * h
    return bool(np.all(diff <= p.jerk_upper[jj] * h + rtol * scale)
                and np.all(diff >= p.jerk_lower[jj] * h - rtol * scale))


def _col(n: int) -> np.ndarray:
    """Column of y for node k = 0..N (-1 for the fixed end nodes)."""
    c = np.arange(-1, n, dtype=np.int64)
    c[-1] = -1
    return c


def _acceleration_rows(p: Problem, col: np.ndarray) -> CSR:
    joints = np.flatnonzero(np.isfinite(p.acc_lower) | np.isfinite(p.acc_upper))
    n = p.n
    nodes = np.arange(n + 1)
    other = np.concatenate([nodes[1:], [n - 1]])
    k, j = np.meshgrid(nodes, joints, indexing="ij")
    cols = np.stack([col[k], col[other[k]]], axis=-1).reshape(-1, 2)
    vals = np.stack([p.a_self[k, j], p.a_other[k, j]], axis=-1).reshape(-1, 2)
    vals = np.where(cols >= 0, vals, 0.0)
    keep = np.any(vals != 0, axis=1)
    return CSR.from_dense_band(np.broadcast_to(p.acc_lower[j], k.shape).reshape(-1)[keep],
                               np.broadcast_to(p.acc_upper[j], k.shape).reshape(-1)[keep],
                               np.where(vals != 0, cols, -1)[keep], vals[keep])


def _jerk_rows(p: Problem, col: np.ndarray, w0: int) -> CSR:
    """lower_j w_k <= (qdd_{k+1} - qdd_k)_j and (qdd_{k+1} - qdd_k)_j <= upper_j w_k, k = 0..N-2."""
    jj = p.jerk_joints
    coef = p.jerk_coef[:, :, jj]  # (N-1, 3, J)
    n = p.n
    k = np.arange(n - 1)
    xcols = np.stack([col[k], col[k + 1], col[k + 2]], axis=1)  # (N-1, 3)
    rows_c, rows_v, lo, hi = [], [], [], []
    for bound, is_upper in ((p.jerk_upper[jj], True), (p.jerk_lower[jj], False)):
        vals = np.concatenate([np.moveaxis(coef, 2, 1), np.broadcast_to(-bound, (n - 1, len(jj)))[:, :, None]],
                              axis=2)  # (N-1, J, 4)
        cols = np.concatenate([np.broadcast_to(xcols[:, None, :], (n - 1, len(jj), 3)),
                               np.broadcast_to((w0 + k)[:, None, None], (n - 1, len(jj), 1))], axis=2)
        rows_c.append(np.where(vals != 0, cols, -1).reshape(-1, 4))
        rows_v.append(vals.reshape(-1, 4))
        size = (n - 1) * len(jj)
        lo.append(np.full(size, -np.inf if is_upper else 0.0))
        hi.append(np.full(size, 0.0 if is_upper else np.inf))
    cols = np.concatenate(rows_c)
    return CSR.from_dense_band(np.concatenate(lo), np.concatenate(hi), np.where(cols >= 0, cols, -1),
                               np.concatenate(rows_v))


def _cut(p: Problem, xhat: np.ndarray):
    """Tangent of dt_k at xhat: dt_k(x) >= rhs_k + lead_k x_k + trail_k x_{k+1}; rhs = -inf where undefined."""
    dt = timing.segment_times(xhat, p.delta)
    lead, trail = timing.segment_time_partials(xhat, p.delta)
    interior = xhat[1:-1] > 0
    ok = np.isfinite(dt) & np.concatenate([[True], interior]) & np.concatenate([interior, [True]])
    rhs = np.where(ok, dt - lead * xhat[:-1] - trail * xhat[1:], -np.inf)
    return rhs, lead, trail


def _cut_rows(cut, col: np.ndarray, t0: int) -> CSR:
    """t_k - lead_k x_k - trail_k x_{k+1} >= rhs_k, for the finite cuts."""
    rhs, lead, trail = cut
    n = len(rhs)
    k = np.arange(n)
    ok = np.isfinite(rhs)
    cols = np.stack([t0 + k, col[k], col[k + 1]], axis=1)
    vals = np.stack([np.ones(n), -lead, -trail], axis=1)
    cols = np.where(vals != 0, cols, -1)
    return CSR.from_dense_band(rhs[ok], np.full(ok.sum(), np.inf), cols[ok], vals[ok])


def _line_search(p: Problem, xbar: np.ndarray, xlp: np.ndarray) -> np.ndarray:
    """argmin over the segment [xbar, xlp] of the true time (convex along it)."""
    d = xlp - xbar

    def slope(a):
        lead, trail = timing.segment_time_partials(xbar + a * d, p.delta)
        g = np.concatenate([lead, [0.0]]) + np.concatenate([[0.0], trail])
        return float(g @ d)

    hi = 1.0
    while hi > 1e-12 and not np.isfinite(timing.total_time(xbar + hi * d, p.delta)):
        hi *= 0.5  # the LP point may rest at an interior node; stay where the time is finite
    s_lo, s_hi = slope(0.0), slope(hi)
    if s_hi <= 0:
        a = hi
    elif s_lo >= 0:
        a = 0.0
    else:
        a = brentq(slope, 0.0, hi, xtol=1e-14, rtol=1e-12)
    return xbar + a * d


def _uniform_point(p: Problem) -> np.ndarray:
    """A strictly positive feasible profile: x = c on the interior nodes, c as large as the linear rows allow."""
    x = np.concatenate([[0.0], np.ones(p.n - 1), [0.0]])
    qdd = accelerations(p, x)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(qdd > 0, p.acc_upper / qdd, np.where(qdd < 0, p.acc_lower / qdd, np.inf))
    c = min(float(np.min(ratio)), float(np.min(p.x_cap[1:-1])))
    return x * c


def _scaled_into_jerk_rows(p: Problem, x: np.ndarray) -> np.ndarray:
    """x scaled down by the largest factor that satisfies the true jerk rows (they scale like lambda^(3/2))."""
    jj = p.jerk_joints
    diff = np.diff(accelerations(p, x)[:-1, jj], axis=0)
    h = timing.mean_steps(timing.segment_times(x, p.delta))[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(diff > 0, p.jerk_upper[jj] * h / diff, np.where(diff < 0, p.jerk_lower[jj] * h / diff, np.inf))
    lam = min(1.0, float(np.min(ratio)) ** (2.0 / 3.0)) * (1 - 1e-12)
    return x * lam


def solve(p: Problem, backend, *, tol: float = 1e-9, max_iter: int = 100) -> Solution:
    """Runs the SLP on one path; returns the last feasible iterate (the best one found)."""
    n = p.n
    col = _col(n)
    ny = n - 1
    # The largest profile (a lattice maximum when the rows allow one) is the first linearisation point.
    weight = 0.5 * (p.delta[:-1] + p.delta[1:])
    lp = backend.model(np.concatenate([-weight, np.zeros(n)]), np.zeros(ny + n),
                       np.concatenate([p.x_cap[1:-1], np.full(n, np.inf)]), _acceleration_rows(p, col))
    status = lp.solve()
    if status != LPStatus.OPTIMAL:
        return Solution(np.zeros(n + 1), status, False, 1, np.inf)
    xbar = np.concatenate([[0.0], lp.primal()[:ny], [0.0]])
    if np.any(xbar[1:-1] <= 0):
        # a vertex at rest inside the path has no finite tangent of dt there: move into the interior
        xbar = 0.5 * (xbar + _uniform_point(p))
    lp.change_costs(np.arange(ny + n), np.concatenate([np.zeros(ny), np.ones(n)]))
    loop = _Loop(p, lp, col, tol, max_iter)
    loop.add_cut(xbar)
    xbar, ok = loop.run(xbar, feasible=True)  # the jerk-free optimum
    if ok and len(p.jerk_joints) and n >= 2:
        link = _add_jerk(lp, p, col, ny + n)
        xbar, ok = loop.run(xbar, feasible=jerk_feasible(p, xbar), link=link)
        if not loop.feasible:
            xbar = _scaled_into_jerk_rows(p, xbar)
    return Solution(xbar, loop.status, ok, loop.iterations, loop.gap)


class _Loop:
    """LP step + line search + cuts, until the model gap closes or the iteration budget is spent."""

    def __init__(self, p, lp, col, tol, max_iter):
        self.p, self.lp, self.col, self.tol, self.max_iter = p, lp, col, tol, max_iter
        self.iterations, self.status, self.gap, self.feasible = 1, LPStatus.OPTIMAL, np.inf, True
        self.cuts = []

    def add_cut(self, xhat):
        cut = _cut(self.p, xhat)
        self.cuts.append(cut)
        self.lp.add_rows(_cut_rows(cut, self.col, self.p.n - 1))

    def model(self, x):
        """The cut model of T at x, evaluated exactly (the LP objective carries the solver's row tolerances)."""
        rhs, lead, trail = (np.stack(c) for c in zip(*self.cuts))
        return float(np.sum(np.max(rhs + lead * x[:-1] + trail * x[1:], axis=0)))

    def run(self, xbar, feasible, link=None):
        p, lp, ny = self.p, self.lp, self.p.n - 1
        self.feasible = feasible
        while self.iterations < self.max_iter:
            if link is not None:
                _relinearise(lp, p, xbar, link)
            self.iterations += 1
            self.status = lp.solve()
            if self.status != LPStatus.OPTIMAL:
                return xbar, False
            xlp = np.concatenate([[0.0], np.maximum(lp.primal()[:ny], 0.0), [0.0]])
            model = self.model(xlp)
            xbar = _line_search(p, xbar, xlp) if self.feasible else xlp
            self.feasible = True
            t_bar = timing.total_time(xbar, p.delta)
            self.gap = (t_bar - model) / t_bar
            self.add_cut(xlp)
            self.add_cut(xbar)
            if self.gap <= self.tol:
                return xbar, True
        return xbar, False


def _add_jerk(lp, p: Problem, col: np.ndarray, w0: int):
    """Adds the w columns, the linking rows (coefficients set by `_relinearise`) and the fixed jerk rows."""
    n = p.n
    lp.add_cols(np.zeros(n - 1), np.zeros(n - 1), np.full(n - 1, np.inf))
    k = np.arange(n - 1)
    xcols = np.stack([col[k], col[k + 1], col[k + 2]], axis=1)
    # placeholder coefficients (1.0) fix the sparsity pattern; _relinearise overwrites them in place
    cols = np.concatenate([(w0 + k)[:, None], xcols], axis=1)
    vals = np.concatenate([np.ones((n - 1, 1)), np.where(xcols >= 0, 1.0, 0.0)], axis=1)
    rows = lp.add_rows(CSR.from_dense_band(np.zeros(n - 1), np.zeros(n - 1), np.where(vals != 0, cols, -1), vals))
    lp.add_rows(_jerk_rows(p, col, w0))
    return rows, xcols


def _relinearise(lp, p: Problem, xbar: np.ndarray, link) -> None:
    """w_k - grad h_k(xbar) . x = h_k(xbar) - grad h_k(xbar) . xbar (the tangent plane of h_k at xbar)."""
    rows, xcols = link
    dt = timing.segment_times(xbar, p.delta)
    lead, trail = timing.segment_time_partials(xbar, p.delta)
    grad = timing.mean_step_partials(lead, trail)  # (N-1, 3)
    k = np.arange(p.n - 1)
    xs = np.stack([xbar[k], xbar[k + 1], xbar[k + 2]], axis=1)
    const = timing.mean_steps(dt) - np.sum(grad * xs, axis=1)
    mask = xcols >= 0
    lp.change_coefficients(np.broadcast_to(rows[:, None], xcols.shape)[mask], xcols[mask], -grad[mask])
    lp.change_row_bounds(rows, const, const)
