"""A cheap estimate of the jerk-free optimum, in JAX, for one path's packed rows: where to choose lazy rows.

Without third-order rows every row couples two neighbouring nodes, lo <= p x_k + q x_{k+1} <= hi. TOPP-RA's two
passes estimate the fastest profile: a backward pass bounds each x_k by what can still be brought to rest, K_k =
[L_k, U_k] with K_N = {0}, and a forward pass from x_0 = 0 takes the largest x_{k+1} in K_{k+1} that node k's rows
allow. This is not the LP's optimum. Where a row couples both nodes with the same sign, a greedy x_k can force a
dip at x_{k+1} (seen: x at its floor 1e-9 between 0.34 and 0.14): with exact sets the profile was 0.03-4% slower
than the LP's on the bundled robot's paths. And the backward pass leaves out the bounds of node k's rows among
themselves (the maximum velocity curve: every pair of rows, O(S^2) per node: 0.35 against 0.1 ms per path on one
core, for 1.5 Newton steps, about 75 us, fewer), so where that curve binds the estimate may violate rows. It
chooses which rows the jerk-free subproblem keeps in its Newton systems (`ipm._open`; the lazy rounds then correct
the choice), and, lifted off its dips and scaled into the rows, it is a start of that subproblem
(`ipm._interior_start`). At this point instead of a quarter of the velocity cap, the subproblem needs fewer
rounds (measured on 256 paths: 34 -> 24 Newton steps on average at jerk 1000, 39 -> 28 at jerk 100); as a start
too, 6-8 fewer again (24.4 -> 18.0 and 27.7 -> 19.7).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _bounds(c, d):
    """(lower, upper) on x from the half-planes c x <= d (absent ones: d = inf): over all entries of 1-D arrays,
    else for each x of the last axis."""
    r, axes = d / jnp.where(c == 0, 1.0, c), tuple(range(max(c.ndim - 1, 1)))
    return jnp.max(jnp.where(c < 0, r, -jnp.inf), axis=axes), jnp.min(jnp.where(c > 0, r, jnp.inf), axis=axes)


def jerk_free_estimate(G, lo, hi, cap, xmin, ends=None, share=None, start_set=False):
    """The estimate x (N+1,) for second-order row sets lo <= G . (x_{c-1}, x_c, x_{c+1}) <= hi centred at the
    nodes c (G (3, S, N+1), lo and hi (S, N+1); rows at c < N on (x_c, x_{c+1}), at N on x_{N-1}), the interior
    bounds xmin <= x <= cap and x_0 = x_N = 0, or with `ends` (2,) the fixed x_0, x_N of moving ends (the
    backward pass from K_N = {x_N}, the forward one from x_0). It may be infinite (e.g. without velocity limits).
    `share` (None: the largest x_{k+1}): the forward pass takes x_{k+1} that share of the way up its interval
    instead, strictly inside every row where the interval is not a point: a start for the interior-point
    solver (where the maximum velocity curve binds, see above, the interval may be empty: then it is no start).
    With `start_set`, also K_0 = (L_0, U_0): it holds every x_0 from which the end state can be reached under
    these rows (it leaves rows out, never adds any), so an x_0 outside it proves the rows infeasible."""
    n1 = cap.shape[0]
    inner = (jnp.arange(n1) > 0) & (jnp.arange(n1) < n1 - 1)
    zero = jnp.zeros(())
    e0, en = (zero, zero) if ends is None else (ends[0], ends[-1])
    fixed = 0.0 if ends is None else jnp.zeros(n1).at[0].set(e0).at[-1].set(en)
    # pair k = (x_k, x_{k+1}), k < N: set j bounds x_{k+1} between gl_j - a_j x_k and gu_j - a_j x_k if q_j != 0,
    # and bounds x_k alone if q_j = 0
    p, q, rlo, rhi = G[1, :, :-1], G[2, :, :-1], lo[:, :-1], hi[:, :-1]
    free = q == 0
    qs = jnp.where(free, 1.0, q)
    a = p / qs
    gu = jnp.where(free, jnp.inf, jnp.where(q > 0, rhi, rlo) / qs)  # +inf / -inf: that side is no row
    gl = jnp.where(free, -jnp.inf, jnp.where(q > 0, rlo, rhi) / qs)
    no = jnp.inf * jnp.ones_like(p)
    x_lo, x_hi = _bounds(jnp.stack([p, -p]), jnp.where(free, jnp.stack([rhi, -rlo]), jnp.stack([no, no])))
    x_lo = jnp.maximum(x_lo, jnp.where(inner, xmin, fixed)[:-1])
    x_hi = jnp.minimum(x_hi, jnp.where(inner, cap, fixed)[:-1])
    # the rows centred at N bound x_{N-1} alone (x_N fixed: 0, or a moving end's, whose term moves to the bounds)
    end_hi_rhs, end_lo_rhs = (hi[:, -1], lo[:, -1]) if ends is None else (hi[:, -1] - G[1, :, -1] * en,
                                                                          lo[:, -1] - G[1, :, -1] * en)
    end_lo, end_hi = _bounds(jnp.concatenate([G[0, :, -1], -G[0, :, -1]]), jnp.concatenate([end_hi_rhs, -end_lo_rhs]))
    x_lo, x_hi = x_lo.at[-1].max(end_lo), x_hi.at[-1].min(end_hi)

    def backward(k_next, node):
        low, up = k_next  # K_{k+1}
        a_k, gu_k, gl_k, x_lo_k, x_hi_k = node
        # gl_j - a_j x <= up and low <= gu_j - a_j x
        lo1, hi1 = _bounds(jnp.concatenate([-a_k, a_k]), jnp.concatenate([up - gl_k, gu_k - low]))
        k_now = jnp.maximum(x_lo_k, lo1), jnp.minimum(x_hi_k, hi1)
        return k_now, k_now

    _, (low, up) = jax.lax.scan(backward, (en, en), (a.T, gu.T, gl.T, x_lo, x_hi), reverse=True)
    last = jnp.zeros(1) if ends is None else en[None]
    low, up = jnp.concatenate([low, last]), jnp.concatenate([up, last])  # K_0..K_N

    def forward(x, node):
        a_k, gu_k, gl_k, low_next, up_next = node
        top = jnp.minimum(up_next, jnp.min(gu_k - a_k * x))
        bottom = jnp.maximum(low_next, jnp.max(gl_k - a_k * x))
        if share is None:
            y = jnp.maximum(top, bottom)  # where they cross: the lower ends
        else:
            y = jnp.where(top > bottom, bottom + share * (top - bottom), bottom)
        return y, y

    _, x = jax.lax.scan(forward, e0, (a.T, gu.T, gl.T, low[1:], up[1:]))
    if ends is None:
        out = jnp.concatenate([jnp.zeros(1), x[:-1], jnp.zeros(1)])
    else:
        out = jnp.concatenate([e0[None], x[:-1], en[None]])
    return (out, (low[0], up[0])) if start_set else out
