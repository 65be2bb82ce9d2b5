"""Geometric paths q(s), s in [0, 1]: the C2 cubic spline through waypoints, or samples on a grid.

The spline equals `scipy.interpolate.CubicSpline(knots, waypoints, bc_type=bc_type, axis=0)`. One definition
for numpy and JAX, with leading batch axes: numpy on the host (the solver's rows: no compiled program, and each
path's numbers whatever batch it came in), JAX where the gradient traces it (differentiable in the waypoints and
the knots).
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from ._array import put, xp_of

BC_TYPES = ("not-a-knot", "natural", "clamped")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SampledPath:
    """A path given by its samples on the grid `s` (N+1,): q, q' = dq/ds, q'' = d2q/ds2, each (N+1, dof).

    Use it for paths from a planner's own representation (B-splines, ...). A batch carries a leading B on
    every field (`s` may stay (N+1,)). `dddq` (q''') is optional; the retimer does not need it.
    """

    s: jax.Array
    q: jax.Array
    dq: jax.Array
    ddq: jax.Array
    dddq: jax.Array | None = None


def chord_knots(waypoints):
    """Normalised cumulative chord length (Euclidean, joint space) of `waypoints` (..., W, dof) -> (..., W).

    A zero-length path (all waypoints equal) gets uniform knots. numpy in, numpy out; jax in, jax out.
    """
    xp = xp_of(waypoints)
    sq = xp.sum(xp.diff(waypoints, axis=-2) ** 2, axis=-1)
    seg = xp.where(sq > 0, xp.sqrt(xp.where(sq > 0, sq, 1.0)), 0.0)  # finite derivative at repeated waypoints
    cum = xp.concatenate([xp.zeros(seg.shape[:-1] + (1,), seg.dtype), xp.cumsum(seg, axis=-1)], axis=-1)
    total = cum[..., -1:]
    uniform = xp.linspace(0.0, 1.0, waypoints.shape[-2], dtype=seg.dtype)
    knots = xp.where(total > 0, cum / xp.where(total > 0, total, 1.0), uniform)
    return put(knots, (..., -1), 1.0)  # exactly, whatever the rounding of the sum


def _slope_system(knots, y, bc_type: str):
    """The linear system A m = r for the spline's slopes m (..., W, dof) at the knots (C2 continuity + ends)."""
    xp = xp_of(knots, y)
    w = knots.shape[-1]
    h = xp.diff(knots, axis=-1)  # (..., W-1)
    secant = xp.diff(y, axis=-2) / h[..., None]
    a = xp.zeros(knots.shape + (w,), y.dtype)
    r = xp.zeros_like(y)
    row = lambda k: (..., k, slice(None))  # row k of r (..., W, dof)
    col = lambda v: v[..., None]  # a per-path scalar (...,) against the dof columns
    if w > 2:
        i = np.arange(1, w - 1)
        # C2 at interior knot i: h_i m_{i-1} + 2 (h_{i-1} + h_i) m_i + h_{i-1} m_{i+1} = 3 (h_i s_{i-1} + h_{i-1} s_i)
        a = put(a, (..., i, i - 1), h[..., i])
        a = put(a, (..., i, i), 2 * (h[..., i - 1] + h[..., i]))
        a = put(a, (..., i, i + 1), h[..., i - 1])
        r = put(r, row(i), 3 * (h[..., i, None] * secant[..., i - 1, :] + h[..., i - 1, None] * secant[..., i, :]))
    if bc_type == "clamped":
        a = put(put(a, (..., 0, 0), 1.0), (..., w - 1, w - 1), 1.0)
    elif bc_type == "natural" or (bc_type == "not-a-knot" and w == 2):
        # q''(end) = 0; for two waypoints not-a-knot is the straight line, which this also gives
        for k, v in (((0, 0), 2.0), ((0, 1), 1.0), ((w - 1, w - 2), 1.0), ((w - 1, w - 1), 2.0)):
            a = put(a, (...,) + k, v)
        r = put(put(r, row(0), 3 * secant[..., 0, :]), row(w - 1), 3 * secant[..., -1, :])
    elif w == 3:
        # not-a-knot with three waypoints: the single parabola through them (q'' equal at both ends)
        for k in ((0, 0), (0, 1), (2, 1), (2, 2)):
            a = put(a, (...,) + k, 1.0)
        r = put(put(r, row(0), 2 * secant[..., 0, :]), row(2), 2 * secant[..., 1, :])
    else:
        # not-a-knot: the third derivative continuous across the second and the second-to-last knots
        h0, h1, hm, hp = h[..., 0], h[..., 1], h[..., -1], h[..., -2]
        a = put(put(a, (..., 0, 0), h1), (..., 0, 1), h0 + h1)
        r = put(r, row(0), (col(h0 + 2 * (h0 + h1)) * col(h1) * secant[..., 0, :] + col(h0**2) * secant[..., 1, :])
                / col(h0 + h1))
        a = put(put(a, (..., w - 1, w - 2), hm + hp), (..., w - 1, w - 1), hp)
        r = put(r, row(w - 1), (col(hm**2) * secant[..., -2, :] + col(2 * (hp + hm) + hm) * col(hp) * secant[..., -1, :])
                / col(hp + hm))
    return a, r


def spline_coefficients(knots, waypoints, bc_type: str = "not-a-knot"):
    """Polynomial coefficients (..., W-1, 4, dof) of the cubic spline through waypoints (..., W, dof) at knots
    (..., W); segment i is sum_p c[..., i, p, :] (s - knots[..., i])**p. numpy in, numpy out; jax in, jax out."""
    if bc_type not in BC_TYPES:
        raise ValueError(f"bc_type: expected one of {BC_TYPES}, got {bc_type!r}")
    xp = xp_of(knots, waypoints)
    a, r = _slope_system(knots, waypoints, bc_type)
    m = xp.linalg.solve(a, r)
    h = xp.diff(knots, axis=-1)[..., None]
    secant = xp.diff(waypoints, axis=-2) / h
    c2 = (3 * secant - 2 * m[..., :-1, :] - m[..., 1:, :]) / h
    c3 = (m[..., :-1, :] + m[..., 1:, :] - 2 * secant) / h**2
    return xp.stack([waypoints[..., :-1, :], m[..., :-1, :], c2, c3], axis=-2)


def evaluate_spline(knots, coeffs, s) -> SampledPath:
    """q, q', q'', q''' (..., N+1, dof) of the spline (knots (..., W), coefficients (..., W-1, 4, dof)) at the
    points `s` (N+1,) in [0, 1]: numpy in, numpy out (the host's samples: no dispatch per operation); jax arrays
    in, jax out (traced in the gradient)."""
    xp = xp_of(knots, coeffs, s)
    # each point's segment: the number of interior knots at or below it (searchsorted's, per path of a batch)
    seg = xp.sum(knots[..., None, 1:-1] <= s[:, None], axis=-1)  # (..., N+1)
    # each coefficient gathered on its own: contiguous (..., N+1, dof) arrays (twice as fast as one 4-D gather)
    c0, c1, c2, c3 = (xp.take_along_axis(coeffs[..., p, :], seg[..., None], axis=-2) for p in range(4))
    d = (s - xp.take_along_axis(knots, seg, axis=-1))[..., None]
    q = c0 + d * (c1 + d * (c2 + d * c3))
    dq = c1 + d * (2 * c2 + 3 * d * c3)
    ddq = 2 * c2 + 6 * d * c3
    dddq = 6 * c3
    return SampledPath(s=s, q=q, dq=dq, ddq=ddq, dddq=dddq)


def sample_spline(waypoints, s, knots=None, bc_type: str = "not-a-knot") -> SampledPath:
    """The spline through `waypoints` (..., W, dof), knots default to chord length, sampled at `s` (N+1,)."""
    if knots is None:
        knots = chord_knots(waypoints)
    return evaluate_spline(knots, spline_coefficients(knots, waypoints, bc_type), s)


END_GRADING = 3  # graded segments at each end of a dense-checked grid (`graded_grid`)


def uniform_grid(n_grid: int) -> np.ndarray:
    return np.linspace(0.0, 1.0, n_grid + 1)


def graded_grid(n_grid: int) -> np.ndarray:
    """n_grid segments whose first and last m = min(END_GRADING, n_grid // 4) follow s ~ k^3 (the nodes of
    equal time steps in a jerk ramp from rest), joined C1 to equal steps d in the middle:
    s_k = d k^3 / (3 m^2) for k <= m, d (k - 2m/3) beyond, d = 1 / (n_grid - 4m/3), mirrored about s = 1/2
    (the first steps are d / 27, 7 d / 27 and 19 d / 27 at m = 3). On equal steps the first segment takes
    several times its neighbour's time under a jerk limit, and the sampled trajectory's blend at node 1, as wide
    as the shorter of the two (`trajectory.py`), leaves the rows: its samples' jerk reached 1.39x on a straight
    line (1.04x on this grid), and the end ramps' shortfall in s, rescaled over the whole motion, shrinks with
    the first step."""
    m = min(END_GRADING, n_grid // 4)
    if m == 0:
        return uniform_grid(n_grid)
    d = 1.0 / (n_grid - 4 * m / 3)
    k = np.arange(n_grid + 1, dtype=np.float64)
    half = lambda k: np.where(k <= m, d * k**3 / (3 * m * m), d * (k - 2 * m / 3))
    s = np.where(2 * k <= n_grid, half(k), 1.0 - half(n_grid - k))
    s[0], s[-1] = 0.0, 1.0
    return s
