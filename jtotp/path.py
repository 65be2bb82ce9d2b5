"""Geometric paths q(s), s in [0, 1]: the C2 cubic spline through waypoints, or samples on a grid.

The spline equals `scipy.interpolate.CubicSpline(knots, waypoints, bc_type=bc_type, axis=0)`; it is written in
JAX so that q, q', q'' on the grid are differentiable in the waypoints (and the knots) and vmap over paths.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ._array import xp_of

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


def chord_knots(waypoints: jax.Array) -> jax.Array:
    """Normalised cumulative chord length (Euclidean, joint space) of `waypoints` (W, dof) -> (W,).

    A zero-length path (all waypoints equal) gets uniform knots.
    """
    sq = jnp.sum(jnp.diff(waypoints, axis=0) ** 2, axis=-1)
    seg = jnp.where(sq > 0, jnp.sqrt(jnp.where(sq > 0, sq, 1.0)), 0.0)  # finite derivative at repeated waypoints
    cum = jnp.concatenate([jnp.zeros(1, seg.dtype), jnp.cumsum(seg)])
    total = cum[-1]
    uniform = jnp.linspace(0.0, 1.0, waypoints.shape[0], dtype=seg.dtype)
    knots = jnp.where(total > 0, cum / jnp.where(total > 0, total, 1.0), uniform)
    return knots.at[-1].set(1.0)  # exactly, whatever the rounding of the sum


def _slope_system(knots: jax.Array, y: jax.Array, bc_type: str) -> tuple[jax.Array, jax.Array]:
    """The linear system A m = r for the spline's slopes m (W, dof) at the knots (C2 continuity + ends)."""
    w = knots.shape[0]
    h = jnp.diff(knots)
    secant = jnp.diff(y, axis=0) / h[:, None]
    a = jnp.zeros((w, w), y.dtype)
    r = jnp.zeros_like(y)
    if w > 2:
        i = np.arange(1, w - 1)
        # C2 at interior knot i: h_i m_{i-1} + 2 (h_{i-1} + h_i) m_i + h_{i-1} m_{i+1} = 3 (h_i s_{i-1} + h_{i-1} s_i)
        a = a.at[i, i - 1].set(h[i]).at[i, i].set(2 * (h[i - 1] + h[i])).at[i, i + 1].set(h[i - 1])
        r = r.at[i].set(3 * (h[i][:, None] * secant[i - 1] + h[i - 1][:, None] * secant[i]))
    if bc_type == "clamped":
        a = a.at[0, 0].set(1.0).at[w - 1, w - 1].set(1.0)
    elif bc_type == "natural" or (bc_type == "not-a-knot" and w == 2):
        # q''(end) = 0; for two waypoints not-a-knot is the straight line, which this also gives
        a = a.at[0, 0].set(2.0).at[0, 1].set(1.0).at[w - 1, w - 2].set(1.0).at[w - 1, w - 1].set(2.0)
        r = r.at[0].set(3 * secant[0]).at[w - 1].set(3 * secant[-1])
    elif w == 3:
        # not-a-knot with three waypoints: the single parabola through them (q'' equal at both ends)
        a = a.at[0, 0].set(1.0).at[0, 1].set(1.0).at[2, 1].set(1.0).at[2, 2].set(1.0)
        r = r.at[0].set(2 * secant[0]).at[2].set(2 * secant[1])
    else:
        # not-a-knot: q''' continuous across the second and the second-to-last knots
        h0, h1, hm, hp = h[0], h[1], h[-1], h[-2]
        a = a.at[0, 0].set(h1).at[0, 1].set(h0 + h1)
        r = r.at[0].set(((h0 + 2 * (h0 + h1)) * h1 * secant[0] + h0**2 * secant[1]) / (h0 + h1))
        a = a.at[w - 1, w - 2].set(hm + hp).at[w - 1, w - 1].set(hp)
        r = r.at[w - 1].set((hm**2 * secant[-2] + (2 * (hp + hm) + hm) * hp * secant[-1]) / (hp + hm))
    return a, r


def spline_coefficients(knots: jax.Array, waypoints: jax.Array, bc_type: str = "not-a-knot") -> jax.Array:
    """Polynomial coefficients (W-1, 4, dof) of the cubic spline; segment i is sum_p c[i, p] (s - knots[i])**p."""
    if bc_type not in BC_TYPES:
        raise ValueError(f"bc_type: expected one of {BC_TYPES}, got {bc_type!r}")
    a, r = _slope_system(knots, waypoints, bc_type)
    m = jnp.linalg.solve(a, r)
    h = jnp.diff(knots)[:, None]
    secant = jnp.diff(waypoints, axis=0) / h
    c2 = (3 * secant - 2 * m[:-1] - m[1:]) / h
    c3 = (m[:-1] + m[1:] - 2 * secant) / h**2
    return jnp.stack([waypoints[:-1], m[:-1], c2, c3], axis=1)


def evaluate_spline(knots, coeffs, s) -> SampledPath:
    """q, q', q'', q''' of the spline at the points `s` (N+1,): numpy in, numpy out (the dense samples on the
    host, no dispatch per operation); jax arrays in, jax out (traced in the batched stages)."""
    xp = xp_of(knots, coeffs, s)
    seg = xp.clip(xp.searchsorted(knots, s, side="right") - 1, 0, knots.shape[0] - 2)
    c = coeffs[seg]  # (N+1, 4, dof)
    d = (s - knots[seg])[:, None]
    q = c[:, 0] + d * (c[:, 1] + d * (c[:, 2] + d * c[:, 3]))
    dq = c[:, 1] + d * (2 * c[:, 2] + 3 * d * c[:, 3])
    ddq = 2 * c[:, 2] + 6 * d * c[:, 3]
    dddq = 6 * c[:, 3]
    return SampledPath(s=s, q=q, dq=dq, ddq=ddq, dddq=dddq)


def sample_spline(waypoints: jax.Array, s: jax.Array, knots: jax.Array | None = None,
                  bc_type: str = "not-a-knot") -> SampledPath:
    """The spline through `waypoints` (W, dof), knots default to chord length, sampled at `s` (N+1,)."""
    if knots is None:
        knots = chord_knots(waypoints)
    return evaluate_spline(knots, spline_coefficients(knots, waypoints, bc_type), s)


def uniform_grid(n_grid: int) -> np.ndarray:
    return np.linspace(0.0, 1.0, n_grid + 1)
