"""Constraint rows of the discretised problem, in the variables x_k = sdot_k^2, k = 0..N.

Velocity and the boundary ramps of acceleration are exact bounds on single x_k; acceleration is linear in
(x_k, x_{k+1}); jerk is linear in (x_k, x_{k+1}, x_{k+2}) over the nonlinear mean step h_k (see `timing`). A node's acceleration
is two-valued, qdd_k^+ with u_k (the paper's, `acceleration_terms`) and qdd_k^- with u_{k-1}: the paper's jerk
rows difference the qdd^+; `left_jerk_terms` gives the same rows for the qdd^-.
The functions take numpy or jax arrays with any leading batch dimensions: path arrays are (..., N+1, dof),
the grid steps delta (N,), bounds (..., dof).
"""

from __future__ import annotations

from ._array import xp_of


def acceleration_terms(dq, ddq, delta):
    """qdd_k = a_self_k x_k + a_other_k x_{k+1} (k < N) and qdd_N = a_other_N x_{N-1} (u_{N-1} at the end node).

    Returns a_self, a_other, each (..., N+1, dof); a_self_N multiplies x_N = 0.
    """
    xp = xp_of(dq, ddq)
    step = xp.concatenate([delta, delta[-1:]])
    half = dq / (2 * step)[:, None]
    a_self = xp.concatenate([ddq[..., :-1, :] - half[..., :-1, :], ddq[..., -1:, :] + half[..., -1:, :]], axis=-2)
    a_other = xp.concatenate([half[..., :-1, :], -half[..., -1:, :]], axis=-2)
    return a_self, a_other


def jerk_terms(a_self, a_other):
    """Coefficients of qdd_{k+1} - qdd_k on (x_k, x_{k+1}, x_{k+2}), k = 0..N-2: (..., N-1, 3, dof)."""
    xp = xp_of(a_self, a_other)
    return xp.stack([-a_self[..., :-2, :], a_self[..., 1:-1, :] - a_other[..., :-2, :], a_other[..., 1:-1, :]],
                    axis=-2)


def left_jerk_terms(first, second, delta):
    """The jerk rows of the accelerations from the left: qdd_k^- = second_k x_k + first_k u_{k-1} (k >= 1) is the
    acceleration at node k with the previous segment's sddot (q', q'' for joint accelerations; m, c for torques).
    Coefficients of qdd_{k+2}^- - qdd_{k+1}^- on (x_k, x_{k+1}, x_{k+2}), k = 0..N-2: (..., N-1, 3, dof)."""
    xp = xp_of(first, second)
    half = first[..., 1:, :] / (2 * delta)[:, None]  # nodes 1..N
    own, prev = second[..., 1:, :] + half, -half  # qdd_k^- = own_k x_k + prev_k x_{k-1}
    return xp.stack([-prev[..., :-1, :], prev[..., 1:, :] - own[..., :-1, :], own[..., 1:, :]], axis=-2)


def power_cap(coef, lower, upper, power):
    """Largest x >= 0 with lower <= coef * x**power <= upper (lower < 0 < upper); min over joints (last axis)."""
    xp = xp_of(coef, lower, upper)
    pos, neg = coef > 0, coef < 0
    bound = xp.where(pos, upper / xp.where(pos, coef, 1.0), xp.where(neg, lower / xp.where(neg, coef, -1.0), xp.inf))
    finite = xp.isfinite(bound)  # keep inf out of the power, so that derivatives stay finite
    return xp.min(xp.where(finite, xp.where(finite, bound, 1.0) ** (1.0 / power), xp.inf), axis=-1)


def velocity_cap(dq, lower, upper):
    """x_k <= cap_k from lower <= q'_k sdot_k <= upper: (..., N+1)."""
    return power_cap(dq, lower[..., None, :], upper[..., None, :], 0.5)


def boundary_caps(a_self, a_other, delta, lower, upper, second_last=True):
    """Caps (...,) on x_1 and on x_{N-1} from the ramps from and to rest at the ends, exact (no linearisation).

    For jerk: |qdd_0| <= j dt_0 / 2 with qdd_0 = a_other_0 x_1 and dt_0 = 2 Delta_0 / sqrt(x_1) reads
    lower <= (a_other_0 / Delta_0) x_1^(3/2) <= upper; the end rows on qdd_{N-1} = a_self_{N-1} x_{N-1} (if
    `second_last`) and qdd_N = a_other_N x_{N-1} likewise bound x_{N-1}. For torque rate the same terms of the
    torque rows (m u at the end nodes) give |m_0 u_0|, |m_N u_{N-1}| <= r dt / 2.
    """
    xp = xp_of(a_self, a_other)
    first = power_cap(a_other[..., 0, :] / delta[0], lower, upper, 1.5)
    last = power_cap(a_other[..., -1, :] / delta[-1], lower, upper, 1.5)
    if second_last:
        last = xp.minimum(last, power_cap(a_self[..., -2, :] / delta[-1], lower, upper, 1.5))
    return first, last
