"""The globalised sequential LP for one path (host side, numpy + an LP backend).

Variables: y = x_1..x_{N-1} (x_0 = x_N = 0 are fixed), epigraph times t_0..t_{N-1}, and with third-order limits
the linearised mean steps w_0..w_{N-2}. The model is

    min sum_k t_k   s.t.   t_k >= every tangent cut of dt_k collected so far       (dt_k convex: cuts stay valid)
                           second-order rows (acceleration, torque): linear in (x_k, x_{k+1})
                           x_k <= velocity / boundary-ramp caps                     (exact)
                           w_k = tangent of h_k at the current iterate xbar        (re-linearised each step)
                           lower w_k <= coef_k . x + offset_k <= upper w_k          (jerk, torque rate; fixed)
                           torque rows with a term a sqrt(x_k) (damping, a torque-speed slope): each side a
                           row of its own, linearised at xbar (`Second.linear`)    (re-linearised each step)

Because h_k is convex its tangent lies below it, so every LP solution satisfies the true third-order rows, and
so does every point between it and xbar (both lie in the same polytope). The same holds for the torque rows' sqrt
terms: a concave one is replaced by its tangent at xbar, above it and exact at xbar, a convex one by a fixed chord
(`constraints.Second`), so the linearised rows are a polytope inside the true rows that holds xbar. The first
LP's tangents are taken at min(cap, 1) (x is of order one), and where that LP is empty at points 64 times lower
in turn, down to X_MIN, where they are exact at the slowest profile. Each step does an exact line search on
the true time from the feasible iterate; the first step from the jerk-free optimum is taken whole when that
optimum violates the third-order rows. When that LP is empty (third-order rows with offsets, e.g. torque rate
under gravity), the loop restarts from the jerk-free optimum scaled down until it satisfies the true rows.
It stops when the model gap (T(xbar) - model) / T(xbar) is below `tol` (the jerk-free phase before third-order
rows at JERK_FREE_GAP unless duals are asked for: its end is only the start of the next phase), or at a
deadline (`time.monotonic()` seconds), where it keeps its last iterate, feasible like every one of them
(`Solution.timed_out`). Where no scale of the jerk-free optimum keeps a moving end's state, the third-order
phase starts from an elastic search instead (`_restore`).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from scipy.optimize import brentq

from . import timing
from .backend import CSR, LPStatus
from .constraints import FAMILIES, ROW_NODE, Problem, Second, Third

# Interior nodes never rest: x_k >= X_MIN (nondimensional units, where x is of order one). At x_k = 0 the tangents
# of dt and h are vertical, so an iterate at rest inside the path could not be linearised conservatively.
X_MIN = 1e-9
# The jerk-free phase's model gap when third-order rows follow (the IPM's jerk-free subproblem: its accuracy).
# Its optimum only starts the third-order phase, which converges to `tol` from any feasible start and keeps the
# cuts collected: at 1e-4 instead of tol, 32 bundled-robot paths (jerk 1000) took 9.1 LPs each instead of 11.6
# (1e-2: 10.3; the third-order phase then does the work, with more rows), the IPM 43.8 Newton steps instead of
# 45.4 (256 paths); motion times within 6e-10 of the former.
JERK_FREE_GAP = 1e-4
# A new tangent cut of dt_k is added only where the model is below dt_k by more than this share of the stopping
# gap (relative to dt_k): the later LPs of a path carried 200 new rows each, most of them where the model was
# exact already, and HiGHS's time per warm LP grows with its rows.
CUT_SKIP = 0.1
# Where no second-order row bounds x (a jerk or torque-rate limit alone), the jerk-free LP is unbounded. It only
# starts the third-order phase, whose tangent rows bound x: it is solved with x <= OPEN_CAP there (nondimensional
# units, 30 times the speed that the limits suggest), a start that the third-order phase scales into its rows.
OPEN_CAP = 1e3


@dataclasses.dataclass(frozen=True)
class Solution:
    x: np.ndarray  # (N+1,) with x_0 = x_N = 0
    lp_status: str  # LPStatus of the last LP
    converged: bool
    iterations: int
    gap: float
    feasible: bool  # x satisfies every true row
    duals: "Duals | None" = None
    counted: str = "LPs"  # what `iterations` counts ("Newton steps" for the interior-point backend)
    timed_out: bool = False  # stopped at the deadline before converging (x is its best feasible iterate)
    culprit: tuple | None = None  # infeasible: `worst_row` at the slowest profile tried
    culprit_where: str | None = None  # where the culprit was found, if not at the slowest motion
    message: str | None = None  # a solver failure's own words (`result.status_of`)


@dataclasses.dataclass(frozen=True)
class Duals:
    """KKT multipliers (>= 0) at x, in the problem's units, for constraints written G(x) <= 0:
    cap (N+1,) for x_k - cap_k; per family (matching Problem.second / Problem.third) an (upper, lower) pair of
    (rows, J) arrays for value - upper and lower - value (third order: value - upper h, lower h - value); floor
    (N+1,) for floor_k - x_k (next to a moving end, `Problem.x_floor`; zeros elsewhere and at rest)."""

    cap: np.ndarray
    second: tuple
    third: tuple
    floor: np.ndarray | None = None


def _scale(lower, upper):
    """Each row's scale: its largest finite |bound| (a side at +-inf is no row)."""
    finite = lambda b: np.where(np.isfinite(b), np.abs(b), 0.0)
    return np.maximum(np.maximum(finite(lower), finite(upper)), 1e-300)


def _violation(lower, value, upper):
    """The largest (value - bound) / |bound| over the rows (`_scale`); value: the rows' (upper, lower) values."""
    return np.max(np.maximum(value[0] - upper, lower - value[1]) / _scale(lower, upper), initial=-np.inf)


def feasible(p: Problem, x: np.ndarray, rtol: float = 1e-9, third: bool = True) -> bool:
    """Do the true (nonlinear) rows hold at x, to `rtol` relative to each row's bound? (Never at a profile that is
    not finite: its rows' values are NaN, which no comparison flags.)"""
    if not np.all(np.isfinite(x)) or np.any(x > p.x_cap * (1 + rtol)) or np.any(x < _floor(p) * (1 - rtol)):
        return False
    for f in p.second:
        if _violation(f.lower, f.sides(x), f.upper) > rtol:
            return False
    if third and p.third:
        h = timing.mean_steps(timing.segment_times(x, p.delta))[:, None]
        for f in p.third:
            lo, hi = f.lower * h, f.upper * h
            if _violation(lo, (f.values(x),) * 2, hi) > rtol:
                return False
    return True


def worst_row(p: Problem, x: np.ndarray):
    """(family name, node, column) of the row of p most violated at the profile x (N+1,), or where none is, the
    tightest, by (value - bound) / |bound| (a step row k: its centre, node k + 1; a cap: ("cap", node, None); a
    floor next to a moving end: ("floor", node, None))."""
    with np.errstate(invalid="ignore", divide="ignore"):
        over = np.where(np.isfinite(p.x_cap), (x - p.x_cap) / np.maximum(p.x_cap, 1e-300), -np.inf)
        under = np.where(_floor(p) > 0, (_floor(p) - x) / np.maximum(_floor(p), 1e-300), -np.inf)
    worst = float(np.max(over))
    where = ("cap", int(np.argmax(over)), None) if worst > -np.inf else None
    if np.max(under) > worst:
        worst, where = float(np.max(under)), ("floor", int(np.argmax(under)), None)
    h = timing.mean_steps(timing.segment_times(x, p.delta))[:, None] if p.third else None
    for f in p.second + p.third:
        shift = ROW_NODE[FAMILIES[f.name][2]]
        lo, hi = (f.lower, f.upper) if isinstance(f, Second) else (f.lower * h, f.upper * h)
        up, down = f.sides(x) if isinstance(f, Second) else (f.values(x),) * 2
        with np.errstate(invalid="ignore", divide="ignore"):
            v = np.maximum(up - hi, lo - down) / _scale(lo, hi)
        v = np.where(np.isnan(v) | (np.abs(v) == np.inf), -np.inf, v)
        if v.size and np.max(v) > worst:
            k, j = np.unravel_index(np.argmax(v), v.shape)
            worst, where = float(v[k, j]), (f.name, int(k) + shift, int(f.joints[j]))
    return where


def slowest(p: Problem) -> np.ndarray:
    """The slowest profile the solver allows: x_k = min(X_MIN, cap_k / 2) inside (at least the floor), the ends'
    states at the ends."""
    return _with_ends(p, _x_min(p))


def _floor(p: Problem) -> np.ndarray:
    """The lower bounds of x (N+1,): 0, or next to a moving end the ramp's (`Problem.x_floor`)."""
    return np.zeros_like(p.x_cap) if p.x_floor is None else p.x_floor


def _x_min(p: Problem) -> np.ndarray:
    """The interior's smallest x in the LPs (N-1,): min(X_MIN, cap / 2) (a profile at rest inside the path has no
    finite time), raised to the floor."""
    return np.maximum(np.minimum(X_MIN, 0.5 * p.x_cap[1:-1]), _floor(p)[1:-1])


def _with_ends(p: Problem, inner: np.ndarray) -> np.ndarray:
    """A profile (N+1,) of the interior values `inner` (N-1,) and p's fixed end states (rest: 0)."""
    x0, xn = (0.0, 0.0) if p.ends is None else p.ends
    return np.concatenate([[x0], inner, [xn]])


def _col(n: int) -> np.ndarray:
    """Column of y for node k = 0..N (-1 for the fixed end nodes)."""
    c = np.arange(-1, n, dtype=np.int64)
    c[-1] = -1
    return c


def _second_band(f: Second, col: np.ndarray, ends=None):
    """A root-free family's rows, flattened (N+1, J): lower, upper, columns and values (M, 2) (0 at a fixed
    node). Fixed end states `ends` (x_0, x_N) move their terms into the bounds."""
    n = len(col) - 1
    if ends is not None:
        fixed = f.values(np.concatenate([[ends[0]], np.zeros(n - 1), [ends[1]]]))
        f = Second(f.self_, f.other, f.lower - fixed, f.upper - fixed, f.joints, f.name)
    nodes = np.arange(n + 1)
    other = np.concatenate([nodes[1:], [n - 1]])
    cols = np.broadcast_to(np.stack([col, col[other]], axis=-1)[:, None, :], f.self_.shape + (2,)).reshape(-1, 2)
    vals = np.stack([f.self_, f.other], axis=-1).reshape(-1, 2)
    return f.lower.reshape(-1), f.upper.reshape(-1), cols, np.where(cols >= 0, vals, 0.0)


def _second_rows(f: Second, col: np.ndarray, ends=None, structural: bool = False) -> tuple[CSR, np.ndarray]:
    """The family's rows (rows with no free variable or no finite bound are left out: with `structural`, rows
    whose free variables all have zero coefficients stay, for rows re-linearised in place) and, for each LP row,
    its position in the flattened (N+1, J) array of the family."""
    lower, upper, cols, vals = _second_band(f, col, ends)
    entries = cols >= 0 if structural else vals != 0
    keep = np.any(entries, axis=1) & (np.isfinite(lower) | np.isfinite(upper))
    return (CSR.from_dense_band(lower[keep], upper[keep], np.where(entries, cols, -1)[keep], vals[keep]),
            np.flatnonzero(keep))


class _Roots:
    """The second-order families with sqrt terms (`Second.root`), each side (upper, lower) as LP rows of its own,
    linearised at an iterate by `Second.linear` and re-linearised in place. floor (N+1,): the smallest x of each
    node (X_MIN or half the cap inside, 0 at the fixed ends)."""

    def __init__(self, p: Problem, col: np.ndarray, floor: np.ndarray):
        self.p, self.col, self.floor = p, col, floor
        self.families = [i for i, f in enumerate(p.second) if f.root is not None]
        self.rows = {}  # family index -> (LP rows, positions) of each side, once added

    def __bool__(self):
        return bool(self.families)

    def halves(self, i: int, xbar: np.ndarray):
        return self.p.second[i].linear(xbar, self.floor)

    def update(self, lp, xbar: np.ndarray) -> None:
        for i in self.families:
            at = self.p.second[i].at  # only the root node's coefficient changes
            for half, (rows, pos) in zip(self.halves(i, xbar), self.rows[i]):
                lower, upper, cols, vals = (v[pos] for v in _second_band(half, self.col, self.p.ends))
                free = cols[:, at] >= 0
                lp.change_coefficients(rows[free], cols[free, at], vals[free, at])
                lp.change_row_bounds(rows, lower, upper)


def _third_rows(f: Third, col: np.ndarray, w0: int, fixed: np.ndarray) -> CSR:
    """coef . x - upper w_k <= -offset_k and coef . x - lower w_k >= -offset_k (fixed end states `fixed` (N+1,)
    moved into the offsets)."""
    m, _, J = f.coef.shape
    if fixed[0] or fixed[-1]:
        f = Third(f.coef, f.offset + _fixed_part(col, np.moveaxis(f.coef, -1, 0), fixed).T, f.lower, f.upper)
    k = np.arange(m)
    xcols = np.stack([col[k], col[k + 1], col[k + 2]], axis=1)  # (N-1, 3)
    cols = np.concatenate([np.broadcast_to(xcols[:, None, :], (m, J, 3)),
                           np.broadcast_to((w0 + k)[:, None, None], (m, J, 1))], axis=2).reshape(-1, 4)
    blocks = []
    for bound, upper_side in ((f.upper, True), (f.lower, False)):
        # a side without a limit (+-inf) is a free row: an infinite coefficient of w would reach HiGHS, which then
        # ignored the row's other side too (a one-sided jerk limit (-inf, j) was exceeded up to 4.6x)
        bound = np.broadcast_to(bound, (m, J))
        finite = np.isfinite(bound)
        vals = np.concatenate([np.moveaxis(f.coef, 2, 1), np.where(finite, -bound, 0.0)[:, :, None]], axis=2)
        vals = np.where(cols.reshape(m, J, 4) >= 0, vals, 0.0).reshape(-1, 4)
        rhs = np.where(finite.reshape(-1), -f.offset.reshape(-1), np.inf if upper_side else -np.inf)
        lo, hi = (np.full_like(rhs, -np.inf), rhs) if upper_side else (rhs, np.full_like(rhs, np.inf))
        blocks.append((lo, hi, np.where(vals != 0, cols, -1), vals))
    return CSR.from_dense_band(*(np.concatenate([b[i] for b in blocks]) for i in range(4)))


def _cut(p: Problem, xhat: np.ndarray):
    """Tangent of dt_k at xhat: dt_k(x) >= rhs_k + lead_k x_k + trail_k x_{k+1}; rhs = -inf where undefined."""
    dt = timing.segment_times(xhat, p.delta)
    lead, trail = timing.segment_time_partials(xhat, p.delta)
    interior = xhat[1:-1] > 0
    ok = np.isfinite(dt) & np.concatenate([[True], interior]) & np.concatenate([interior, [True]])
    rhs = np.where(ok, dt - lead * xhat[:-1] - trail * xhat[1:], -np.inf)
    return rhs, lead, trail


def _fixed_part(col: np.ndarray, coef, fixed: np.ndarray):
    """sum of coef times the fixed end states (`fixed` (N+1,), 0 inside) over a row's columns that are fixed
    (col -1): what moves into the row's bounds. coef (..., rows, 3 or 2) over nodes (k, k+1[, k+2])."""
    k = np.arange(coef.shape[-2])
    nodes = np.stack([k + i for i in range(coef.shape[-1])], axis=-1)
    free = col[nodes] >= 0
    value = np.where(free | (fixed[nodes] == 0), 0.0, coef * fixed[nodes])  # 0 * inf stays out
    return np.sum(value, axis=-1)


def _cut_rows(cut, col: np.ndarray, t0: int, fixed: np.ndarray) -> CSR:
    """t_k - lead_k x_k - trail_k x_{k+1} >= rhs_k + (the fixed ends' terms), for the finite cuts."""
    rhs, lead, trail = cut
    n = len(rhs)
    k = np.arange(n)
    ok = np.isfinite(rhs)
    if fixed[0] or fixed[-1]:  # (at rest nothing moves: the common case, kept cheap)
        rhs = rhs + _fixed_part(col, np.stack([lead, trail], axis=1), fixed)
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


def _scaled_feasible(p: Problem, x: np.ndarray, third: bool = True):
    """x with its interior scaled by the largest lambda in (0, 1] that satisfies the true rows (the end states
    kept), or None. Rows without offsets scale like lambda^p; with offsets (or moving ends) the feasible lambdas
    need not be an interval, so search down, then refine."""
    if feasible(p, x, 0.0, third):
        return x
    inside = lambda lam: _with_ends(p, np.maximum(lam * x[1:-1], _floor(p)[1:-1]))  # the end states stay
    lam = 1.0
    while lam > 1e-12:
        lam *= 0.7
        if feasible(p, inside(lam), 0.0, third):
            lo, hi = lam, lam / 0.7
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if feasible(p, inside(mid), 0.0, third) else (lo, mid)
            return inside(lo)
    return None


def _uniform_point(p: Problem, near: np.ndarray):
    """A strictly positive profile satisfying the second-order rows (x = c on the interior nodes), or None; c is
    searched down from the smallest cap, or where every cap is infinite (no velocity limit) from the largest
    finite x of the profile `near` (at least 1, nondimensional)."""
    caps, inner = p.x_cap[1:-1], near[1:-1]
    level = np.min(caps) if np.any(np.isfinite(caps)) else np.max(inner[np.isfinite(inner)], initial=1.0)
    return _scaled_feasible(p, _with_ends(p, np.full(p.n - 1, level)), third=False)


THIRD_ORDER = ("slp", "tangent", "pseudo")


def solve(p: Problem, backend, *, tol: float = 1e-9, max_iter: int = 100, duals: bool = False,
          third_order: str = "slp", deadline: float | None = None) -> Solution:
    """Runs the SLP on one path; returns the last feasible iterate (the best one found), and with `duals` the
    KKT multipliers of a converged solution (see `_duals`). Past `deadline` (`time.monotonic()` seconds) no new
    step starts: after the first LP (which gives the first feasible iterate) the loop stops where it is.

    `third_order` picks how the third-order rows are handled: "slp" (re-linearised at every iterate: the
    method), or two one-shot baselines from the paper's evaluation, each solved to optimality as a convex problem:
    "tangent" (the tangent plane of h at the jerk-free optimum x0, i.e. a single SLP linearisation) and
    "pseudo" (h held at its value at x0, conservative only with x <= x0, which is added; the pseudo-jerk method
    of Zhang, Li and Gao 2013 adapted to jerk)."""
    n = p.n
    col = _col(n)
    ny = n - 1
    x_min = _x_min(p)
    roots = _Roots(p, col, np.concatenate([[0.0], x_min, [0.0]]))
    x_lin = _with_ends(p, np.maximum(np.minimum(p.x_cap[1:-1], 1.0), x_min))  # the first LP's tangent points
    parts = [[_second_rows(h, col, p.ends, structural=True) for h in roots.halves(i, x_lin)] if f.root is not None
             else [_second_rows(f, col, p.ends)] for i, f in enumerate(p.second)]
    flat = [part for family in parts for part in family]
    rows = CSR.concat([b[0] for b in flat]) if flat else CSR.empty()
    second_map = _second_map(parts)
    roots.rows = {i: second_map[i] for i in roots.families}
    # The largest profile (a lattice maximum when the rows allow one) is the first linearisation point.
    weight = 0.5 * (p.delta[:-1] + p.delta[1:])
    lp = backend.model(np.concatenate([-weight, np.zeros(n)]), np.concatenate([x_min, np.zeros(n)]),
                       np.concatenate([p.x_cap[1:-1], np.full(n, np.inf)]), rows)
    status = lp.solve()
    open_ = p.third and not np.all(np.isfinite(p.x_cap[1:-1])) and status == LPStatus.ERROR
    if open_:  # unbounded without the third-order rows: bounded for the jerk-free phase only (OPEN_CAP)
        lp.change_col_bounds(np.arange(ny), x_min, np.minimum(p.x_cap[1:-1], OPEN_CAP))
        status = lp.solve()
    while roots and status == LPStatus.INFEASIBLE and np.any(x_lin[1:-1] > x_min):
        # the tangents' intercepts may leave no room at all: take them lower (at x_min they hold x = x_min)
        x_lin = _with_ends(p, np.maximum(x_lin[1:-1] / 64, x_min))
        roots.update(lp, x_lin)
        status = lp.solve()
    if status != LPStatus.OPTIMAL:
        culprit = worst_row(p, slowest(p)) if status == LPStatus.INFEASIBLE else None
        return Solution(np.zeros(n + 1), status, False, 1, np.inf, False, culprit=culprit)
    xbar = _with_ends(p, np.clip(lp.primal()[:ny], x_min, p.x_cap[1:-1]))
    if np.any(xbar[1:-1] <= 2 * x_min):
        # a vertex at rest inside the path has no finite tangent of dt there: move into the interior (sqrt terms
        # make the true rows' set non-convex: the midpoint only where it satisfies them)
        inner = _uniform_point(p, xbar)
        if inner is not None:
            mid = 0.5 * (xbar + inner)
            xbar = mid if not roots or feasible(p, mid, 0.0, third=False) else inner
    lp.change_costs(np.arange(ny + n), np.concatenate([np.zeros(ny), np.ones(n)]))
    loop = _Loop(p, lp, col, tol, max_iter, x_min, deadline, roots)
    loop.add_cut(xbar)
    # the jerk-free optimum only starts the third-order phase, which converges to tol; with duals (a gradient)
    # the path to the optimum is kept as it was: the multipliers depend on it where the optimum is degenerate
    early = p.third and n >= 2 and third_order == "slp" and not duals
    xbar, ok = loop.run(xbar, feasible=True, gap=max(tol, JERK_FREE_GAP) if early else tol)
    if not (ok and p.third and n >= 2):
        mult = _duals(lp, p, xbar, second_map, None, None, roots) if (duals and ok) else None
        if p.third and not ok:  # stopped before the third-order phase: return a profile that satisfies them
            scaled = _scaled_feasible(p, xbar)
            if scaled is None:  # a moving end's state, or rows with offsets that no scale meets
                words = "time limit reached" if loop.timed_out else "iteration cap reached"
                return Solution(np.zeros(n + 1), loop.status, False, loop.iterations, np.inf, False,
                                timed_out=loop.timed_out, message=(
                                    f"{words} after {loop.iterations} LPs, before the third-order phase; no scale "
                                    "of the jerk-free iterate satisfies the third-order rows (with the end states "
                                    "kept); no profile kept"))
            xbar = scaled
        return Solution(xbar, loop.status, ok, loop.iterations, loop.gap, True, mult, timed_out=loop.timed_out)
    if open_:
        lp.change_col_bounds(np.arange(ny), x_min, p.x_cap[1:-1])
    link, third_rows = _add_third(lp, p, col, ny + n)
    start_ok = feasible(p, xbar)
    if third_order != "slp":
        _relinearise(lp, p, xbar, link, fixed=third_order == "pseudo")
        if third_order == "pseudo":
            lp.change_col_bounds(np.arange(ny), x_min, np.maximum(xbar[1:-1], x_min))
        link = None  # the rows stay as they are: a convex problem that the cut loop solves exactly
    x_third, ok = loop.run(xbar, feasible=start_ok, link=link)
    if loop.status == LPStatus.INFEASIBLE and not start_ok:
        # The LP linearised at the infeasible start is empty: restart from a truly feasible scaled-down profile.
        restart = _scaled_feasible(p, xbar)
        if restart is None and p.ends is not None and link is not None:
            # no scale of it keeps a moving end's state: an elastic start
            least, outcome = _restore(lp, p, xbar, link, loop.x_min, loop)
            if outcome != "found":
                return _unstarted(p, loop, least, outcome)
            restart = least
        if restart is None:  # even 1e-12 of the jerk-free optimum violates a third-order row: name it
            return Solution(np.zeros(n + 1), LPStatus.INFEASIBLE, False, loop.iterations, np.inf, False,
                            culprit=worst_row(p, 1e-12 * xbar))
        loop.status = LPStatus.OPTIMAL
        x_third, ok = loop.run(restart, feasible=True, link=link)
    if not loop.feasible:  # stopped before the first step: fall back to a feasible scaled-down profile
        fallback = _scaled_feasible(p, x_third)
        x_third = fallback if fallback is not None else np.zeros(n + 1)
    mult = _duals(lp, p, x_third, second_map, link, third_rows, roots) if (duals and ok) else None
    # an empty LP linearised at a feasible profile: the row that binds there is what keeps it from moving on
    culprit = worst_row(p, x_third) if loop.status == LPStatus.INFEASIBLE else None
    return Solution(x_third, loop.status, ok, loop.iterations, loop.gap, loop.feasible, mult,
                    timed_out=loop.timed_out, culprit=culprit)


def _unstarted(p: Problem, loop, least: np.ndarray, outcome: str) -> Solution:
    """No profile: the elastic start (`_restore`) ended without a feasible one, as `outcome` says."""
    near = "the moving end's state, where an elastic search for a feasible start"
    if outcome == "stalled":  # the row that the least excess found still violates
        return Solution(np.zeros(p.n + 1), LPStatus.INFEASIBLE, False, loop.iterations, np.inf, False,
                        culprit=worst_row(p, least),
                        culprit_where=f"next to {near} stalled at this row (a local minimum of the excess)")
    words, timed = {"budget": ("iteration cap reached", False), "deadline": ("time limit reached", True),
                    "error": ("the LP solver failed", False)}[outcome]
    return Solution(np.zeros(p.n + 1), LPStatus.ERROR if outcome == "error" else LPStatus.OPTIMAL, False,
                    loop.iterations, np.inf, False, timed_out=timed,
                    message=f"{words} after {loop.iterations} LPs, next to {near} ran; no profile kept")


def _second_map(parts):
    """Per second-order family, its LP rows: [(LP row indices, positions in the family's flattened array)], one
    pair for both sides, or (upper, lower) for a family with sqrt terms (`_Roots`)."""
    out, start = [], 0
    for family in parts:
        out.append([])
        for rows, pos in family:
            out[-1].append((np.arange(start, start + rows.n_rows), pos))
            start += rows.n_rows
    return out


def _duals(lp, p: Problem, x: np.ndarray, second_map, link, third_rows, roots) -> Duals | None:
    """Multipliers at x from one more (warm) LP: min grad T(x) . y over the rows, third-order rows linearised at
    x. At a KKT point x solves it, and its duals are multipliers of the original problem (the cut model's duals
    would not refer to T). HiGHS: row_dual = d objective / d active bound (< 0 at an upper bound)."""
    ny, n = p.n - 1, p.n
    lead, trail = timing.segment_time_partials(x, p.delta)
    grad = (np.concatenate([lead, [0.0]]) + np.concatenate([[0.0], trail]))[1:-1]
    lp.change_costs(np.arange(ny + n), np.concatenate([grad, np.zeros(n)]))
    if link is not None:
        _relinearise(lp, p, x, link)
    if roots:
        roots.update(lp, x)  # the tangents at x: the true rows' values and gradients there
    if lp.solve() != LPStatus.OPTIMAL:
        return None
    rd, cd = lp.row_duals(), lp.col_duals()
    cap, floor = np.zeros(n + 1), np.zeros(n + 1)
    cap[1:-1] = np.maximum(-cd[:ny], 0.0)
    floor[1:-1] = np.where(_floor(p)[1:-1] > 0, np.maximum(cd[:ny], 0.0), 0.0)  # x_min's bound elsewhere: never
    second = []
    for f, family in zip(p.second, second_map):
        (up_rows, up_pos), (lo_rows, lo_pos) = family * 2 if len(family) == 1 else family
        up, lo = np.zeros(f.self_.size), np.zeros(f.self_.size)
        up[up_pos], lo[lo_pos] = np.maximum(-rd[up_rows], 0.0), np.maximum(rd[lo_rows], 0.0)
        second.append((up.reshape(f.self_.shape), lo.reshape(f.self_.shape)))
    third = []
    for f, rows in zip(p.third, third_rows or ()):
        size = f.offset.size
        third.append((np.maximum(-rd[rows[:size]], 0.0).reshape(f.offset.shape),
                      np.maximum(rd[rows[size:]], 0.0).reshape(f.offset.shape)))
    return Duals(cap=cap, second=tuple(second), third=tuple(third), floor=floor)


class _Loop:
    """LP step + line search + cuts, until the model gap closes or the iteration budget is spent."""

    def __init__(self, p, lp, col, tol, max_iter, x_min, deadline=None, roots=None):
        self.p, self.lp, self.col, self.tol, self.max_iter, self.x_min = p, lp, col, tol, max_iter, x_min
        self.roots = roots
        self.iterations, self.status, self.gap, self.feasible = 1, LPStatus.OPTIMAL, np.inf, True
        self.deadline, self.timed_out = deadline, False
        self.cuts = None  # (3, cuts, N): rhs, lead, trail of every cut so far (-inf rhs: a segment skipped)

    def add_cut(self, xhat):
        """The tangent cuts of dt at xhat, for the segments where the model is below dt(xhat) by more than
        CUT_SKIP * tol of dt there (elsewhere the model is that close already: each LP carries fewer rows, and the
        model's error at xhat is at most CUT_SKIP * tol of T, well inside the stopping gap)."""
        cut = np.stack(_cut(self.p, xhat))
        if self.cuts is not None:
            dt = timing.segment_times(xhat, self.p.delta)
            cut[0] = np.where(dt - self._segments(xhat) > CUT_SKIP * self.tol * dt, cut[0], -np.inf)
        self.cuts = cut[:, None] if self.cuts is None else np.concatenate([self.cuts, cut[:, None]], axis=1)
        self.lp.add_rows(_cut_rows(cut, self.col, self.p.n - 1, _with_ends(self.p, np.zeros(self.p.n - 1))))

    def _segments(self, x):
        """The cut model of each dt_k at x (N,)."""
        rhs, lead, trail = self.cuts
        return np.max(rhs + lead * x[:-1] + trail * x[1:], axis=0)

    def model(self, x):
        """The cut model of T at x, evaluated exactly (the LP objective carries the solver's row tolerances)."""
        return float(np.sum(self._segments(x)))

    def run(self, xbar, feasible, link=None, gap=None):
        """Steps from xbar until the model gap is below `gap` (default: tol) or the budget is spent."""
        p, lp, ny = self.p, self.lp, self.p.n - 1
        gap = self.tol if gap is None else gap
        self.feasible = feasible
        while self.iterations < self.max_iter:
            if self.deadline is not None and time.monotonic() >= self.deadline:
                self.timed_out = True
                return xbar, False
            if link is not None:
                _relinearise(lp, p, xbar, link)
            if self.roots:
                self.roots.update(lp, xbar)
            self.iterations += 1
            self.status = lp.solve()
            if self.status != LPStatus.OPTIMAL:
                return xbar, False
            xlp = _with_ends(p, np.clip(lp.primal()[:ny], self.x_min, p.x_cap[1:-1]))
            model = self.model(xlp)
            xbar = _line_search(p, xbar, xlp) if self.feasible else xlp
            self.feasible = True
            t_bar = timing.total_time(xbar, p.delta)
            self.gap = (t_bar - model) / t_bar
            self.add_cut(xlp)
            self.add_cut(xbar)
            if self.gap <= gap:
                return xbar, True
        return xbar, False


def _add_third(lp, p: Problem, col: np.ndarray, w0: int):
    """Adds the w columns, the linking rows (coefficients set by `_relinearise`) and the fixed third-order rows."""
    n = p.n
    lp.add_cols(np.zeros(n - 1), np.zeros(n - 1), np.full(n - 1, np.inf))
    k = np.arange(n - 1)
    xcols = np.stack([col[k], col[k + 1], col[k + 2]], axis=1)
    # placeholder coefficients (1.0) fix the sparsity pattern; _relinearise overwrites them in place
    cols = np.concatenate([(w0 + k)[:, None], xcols], axis=1)
    vals = np.concatenate([np.ones((n - 1, 1)), np.where(xcols >= 0, 1.0, 0.0)], axis=1)
    rows = lp.add_rows(CSR.from_dense_band(np.zeros(n - 1), np.zeros(n - 1), np.where(vals != 0, cols, -1), vals))
    third_rows = [lp.add_rows(_third_rows(f, col, w0, _with_ends(p, np.zeros(n - 1)))) for f in p.third]
    return (rows, xcols), third_rows


def _relinearise(lp, p: Problem, xbar: np.ndarray, link, fixed: bool = False, relaxed: bool = False):
    """w_k - grad h_k(xbar) . x = h_k(xbar) - grad h_k(xbar) . xbar (the tangent plane of h_k at xbar); with
    `fixed`, w_k = h_k(xbar); `relaxed`: w_k at least that (`_restore`). Returns the free nodes' (grad, const)."""
    rows, xcols = link
    dt = timing.segment_times(xbar, p.delta)
    lead, trail = timing.segment_time_partials(xbar, p.delta)
    grad = timing.mean_step_partials(lead, trail)  # (N-1, 3)
    if fixed:
        grad = np.zeros_like(grad)
    k = np.arange(p.n - 1)
    xs = np.stack([xbar[k], xbar[k + 1], xbar[k + 2]], axis=1)
    mask = xcols >= 0  # the fixed ends' terms cancel in h(xbar) + grad (x - xbar)
    grad = np.where(mask, grad, 0.0)
    const = timing.mean_steps(dt) - np.sum(grad * xs, axis=1)
    lp.change_coefficients(np.broadcast_to(rows[:, None], xcols.shape)[mask], xcols[mask], -grad[mask])
    lp.change_row_bounds(rows, const, np.full_like(const, np.inf) if relaxed else const)
    return grad, const


def _restore(lp, p: Problem, xbar: np.ndarray, link, x_min, loop) -> tuple[np.ndarray, str]:
    """(x, outcome): "found", x a profile that satisfies the true rows, found by an elastic SLP from xbar; else
    x the profile of least excess found and why the search ended: "stalled" (a local minimum of the excess: no
    feasible profile found, infeasibility not proven), "budget" (max_iter), "deadline" or "error" (an LP).

    The mean steps w may exceed their tangents by sigma_k = w_k - tangent_k(x) >= 0, which relaxes every
    third-order row at node k + 1 (a longer mean step: lower w <= value <= upper w, lower < 0 < upper), and each
    LP minimises the sum of the sigma_k. At sigma = 0 the LP point satisfies the true rows (the tangents lie below
    the convex h; the sqrt terms' tangents, re-linearised at each point, above their concave terms). Re-linearised
    at its solution, the last point is feasible with its own true excess, so the sums never grow. For starts that
    the scaled-down jerk-free optimum cannot give: moving ends whose state lies inside a jerk-limited phase leave
    a thin set of profiles next to them."""
    ny, n = p.n - 1, p.n
    xcols = link[1]
    costs = lambda y, t, w: lp.change_costs(np.arange(ny + 2 * n - 1), np.concatenate([y, t, w]))
    best, x, least, outcome = np.inf, xbar, xbar, "budget"
    while loop.iterations < loop.max_iter:
        if loop.deadline is not None and time.monotonic() >= loop.deadline:
            outcome = "deadline"
            break
        grad, const = _relinearise(lp, p, x, link, relaxed=True)
        if loop.roots:
            loop.roots.update(lp, x)
        y_cost = np.zeros(n + 1)
        np.add.at(y_cost, np.where(xcols >= 0, xcols, n), -grad)  # the fixed nodes' column is n: dropped
        costs(y_cost[:ny], np.zeros(n), np.ones(n - 1))
        loop.iterations += 1
        if lp.solve() != LPStatus.OPTIMAL:
            outcome = "error"
            break
        x = _with_ends(p, np.clip(lp.primal()[:ny], x_min, p.x_cap[1:-1]))
        if feasible(p, x):
            least, outcome = x, "found"
            break
        excess = lp.objective() - float(np.sum(const))
        if excess >= best * (1 - 1e-6):
            outcome = "stalled"
            break
        best, least = excess, x
    costs(np.zeros(ny), np.ones(n), np.zeros(n - 1))
    return least, outcome
