"""Whether a path's torque rows can bind at all: the torque's extremes over the (x, u) that the velocity and
acceleration limits leave at each node, without the rest of the problem (jerk, torque rate, the other nodes),
which only shrinks that set.

At node k the velocity and acceleration rows keep (x, u) in the polygon P_k = {0 <= x <= cap_k, lo <= q' u + q'' x
<= hi} (x = sdot^2, u the path acceleration the rows hold there). The torque (`constraints.torque_quantity`,
first u + second x + rest + root sqrt(x)) is affine in (x, u) but for its root term, which lies between 0 and its
value at the cap: its extremes over P_k are at P_k's vertices. Where they stay below the torque limits (lowered
by their speed slope at the cap) at every node, no torque row binds at any feasible point and its multiplier is
zero: a gradient then needs no pull-back through MJX. `motion_time` compiles that pull-back beside its forward
solve only where this test says that it may be needed (the test is 1-2 ms for one path; the compilation 11-17 s).
"""

from __future__ import annotations

import numpy as np

from .constraints import power_cap, torque_quantity
from .limits import Bounds


def torque_share(dyn, dq, ddq, bounds: Bounds, friction=None) -> float:
    """The largest share of its limit that a joint's torque can reach at some node (B, N+1, dof) or (N+1, dof)
    of the paths (m, c, g `dyn` and q', q'' as the rows have them, in seconds), over P_k: below 1, no torque
    row can bind. inf where some node's polygon is unbounded (no velocity or acceleration limit there)."""
    m, c, g = (np.asarray(a, np.float64).reshape(-1, np.shape(a)[-1]) for a in dyn)
    dq, ddq = (np.asarray(a, np.float64).reshape(m.shape) for a in (dq, ddq))
    torque = torque_quantity(m, c, g, dq, friction)
    a_lo, a_hi = bounds.lower["acceleration"], bounds.upper["acceleration"]
    t_lo, t_hi = bounds.lower["torque"], bounds.upper["torque"]
    # (n,): the velocity rows' cap, qd = q' sqrt(x)
    cap = power_cap(dq, bounds.lower["velocity"], bounds.upper["velocity"], 0.5)
    # bounded where x is capped and some joint with finite acceleration limits moves (its row bounds u)
    holds = np.isfinite(a_lo) & np.isfinite(a_hi) & (dq != 0)
    if not np.all(np.isfinite(cap) & np.any(holds, axis=-1)):
        return float("inf")
    hi, lo = _extremes(torque, dq, ddq, cap, a_lo, a_hi, holds)
    reach = np.sqrt(cap)[:, None]
    if torque.root is not None:  # the damping's b q' sqrt(x): between 0 and its value at the cap
        hi, lo = hi + np.maximum(torque.root * reach, 0.0), lo + np.minimum(torque.root * reach, 0.0)
    if bounds.slope is not None:  # the limit, lowered by k |q'| sqrt(x): at most by its value at the cap
        drop = bounds.slope * np.abs(dq) * reach
        hi, lo = hi + drop, lo - drop
    with np.errstate(divide="ignore", invalid="ignore"):
        share = np.maximum(np.where(t_hi > 0, hi / t_hi, 0.0), np.where(t_lo < 0, lo / t_lo, 0.0))
    return float(np.max(share, initial=0.0))


def _extremes(quantity, dq, ddq, cap, a_lo, a_hi, holds):
    """(max, min) (n, dof) of quantity.first u + second x + rest over the polygons P_k (`holds`: which joints'
    acceleration rows count), from their vertices: the ends of each edge's part inside the other half-planes."""
    n = len(dq)
    zeros, ones = np.zeros((n, 1)), np.ones((n, 1))
    # the half-planes a x + b u <= e: x >= 0, x <= cap, lo <= q' u + q'' x <= hi (a joint that does not hold: 0 <= 1)
    a = np.concatenate([-ones, ones, ddq * holds, -ddq * holds], axis=1)
    b = np.concatenate([zeros, zeros, dq * holds, -dq * holds], axis=1)
    e = np.concatenate([zeros, cap[:, None], np.where(holds, a_hi, 1.0), np.where(holds, -a_lo, 1.0)], axis=1)
    norm = np.hypot(a, b)
    edge = norm > 0
    norm = np.where(edge, norm, 1.0)
    a, b, e = a / norm, b / norm, e / norm
    # edge l: the points (x, u) = e_l (a_l, b_l) + t (-b_l, a_l); half-plane m holds where t g_lm <= h_lm
    grad = a[:, None, :] * -b[:, :, None] + b[:, None, :] * a[:, :, None]  # (n, l, m)
    room = e[:, None, :] - e[:, :, None] * (a[:, None, :] * a[:, :, None] + b[:, None, :] * b[:, :, None])
    tol = 1e-9 * (1.0 + np.abs(e[:, None, :]))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = room / grad
    parallel = np.abs(grad) < 1e-12
    t_lo = np.max(np.where(~parallel & (grad < 0), t, -np.inf), axis=-1)  # (n, l)
    t_hi = np.min(np.where(~parallel & (grad > 0), t, np.inf), axis=-1)
    inside = edge & (t_lo <= t_hi + 1e-12) & np.all(~parallel | (room >= -tol), axis=-1)
    inside &= np.isfinite(t_lo) & np.isfinite(t_hi)
    inside = np.tile(inside, 2)
    # (n, 2 l): the vertices; the others' t at 0 (an edge that holds nothing has an infinite end)
    ts = np.where(inside, np.concatenate([t_lo, t_hi], axis=1), 0.0)
    x = np.tile(e * a, 2) - ts * np.tile(b, 2)
    u = np.tile(e * b, 2) + ts * np.tile(a, 2)
    value = quantity.first[:, None] * u[..., None] + quantity.second[:, None] * x[..., None] + quantity.rest[:, None]
    return (np.max(np.where(inside[..., None], value, -np.inf), axis=1),
            np.min(np.where(inside[..., None], value, np.inf), axis=1))
