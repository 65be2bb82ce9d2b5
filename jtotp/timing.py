"""The time terms of the discretisation and their tangents (all convex in x = sdot^2).

dt_k = 2 Delta_k / (sqrt x_k + sqrt x_{k+1}) is the time of segment k; h_k = (dt_k + dt_{k+1}) / 2 is the mean step
that divides the jerk rows. Both are convex and homogeneous of degree -1/2 in x, so a tangent plane is a valid
under-estimate everywhere. The end nodes are fixed at x_0 = x_N = 0, where the partials are infinite: they are
never differentiated (their partials are returned as 0).

The functions accept numpy arrays (host-side SLP loop, no dispatch cost) or jax arrays (traced, batched).
"""

from __future__ import annotations

from ._array import safe as _safe
from ._array import xp_of as _xp


def segment_times(x, delta):
    """dt (..., N) for x (..., N+1) and Delta (N,); inf where both ends of a segment are at rest."""
    xp = _xp(x)
    r = xp.sqrt(xp.maximum(x, 0.0))
    den = r[..., :-1] + r[..., 1:]
    return xp.where(den > 0, 2 * delta / _safe(xp, den), xp.inf)


def segment_time_partials(x, delta):
    """(d dt_k / d x_k, d dt_k / d x_{k+1}), each (N,); 0 for the fixed end nodes and where x_k = 0."""
    xp = _xp(x)
    r = xp.sqrt(xp.maximum(x, 0.0))
    den2 = _safe(xp, r[:-1] + r[1:]) ** 2
    lead = xp.where(r[:-1] > 0, -delta / (_safe(xp, r[:-1]) * den2), 0.0)
    trail = xp.where(r[1:] > 0, -delta / (_safe(xp, r[1:]) * den2), 0.0)
    zero = xp.zeros(1, dtype=lead.dtype)
    return xp.concatenate([zero, lead[1:]]), xp.concatenate([trail[:-1], zero])


def total_time(x, delta):
    return segment_times(x, delta).sum()


def mean_steps(dt):
    """h_k = (dt_k + dt_{k+1}) / 2, k = 0..N-2 (over the last axis)."""
    return 0.5 * (dt[..., :-1] + dt[..., 1:])


def mean_step_partials(lead, trail):
    """Partials of h_k with respect to (x_k, x_{k+1}, x_{k+2}): (N-1, 3)."""
    xp = _xp(lead)
    return 0.5 * xp.stack([lead[:-1], trail[:-1] + lead[1:], trail[1:]], axis=1)
