"""A batched interior-point backend in JAX: every path's subproblem solved at once (vmapped, CPU or GPU).

Each path's problem is the HiGHS backend's (`slp.Problem`, from the same row builder), packed into arrays of one
shape per batch. In x = sdot^2 on the nodes (x_0 = x_N = 0 fixed) every row is one-sided and centred on a node c,
g . (x_{c-1}, x_c, x_{c+1}) <= b: second-order rows (acceleration, torque) touch two nodes, linearised
third-order rows (jerk, torque rate) three, bounds one. Each subproblem min T(x) s.t. G x <= b is solved by a
primal-dual interior-point method (Mehrotra predictor-corrector, with an Armijo backtracking on the barrier merit
because T is far from quadratic near rest). Its Newton system in x, Hessian of T (tridiagonal) plus
G^T diag(z/s) G, is pentadiagonal: it is factorised by a banded Cholesky in a `lax.scan` over the nodes, never as
a dense N x N matrix. A fixed iteration budget with a per-path mask keeps shapes static: nothing recompiles as
paths finish.

Third-order rows use the globalised loop of `slp`: the jerk-free optimum x0 first (third-order rows off), then
the rows are linearised at the iterate xbar (the tangent of the convex mean step h: conservative), the
subproblem is solved from a strictly interior start, and an exact line search on the true time along [xbar, x]
gives the next feasible iterate (the first step from x0 is taken whole), until T stops improving by `tol`.
The duals z of the last subproblem are the KKT multipliers that the sensitivity API needs. A path with no
strictly interior start (e.g. gravity beyond the torque limits) is INFEASIBLE; one that runs out of its budget
is MAX_ITER.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import os

import jax
import jax.numpy as jnp
import numpy as np

from . import slp, timing

ARMIJO = 1e-4
RD_TOL = 1e-7  # dual residual, relative to the time gradient, at which a subproblem counts as solved
STEPS = 30  # backtracking halvings from the largest step that keeps the slacks and duals positive


@dataclasses.dataclass(frozen=True)
class IpmBackend:
    """All paths of a batch at once: a batched barrier method in JAX (CPU or GPU, float64).

    newton: Newton-step budget per barrier solve; outer: re-linearisations of the third-order rows;
    tol: relative accuracy of each barrier solve (m / t <= tol T) and of the outer loop's progress.
    """

    newton: int = 200
    outer: int = 30
    tol: float = 1e-10
    chunk: int | None = None  # paths vmapped together (None: 16 on a CPU, where cache matters, 10000 on a GPU)
    workers: int | None = None  # CPU threads (None: all cores)

    batched = True

    def solve_batch(self, problems: list, duals: bool = False) -> list:
        """One `slp.Solution` per problem (problems of one batch share N and their row families). On a CPU the
        batch is split over `workers` threads (default: all cores; XLA releases the GIL)."""
        packed = pack(problems)
        cpu = jax.default_backend() == "cpu"
        chunk = self.chunk or (CHUNK if cpu else 10000)
        workers = (self.workers or os.cpu_count() or 1) if cpu else 1
        parts = np.array_split(np.arange(len(problems)), min(workers, max(1, len(problems) // chunk)))

        def run(idx):
            with jax.enable_x64(True):  # a thread-local setting
                arrays = {k: jnp.asarray(v[idx]) for k, v in packed.arrays.items()}
                return jax.tree_util.tree_map(np.asarray, _solve(arrays, self.newton, self.outer, self.tol,
                                                                 chunk=chunk))

        if len(parts) > 1:
            with concurrent.futures.ThreadPoolExecutor(len(parts)) as pool:
                outs = list(pool.map(run, parts))
            out = {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}
        else:
            out = run(parts[0])
        return unpack(packed, out, problems, duals)


@dataclasses.dataclass(frozen=True)
class Packed:
    arrays: dict  # numpy (B, ...) arrays
    layout: tuple  # per family: (kind "second"/"third", slice of its row sets (one per joint), joints J)


def pack(problems: list) -> Packed:
    """Stacks the problems' rows as row sets centred on the nodes: a row set holds one row per node c = 0..N,
    with coefficients (3,) on (x_{c-1}, x_c, x_{c+1}) (x_{-1} = x_{N+1} = 0), one set per family and joint.
    Second-order rows at node k are centred at k; third-order row k (nodes k..k+2) at k + 1 (c = 0 and N are
    padding, with no bounds)."""
    n = problems[0].n
    layout, sets = [], 0
    a2, lo2, hi2, c3, o3, lo3, hi3 = ([] for _ in range(7))
    for fi, f in enumerate(problems[0].second):
        J = f.self_.shape[1]
        layout.append(("second", slice(sets, sets + J), J))
        sets += J
        coef = np.zeros((len(problems), J, n + 1, 3))
        self_ = np.stack([p.second[fi].self_ for p in problems]).transpose(0, 2, 1)  # (B, J, N+1)
        other = np.stack([p.second[fi].other for p in problems]).transpose(0, 2, 1)
        coef[..., 1] = self_
        coef[..., :-1, 2] = other[..., :-1]
        coef[..., -1, 0] = other[..., -1]  # node N: `other` multiplies x_{N-1}
        a2.append(coef)
        lo2.append(np.stack([np.broadcast_to(p.second[fi].lower, (n + 1, J)).T for p in problems]))
        hi2.append(np.stack([np.broadcast_to(p.second[fi].upper, (n + 1, J)).T for p in problems]))
    sets3 = 0
    for fi, f in enumerate(problems[0].third):
        J = f.offset.shape[1]
        layout.append(("third", slice(sets3, sets3 + J), J))
        sets3 += J
        pad = lambda v, fill: np.concatenate([np.full((1,) + v.shape[1:], fill), v, np.full((1,) + v.shape[1:], fill)])
        c3.append(np.stack([np.moveaxis(pad(p.third[fi].coef, 0.0), 2, 0) for p in problems]))  # (J, N+1, 3)
        o3.append(np.stack([pad(p.third[fi].offset, 0.0).T for p in problems]))
        side = lambda p, name, fill: pad(np.broadcast_to(getattr(p.third[fi], name), p.third[fi].offset.shape), fill).T
        lo3.append(np.stack([side(p, "lower", -np.inf) for p in problems]))
        hi3.append(np.stack([side(p, "upper", np.inf) for p in problems]))
    b = len(problems)
    cat = lambda parts, shape: np.concatenate(parts, axis=1) if parts else np.zeros((b, 0, n + 1) + shape)
    arrays = dict(delta=np.stack([p.delta for p in problems]), cap=np.stack([p.x_cap for p in problems]),
                  a2=cat(a2, (3,)), lo2=cat(lo2, ()), hi2=cat(hi2, ()),
                  c3=cat(c3, (3,)), o3=cat(o3, ()), lo3=cat(lo3, ()), hi3=cat(hi3, ()))
    return Packed(arrays, tuple(layout))


def unpack(packed: Packed, out: dict, problems: list, duals: bool) -> list:
    sols = []
    for i, p in enumerate(problems):
        status = str(slp.LPStatus.INFEASIBLE if out["infeasible"][i] else slp.LPStatus.OPTIMAL)
        mult = None
        if duals and out["ok"][i]:
            cap = np.zeros(p.n + 1)
            cap[1:-1] = out["mu_cap"][i][1:-1]
            second, third = [], []
            for kind, sets, _ in packed.layout:
                if kind == "second":
                    up, lo = out["mu2"][i][0][sets], out["mu2"][i][1][sets]  # (J, N+1)
                    second.append((up.T.copy(), lo.T.copy()))
                else:
                    up, lo = out["mu3"][i][0][sets], out["mu3"][i][1][sets]
                    third.append((up.T[1:-1].copy(), lo.T[1:-1].copy()))
            mult = slp.Duals(cap=cap, second=tuple(second), third=tuple(third))
        sols.append(slp.Solution(x=out["x"][i], lp_status=status, converged=bool(out["ok"][i]),
                                 iterations=int(out["newton"][i]), gap=float(out["gap"][i]),
                                 feasible=not out["infeasible"][i], duals=mult))
    return sols


# ---- one path (vmapped below) ---------------------------------------------------------------------------------

def _time_derivatives(x, delta):
    """Gradient (N+1,) and tridiagonal Hessian (diag (N+1,), off (N,)) of T; zero at the fixed end nodes."""
    r = jnp.sqrt(jnp.maximum(x, 1e-300))
    s = r[:-1] + r[1:]
    lead, trail = -delta / (s**2 * r[:-1]), -delta / (s**2 * r[1:])
    grad = jnp.zeros_like(x).at[:-1].add(lead).at[1:].add(trail)
    d_lead = delta / (s**3 * r[:-1] ** 2) + delta / (2 * s**2 * r[:-1] ** 3)
    d_trail = delta / (s**3 * r[1:] ** 2) + delta / (2 * s**2 * r[1:] ** 3)
    diag = jnp.zeros_like(x).at[:-1].add(d_lead).at[1:].add(d_trail)
    off = delta / (s**3 * r[:-1] * r[1:])
    return _fix_ends(grad), _fix_ends(diag, 1.0), off.at[0].set(0.0).at[-1].set(0.0)


def _fix_ends(v, value=0.0):
    return v.at[0].set(value).at[-1].set(value)


def _neighbours(x):
    """(x_{c-1}, x_c, x_{c+1}) for every node c, (N+1, 3), with zeros beyond the ends."""
    z = jnp.zeros(1)
    return jnp.stack([jnp.concatenate([z, x[:-1]]), x, jnp.concatenate([x[1:], z])], axis=-1)


def _mean_step_tangent(xbar, delta):
    """h(xbar) and its partials on (x_{c-1}, x_c, x_{c+1}), centred at c = 1..N-1: (N+1,), (N+1, 3), padded."""
    h = timing.mean_steps(timing.segment_times(xbar, delta))
    grad = timing.mean_step_partials(*timing.segment_time_partials(xbar, delta))
    one, three = jnp.ones(1), jnp.zeros((1, 3))
    return jnp.concatenate([one, h, one]), jnp.concatenate([three, grad, three])


def _rows(a, xbar, third_on):
    """All one-sided rows g . (x_{c-1}, x_c, x_{c+1}) <= b at the linearisation point xbar, as row sets:
    G (S, N+1, 3), b (S, N+1) (b = inf: no row)."""
    g2 = jnp.concatenate([a["a2"], -a["a2"]])
    b2 = jnp.concatenate([a["hi2"], -a["lo2"]])
    if a["c3"].shape[0] == 0:
        return g2, b2
    h, dh = _mean_step_tangent(xbar, a["delta"])
    const = h - jnp.sum(dh * _neighbours(xbar), axis=-1)  # tangent: h ~ const + dh . x3
    # upper: coef.x3 + off <= U (const + dh.x3);  lower: coef.x3 + off >= L (const + dh.x3)
    fu, fl = jnp.isfinite(a["hi3"]), jnp.isfinite(a["lo3"])  # a joint may be limited on one side only
    hi3, lo3 = jnp.where(fu, a["hi3"], 0.0), jnp.where(fl, a["lo3"], 0.0)
    gu = a["c3"] - hi3[..., None] * dh
    gl = -(a["c3"] - lo3[..., None] * dh)
    bu = jnp.where(fu & third_on, hi3 * const - a["o3"], jnp.inf)
    bl = jnp.where(fl & third_on, -(lo3 * const - a["o3"]), jnp.inf)
    return jnp.concatenate([g2, gu, gl]), jnp.concatenate([b2, bu, bl])


def _with_bounds(G, b, cap, xmin):
    """Appends the bounds x <= cap and x >= xmin of the interior nodes as two more row sets (the last two)."""
    n1 = cap.shape[0]
    inner = (jnp.arange(n1) > 0) & (jnp.arange(n1) < n1 - 1)
    unit = jnp.zeros((1, n1, 3)).at[..., 1].set(1.0)
    return (jnp.concatenate([G, unit, -unit]),
            jnp.concatenate([b, jnp.where(inner & jnp.isfinite(cap), cap, jnp.inf)[None],
                             jnp.where(inner, -xmin, jnp.inf)[None]]))


def _strictly_inside(x, G, b):
    return jnp.all(jnp.where(jnp.isfinite(b), b - jnp.sum(G * _neighbours(x)[None], axis=-1) > 0, True))


def _shift_sum(v):
    """Adds each node's (left, centre, right) contributions v (N+1, 3) to nodes c-1, c, c+1."""
    z = jnp.zeros(1)
    return v[:, 1] + jnp.concatenate([v[1:, 0], z]) + jnp.concatenate([z, v[:-1, 2]])


def _band_factor(diag, off1, off2):
    """Banded Cholesky factor L (rows: L[i,i], L[i,i-1], L[i,i-2]) of a symmetric positive-definite pentadiagonal
    matrix (diag (n,), off1[i] = H[i,i+1] (n-1,), off2[i] = H[i,i+2] (n-2,)), by a scan over the rows."""
    o1 = jnp.concatenate([jnp.zeros(1), off1])  # o1[i] = H[i, i-1]
    o2 = jnp.concatenate([jnp.zeros(2), off2])  # o2[i] = H[i, i-2]

    def row(carry, h):
        (l11, l10), l00 = carry  # previous row: L[i-1,i-1], L[i-1,i-2]; and L[i-2,i-2]
        d, a1, a2 = h
        c2 = a2 / l00
        c1 = (a1 - c2 * l10) / l11
        c0 = jnp.sqrt(jnp.maximum(d - c1**2 - c2**2, 1e-300))
        return ((c0, c1), l11), (c0, c1, c2)

    return jax.lax.scan(row, ((1.0, 0.0), 1.0), (diag, o1, o2))[1]


def _band_apply(factor, rhs):
    """Solves L L^T y = rhs for every row of rhs (k, n), by forward and backward substitution scans."""
    l0, l1, l2 = factor
    zero = jnp.zeros(rhs.shape[:1])

    def forward(carry, r):
        z1, z2 = carry
        c0, c1, c2, ri = r
        z = (ri - c1 * z1 - c2 * z2) / c0
        return (z, z1), z

    _, z = jax.lax.scan(forward, (zero, zero), (l0, l1, l2, rhs.T))
    l1n = jnp.concatenate([l1[1:], jnp.zeros(1)])  # L[i+1, i]
    l2n = jnp.concatenate([l2[2:], jnp.zeros(2)])  # L[i+2, i]

    def backward(carry, r):
        y1, y2 = carry
        c0, d1, d2, zi = r
        y = (zi - d1 * y1 - d2 * y2) / c0
        return (y, y1), y

    _, y = jax.lax.scan(backward, (zero, zero), (l0, l1n, l2n, z), reverse=True)
    return y.T


def _centre(x, G, b, a, tol, budget):
    """Primal-dual interior-point solve (Mehrotra predictor-corrector) of min T(x) s.t. G x <= b (the bounds
    included, see `_with_bounds`), from a strictly interior x. Stops when the complementarity s.z is below
    tol T and the dual residual is small, or when the budget is spent. Returns x, steps, done, and the
    multipliers z (row sets, cap bounds)."""
    delta = a["delta"]
    live = jnp.isfinite(b)
    m = jnp.sum(live)
    gx = lambda y: jnp.sum(G * _neighbours(y)[None], axis=-1)
    gt = lambda z: _shift_sum(jnp.sum(G * z[..., None], axis=0))  # G^T z
    s = jnp.where(live, b - gx(x), 1.0)
    T0 = jnp.sum(timing.segment_times(x, delta))
    z = jnp.where(live, T0 / m / s, 0.0)

    def system(x, s, z):
        """The factorised Newton matrix in x at (x, s, z) and the dual residual."""
        gT, dT, oT = _time_derivatives(x, delta)
        rd = _fix_ends(gT + gt(z))
        w = jnp.where(live, z / s, 0.0)
        gg = lambda i, j: jnp.sum(G[..., i] * G[..., j] * w, axis=0)
        zero = jnp.zeros(1)
        diag = _fix_ends(dT + gg(1, 1) + jnp.concatenate([gg(0, 0)[1:], zero]) +
                         jnp.concatenate([zero, gg(2, 2)[:-1]]), 1.0)
        off1 = (oT + gg(1, 2)[:-1] + gg(0, 1)[1:]).at[0].set(0.0).at[-1].set(0.0)
        off2 = gg(0, 2)[1:-1].at[0].set(0.0).at[-1].set(0.0)
        return _band_factor(diag, off1, off2), rd

    def directions(factor, rd, s, z, rcs):
        """(dx, ds, dz) for each complementarity target rc in rcs (k, S, N+1), at primal-feasible (x, s)."""
        rhs = jax.vmap(lambda rc: _fix_ends(-rd - gt(jnp.where(live, rc / s, 0.0))))(rcs)
        dx = jax.vmap(_fix_ends)(_band_apply(factor, rhs))
        ds = jax.vmap(lambda d: jnp.where(live, -gx(d), 0.0))(dx)
        dz = jnp.where(live, (rcs - z * ds) / s, 0.0)
        return dx, ds, dz

    def max_step(v, dv):
        return jnp.min(jnp.where(live & (dv < 0), -v / jnp.where(dv < 0, dv, -1.0), jnp.inf))

    def step(state):
        x, s, z, k, done, primal = state
        mu = jnp.sum(jnp.where(live, s * z, 0.0)) / m
        # after a step that did not descend the merit, a primal barrier Newton step (duals z = mu / (2 s)),
        # which always does; otherwise Mehrotra's predictor and corrector
        z1 = jnp.where(primal, jnp.where(live, 0.5 * mu / s, 0.0), z)
        factor, rd = system(x, s, z1)
        (dx1,), (ds1,), (dz1,) = directions(factor, rd, s, z1, jnp.where(primal, 0.0, -s * z)[None])
        a_aff = jnp.minimum(1.0, jnp.minimum(max_step(s, ds1), max_step(z, dz1)))
        mu_aff = jnp.sum(jnp.where(live, (s + a_aff * ds1) * (z + a_aff * dz1), 0.0)) / m
        sigma = (mu_aff / mu) ** 3
        (dx2,), (ds2,), (dz2,) = directions(factor, rd, s, z, (-s * z - ds1 * dz1 + sigma * mu)[None])
        pick = lambda u, v: jnp.where(primal, u, v)
        dx, ds, dz, zb = pick(dx1, dx2), pick(ds1, ds2), pick(dz1, dz2), pick(z1, z)
        target = pick(0.5 * mu, sigma * mu)
        alpha = jnp.minimum(1.0, 0.995 * jnp.minimum(max_step(s, ds), max_step(zb, dz)))
        # T is far from quadratic near rest: backtrack on the merit T - target sum log s (Armijo)
        merit = lambda al: jnp.sum(timing.segment_times(x + al * dx, delta)) - target * jnp.sum(
            jnp.where(live, jnp.log(jnp.maximum(s + al * ds, 1e-300)), 0.0))
        slope = jnp.dot(_time_derivatives(x, delta)[0], dx) - target * jnp.sum(jnp.where(live, ds / s, 0.0))
        f0 = merit(0.0)
        worse = lambda ls: ~(ls[1] <= f0 + ARMIJO * ls[0] * jnp.minimum(slope, 0.0)) & (ls[2] < STEPS)
        alpha, _, _ = jax.lax.while_loop(worse, lambda ls: (ls[0] * 0.5, merit(ls[0] * 0.5), ls[2] + 1),
                                         (alpha, merit(alpha), 0))
        x_n, s_n, z_n = x + alpha * dx, jnp.where(live, s + alpha * ds, 1.0), jnp.where(live, zb + alpha * dz, 0.0)
        T = jnp.sum(timing.segment_times(x_n, delta))
        gT = _time_derivatives(x_n, delta)[0]
        rd_n = _fix_ends(gT + gt(z_n))
        finished = (jnp.sum(jnp.where(live, s_n * z_n, 0.0)) <= tol * T) & (
            jnp.max(jnp.abs(rd_n)) <= RD_TOL * jnp.maximum(1.0, jnp.max(jnp.abs(gT))))
        # past full accuracy the Newton systems lose precision: never step into NaN, stop where we are
        broken = ~(jnp.isfinite(T) & jnp.all(jnp.isfinite(z_n)))
        freeze = done | broken
        keep = lambda old, new: jnp.where(freeze, old, new)
        return (keep(x, x_n), keep(s, s_n), keep(z, z_n), k + jnp.where(done, 0, 1), done | finished | broken,
                (slope >= 0) | (alpha < 1e-8))

    x, s, z, k, stopped, _ = jax.lax.while_loop(lambda st: (st[3] < budget) & ~st[4], step,
                                                (x, s, z, jnp.asarray(0), jnp.asarray(False), jnp.asarray(False)))
    # converged: complementarity and dual residual small at the final iterate
    gT = _time_derivatives(x, delta)[0]
    done = stopped & (jnp.sum(jnp.where(live, s * z, 0.0)) <= 10 * tol * jnp.sum(timing.segment_times(x, delta))) & (
        jnp.max(jnp.abs(_fix_ends(gT + gt(z)))) <= 10 * RD_TOL * jnp.maximum(1.0, jnp.max(jnp.abs(gT))))
    return x, k, done, z[:-2], z[-2]


def _interior_start(xbar, G, b, a, xmin):
    """For rows G, b with the bounds: a strictly interior point: the fastest of theta * xbar (theta = 0.99, 0.9, 0.5) and a ladder of uniform
    profiles c * min(cap) (c = 0.5^j) that satisfy every row strictly; found=False if none does."""
    cap = a["cap"]
    n1 = xbar.shape[0]
    inner = (jnp.arange(n1) > 0) & (jnp.arange(n1) < n1 - 1)
    uniform = jnp.where(inner, jnp.min(jnp.where(inner, cap, jnp.inf)), 0.0)
    uniform = jnp.where(jnp.isfinite(uniform), uniform, jnp.where(inner, 1.0, 0.0))
    cands = jnp.concatenate([jnp.array([0.99, 0.9, 0.5])[:, None] * xbar[None],
                             (0.5 ** jnp.arange(1, 40))[:, None] * uniform[None]])
    cands = jnp.where(inner, jnp.maximum(cands, xmin * 1.5), 0.0)
    ok = jax.vmap(lambda y: _strictly_inside(y, G, b))(cands)
    times = jnp.where(ok, jax.vmap(lambda y: jnp.sum(timing.segment_times(y, a["delta"])))(cands), jnp.inf)
    return cands[jnp.argmin(times)], jnp.any(ok)


def _line_search(xbar, xnew, delta):
    """argmin over [xbar, xnew] of the true time (convex along it), by bisection on the slope."""
    d = xnew - xbar
    slope = lambda al: jnp.dot(_time_derivatives(xbar + al * d, delta)[0], d)

    def body(_, lohi):
        lo, hi = lohi
        mid = 0.5 * (lo + hi)
        neg = slope(mid) < 0
        return jnp.where(neg, mid, lo), jnp.where(neg, hi, mid)

    lo, hi = jax.lax.fori_loop(0, 60, body, (0.0, 1.0))
    alpha = jnp.where(slope(1.0) <= 0, 1.0, jnp.where(slope(0.0) >= 0, 0.0, 0.5 * (lo + hi)))
    return xbar + alpha * d


def _true_feasible(x, a, rtol=1e-9):
    """Do the true (nonlinear) third-order rows hold at x (second-order rows are exact in every model)?"""
    dt = timing.segment_times(x, a["delta"])
    one = jnp.ones(1)
    h = jnp.concatenate([one, 0.5 * (dt[:-1] + dt[1:]), one])
    v = jnp.sum(a["c3"] * _neighbours(x)[None], axis=-1) + a["o3"]
    lo, hi = a["lo3"] * h, a["hi3"] * h
    scale = jnp.maximum(jnp.abs(lo), jnp.abs(hi))
    bad = (v - hi > rtol * scale) | (lo - v > rtol * scale)
    return ~jnp.any(jnp.where(jnp.isfinite(scale), bad, False))


def _one(a, newton, outer, tol):
    n1 = a["cap"].shape[0]
    inner = (jnp.arange(n1) > 0) & (jnp.arange(n1) < n1 - 1)
    xmin = jnp.where(inner, jnp.minimum(slp.X_MIN, 0.5 * a["cap"]), 0.0)
    n_second = 2 * a["a2"].shape[0]
    # phase 1: the jerk-free optimum (third-order rows off)
    G, b = _with_bounds(*_rows(a, jnp.where(inner, 1.0, 0.0), False), a["cap"], xmin)
    x0, found = _interior_start(jnp.zeros(n1), G, b, a, xmin)
    x, steps, done, mu, mu_cap = _centre(x0, G, b, a, tol, newton)
    ok, infeasible = done & found, ~found
    if a["c3"].shape[0]:
        def body(state):
            xbar, feas, it, steps, ok, infeasible, mu, mu_cap, t_old, stop = state
            G, b = _with_bounds(*_rows(a, xbar, True), a["cap"], xmin)
            y0, found = _interior_start(xbar, G, b, a, xmin)
            y, k, done, mu_n, mu_cap_n = _centre(y0, G, b, a, tol, newton)
            x_next = jnp.where(feas, _line_search(xbar, y, a["delta"]), y)
            t_new = jnp.sum(timing.segment_times(x_next, a["delta"]))
            stop_n = ~found | ~done | (feas & ((t_old - t_new) / t_new <= tol))
            return (jnp.where(found, x_next, xbar), feas | found, it + 1, steps + k, ok & done & found,
                    infeasible | (~found & ~feas), mu_n, mu_cap_n, t_new, stop_n)

        state = (x, _true_feasible(x, a), jnp.asarray(0), steps, ok, infeasible, mu, mu_cap, jnp.asarray(jnp.inf),
                 ~ok)
        state = jax.lax.while_loop(lambda st: (st[2] < outer) & ~st[9], body, state)
        x, feas, it, steps, ok, infeasible, mu, mu_cap, _, _ = state
        ok = ok & feas & (it < outer)
        outer_its = it
        s3 = a["c3"].shape[0]
        mu3 = jnp.stack([mu[n_second:n_second + s3], mu[n_second + s3:]])
    else:
        mu3 = jnp.zeros((2, 0, n1))
        outer_its = jnp.asarray(0)
    half = n_second // 2
    return dict(x=jnp.where(inner, x, 0.0), ok=ok, infeasible=infeasible, newton=steps, outer=outer_its,
                gap=jnp.where(ok, tol, jnp.inf), mu2=jnp.stack([mu[:half], mu[half:n_second]]), mu3=mu3,
                mu_cap=mu_cap)


CHUNK = 16  # CPU: paths vmapped together; chunks run one after another, so that the working set stays in cache


@functools.partial(jax.jit, static_argnames=("newton", "outer", "chunk"))
def _solve(arrays, newton, outer, tol, chunk=CHUNK):
    b = arrays["delta"].shape[0]
    chunk = min(chunk, b)
    n_chunks = -(-b // chunk)
    pad = lambda v: jnp.concatenate([v, jnp.repeat(v[-1:], n_chunks * chunk - b, axis=0)])  # repeat the last path
    chunks = {k: pad(v).reshape((n_chunks, chunk) + v.shape[1:]) for k, v in arrays.items()}
    out = jax.lax.map(jax.vmap(lambda a: _one(a, newton, outer, tol)), chunks)
    return {k: v.reshape((n_chunks * chunk,) + v.shape[2:])[:b] for k, v in out.items()}
