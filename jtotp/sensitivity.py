"""d(motion time)/d(waypoints, limits): the envelope theorem on the converged SLP, through `jax.custom_jvp`.

The forward pass runs the retimer on the host (`jax.pure_callback`) and returns arrays only: T, the status, the
optimal profile x* and the KKT multipliers mu (taken from an LP whose objective is grad T(x*), so they refer to
T). At a KKT point, dT*/dtheta = d/dtheta sum_i mu_i G_i(x*, theta), where G_i <= 0 are the constraints written
here in JAX (spline -> q', q'' -> MJX coefficients -> rows), with x* and mu held constant. The tangent is linear in
dtheta, so jvp, grad, jacfwd, jit and vmap all work.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

import jax
import jax.numpy as jnp

from . import path as path_mod
from . import rows, timing
from .limits import KINDS, Limits
from .result import Status
from .retime import MULTIPLIER_SHAPES, _check_knots, _grid, solve_batch


def _bounds(limits: Limits, dof: int) -> dict:
    """(lower, upper) jax arrays (dof,) per limited kind; differentiable in the limits."""
    out = {}
    for kind in KINDS:
        v = getattr(limits, kind)
        if v is None:
            continue
        if isinstance(v, tuple):
            lo, hi = (jnp.broadcast_to(jnp.asarray(a, jnp.float64), (dof,)) for a in v)
        else:
            hi = jnp.broadcast_to(jnp.asarray(v, jnp.float64), (dof,))
            lo = -hi
        out[kind] = (lo, hi)
    return out


def _finite(a):
    return jnp.where(jnp.isfinite(a), a, 0.0)


def _pair(mu, value, lo, hi):
    """mu[0] (value - upper) + mu[1] (lower - value), with infinite bounds (and their zero multipliers) left out."""
    return jnp.sum(mu[0] * (value - _finite(hi))) + jnp.sum(mu[1] * (_finite(lo) - value))


def lagrangian(waypoints, limits: Limits, x, mu: dict, *, s, knots, bc_type, boundary_jerk, m_end=None):
    """sum_i mu_i G_i(x, theta) for one path (W, dof) in seconds, x (N+1,) and mu constants, except the torque
    values' terms (`_batch_lagrangian` adds them); with torque-rate limits, `m_end` (2, dof) is M q' at the end
    nodes (`_dynamics`)."""
    delta = jnp.asarray(np.diff(s))
    k = path_mod.chord_knots(waypoints) if knots is None else jnp.asarray(knots)
    p = path_mod.evaluate_spline(k, path_mod.spline_coefficients(k, waypoints, bc_type), jnp.asarray(s))
    dof = waypoints.shape[-1]
    b = _bounds(limits, dof)
    x_next = jnp.concatenate([x[1:], x[-2:-1]])
    h = timing.mean_steps(timing.segment_times(x, delta))[:, None]
    i = jnp.arange(len(s) - 2)
    x3 = jnp.stack([x[i], x[i + 1], x[i + 2]], axis=1)

    a_self, a_other = rows.acceleration_terms(p.dq, p.ddq, delta)
    cap = jnp.full(len(s), jnp.inf)
    if "velocity" in b:
        cap = jnp.minimum(cap, rows.velocity_cap(p.dq, *b["velocity"]))
    total = 0.0
    if "acceleration" in b:
        total += _pair(mu["acceleration"], a_self * x[:, None] + a_other * x_next[:, None], *b["acceleration"])
    if "jerk" in b:
        value = jnp.einsum("kij,ki->kj", rows.jerk_terms(a_self, a_other), x3)
        total += _pair(mu["jerk"], value, b["jerk"][0] * h, b["jerk"][1] * h)
        if boundary_jerk:
            first, last = rows.boundary_caps(a_self, a_other, delta, *b["jerk"])
            cap = cap.at[1].min(first).at[-2].min(last)
    # the torque values enter through `torque_weights` . tau (`_batch_lagrangian`); here are the bound terms
    if "torque" in b:
        total += jnp.sum(-mu["torque"][0] * _finite(b["torque"][1]) + mu["torque"][1] * _finite(b["torque"][0]))
    if "torque_rate" in b:
        lo, hi = b["torque_rate"]
        total += jnp.sum(-mu["torque_rate"][0] * hi * h + mu["torque_rate"][1] * lo * h)
        # the end ramps |m_0 u_0|, |m_N u_{N-1}| <= r dt / 2 bound x_1, x_{N-1}
        ends = jnp.stack([0, len(s) - 1])
        m_full = jnp.zeros((len(s), dof)).at[ends].set(m_end / (2 * delta[jnp.stack([0, -1])])[:, None])
        first, last = rows.boundary_caps(m_full, m_full, delta, lo, hi, second_last=False)
        cap = cap.at[1].min(first).at[-2].min(last)
    return total + jnp.sum(mu["cap"] * (x - _finite(cap)))


@dataclasses.dataclass(frozen=True)
class _Static:
    """What the Lagrangian needs besides arrays; hashable, so that its compilation is cached."""

    s: tuple
    knots: tuple | None
    bc_type: str
    boundary_jerk: bool
    treedef: object
    robot_key: str | None  # `Robot.key`: robots of one model share the compilation
    robot: object = dataclasses.field(compare=False)

    def kwargs(self):
        return dict(s=np.asarray(self.s), knots=None if self.knots is None else np.asarray(self.knots),
                    bc_type=self.bc_type, boundary_jerk=self.boundary_jerk)


def _lagrangian_tangent(theta, dtheta, x, mu, ok, static: _Static):
    """d/dtheta of each path's Lagrangian along dtheta, as gradient . dtheta with the per-path gradients from one
    jitted VJP (cached across calls; the dot product is linear in dtheta, so grad, jvp and jacfwd all use it).
    Paths are the leading axis of waypoints, x, mu and ok (added here for a single path)."""
    (waypoints, leaves), (dw, dleaves) = theta, dtheta
    single = waypoints.ndim == 2
    if single:
        waypoints, dw, x, mu, ok = (jax.tree_util.tree_map(lambda a: a[None], v) for v in (waypoints, dw, x, mu, ok))
    limits = jax.tree_util.tree_unflatten(static.treedef, leaves)
    kinds = frozenset(k for k in ("torque", "torque_rate") if static.robot is not None and getattr(limits, k) is not None)
    found = _active_nodes(torque_weights(mu, kinds), ok) if kinds else None
    nodes, keep = found if found is not None else (None, None)
    g_w, g_leaves = _gradients(waypoints, leaves, x, mu, ok, nodes, keep, static, kinds)
    out = jnp.sum(g_w * dw, axis=(-1, -2))
    for g, d in zip(g_leaves, dleaves):
        out = out + jnp.sum((g * d).reshape(g.shape[0], -1), axis=1)
    return out[0] if single else out


@functools.partial(jax.jit, static_argnames=("static", "kinds"))
def _gradients(waypoints, leaves, x, mu, ok, nodes, keep, static, kinds):
    """Per-path gradients of the Lagrangian: wrt each path's waypoints (B, W, dof) and, with the limits
    broadcast to one copy per path, wrt each path's limits (B, *leaf)."""
    per_path = [jnp.broadcast_to(leaf, (waypoints.shape[0],) + leaf.shape) for leaf in leaves]
    total = lambda w, lv: jnp.sum(_batch_lagrangian(w, lv, x, mu, ok, nodes, keep, static, kinds))
    return jax.grad(total, argnums=(0, 1))(waypoints, per_path)


def _batch_lagrangian(waypoints, leaves, x, mu, ok, nodes, keep, static: _Static, kinds):
    """Each path's Lagrangian (B,): the per-path rows plus w . tau from the MJX torque term. `leaves` carry a
    leading path axis (one copy of the limits per path)."""
    # a failed path (NaN waypoints, ...) is replaced by a harmless one: zero gradient, never NaN
    safe = jnp.where(ok[..., None, None], waypoints, jnp.linspace(0.0, 1.0, waypoints.shape[-2])[:, None])
    tau, m_end = _dynamics(safe, x, static, kinds, nodes) if kinds else (None, None)
    one = lambda w, lv, xb, mb, me: lagrangian(w, jax.tree_util.tree_unflatten(static.treedef, lv), xb, mb, m_end=me,
                                               **static.kwargs())
    total = jax.vmap(one)(safe, leaves, x, mu, m_end)
    if kinds:
        w = torque_weights(mu, kinds) * ok[:, None, None]
        if nodes is None:
            return total + jnp.sum(w * tau, axis=(-1, -2))
        b, k = nodes
        per_node = jnp.sum(w[b, k] * keep[:, None] * tau, axis=-1)  # padding copies carry no weight
        total = total + jax.ops.segment_sum(per_node, jnp.asarray(b), num_segments=waypoints.shape[0])
    return total


def torque_weights(mu: dict, kinds) -> jax.Array:
    """w (..., N+1, dof) with sum_i mu_i G_i = w . tau + (terms without tau) for the torque and torque-rate rows."""
    w = 0.0
    if "torque" in kinds:
        w = w + mu["torque"][..., 0, :, :] - mu["torque"][..., 1, :, :]
    if "torque_rate" in kinds:
        r = mu["torque_rate"][..., 0, :, :] - mu["torque_rate"][..., 1, :, :]  # rows k: tau_{k+1} - tau_k
        pad = jnp.zeros(r.shape[:-2] + (1, r.shape[-1]))
        w = w + jnp.concatenate([pad, r, pad], axis=-2) - jnp.concatenate([r, pad, pad], axis=-2)
    return w


def _node_states(waypoints, x, static: "_Static"):
    """q, v = q' sdot, a = q'' x + q' u, and q' at the nodes of one path, for x (and u) fixed."""
    kw = static.kwargs()
    s, delta = jnp.asarray(kw["s"]), jnp.asarray(np.diff(kw["s"]))
    k = path_mod.chord_knots(waypoints) if kw["knots"] is None else jnp.asarray(kw["knots"])
    p = path_mod.evaluate_spline(k, path_mod.spline_coefficients(k, waypoints, static.bc_type), s)
    u = jnp.diff(x) / (2 * delta)
    u = jnp.concatenate([u, u[-1:]])
    return p.q, p.dq * jnp.sqrt(x)[:, None], p.ddq * x[:, None] + p.dq * u[:, None], p.dq


def _dynamics(waypoints, x, static: "_Static", kinds, nodes=None):
    """What the Lagrangian needs of the dynamics, from one inverse-dynamics call (one traced MJX: its reverse mode
    is most of the gradient's compile time): tau (B, N+1, dof) at every node, or (n, dof) at `nodes` (concrete (b, k)
    index arrays, padded: the nodes where w != 0); and, with torque-rate limits, M q' (B, 2, dof) at the end nodes,
    from tau(q, 0, q') - tau(q, 0, 0) (else None)."""
    q, v, a, dq = jax.vmap(lambda wb, xb: _node_states(wb, xb, static))(waypoints, x)
    n_paths, dof = waypoints.shape[0], waypoints.shape[-1]
    flat = lambda arr: arr.reshape(-1, dof)
    if nodes is None:
        states = [flat(q), flat(v), flat(a)]
    else:
        b, k = nodes
        states = [q[b, k], v[b, k], a[b, k]]
    n = states[0].shape[0]
    if "torque_rate" in kinds:
        q_end, dq_end = flat(q[:, [0, -1]]), flat(dq[:, [0, -1]])
        zero = jnp.zeros_like(q_end)
        extra = ((q_end, q_end), (zero, zero), (dq_end, zero))  # (q, 0, q') and (q, 0, 0) at the ends
        states = [jnp.concatenate([st, *more]) for st, more in zip(states, extra)]
    tau = static.robot.inverse_function(*states)
    m_end = None
    if "torque_rate" in kinds:
        e = len(q_end)
        m_end = (tau[n:n + e] - tau[n + e:]).reshape(n_paths, 2, dof)
    tau = tau[:n]
    return (tau.reshape(q.shape) if nodes is None else tau), m_end


def _active_nodes(w, ok):
    """(b, k) of the nodes with w != 0 on OK paths, padded (with weight-0 copies) to a power of two; or None
    when w is not concrete (under jit or vmap): then every node is evaluated."""
    try:
        w = np.asarray(w)
        ok = np.asarray(ok)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None
    active = np.argwhere(np.any(w != 0, axis=-1) & ok[:, None])
    size = 1 << max(3, int(np.ceil(np.log2(max(len(active), 1)))))
    if size >= w.shape[0] * w.shape[1]:
        return None
    pad = np.zeros((size - len(active), 2), int)  # node (0, 0) again; its copies get weight 0 below
    idx = np.concatenate([active, pad])
    keep = np.concatenate([np.ones(len(active), bool), np.zeros(len(pad), bool)])
    return (idx[:, 0], idx[:, 1]), keep


def motion_time(waypoints, limits: Limits, robot=None, knots=None, n_grid: int = 100, boundary_jerk: bool = True,
                *, grid=None, bc_type: str = "not-a-knot", has_aux: bool = False, tol: float = 1e-9,
                max_iter: int = 100, workers: int | None = None, backend=None):
    """The optimal motion time T, () for one path (W, dof) or (B,) for a batch, differentiable in the waypoints
    (all of them, endpoints included) and in the limits (array fields of `limits`).

    The gradient is the envelope theorem's at the optimum found: exact where the active set is locally constant;
    where it changes, one element of the subdifferential. With jerk or torque-rate limits the problem is not
    convex and x* is a local KKT point: the gradient is that of the local optimum found. Default knots are the
    chord length of the waypoints and are differentiated with them. A path that is not OK has gradient 0;
    with `has_aux=True` the per-path `Status` codes come too: `(T, status)`. Needs `jax_enable_x64`.
    `backend` ("highs", "ipm" or a backend object) solves the forward problems and gives the multipliers.
    """
    if not jax.config.jax_enable_x64:
        raise ValueError("motion_time needs float64: call jax.config.update('jax_enable_x64', True) first")
    if bc_type not in path_mod.BC_TYPES:
        raise ValueError(f"bc_type: expected one of {path_mod.BC_TYPES}, got {bc_type!r}")
    if not isinstance(limits, Limits):
        raise ValueError(f"limits: expected a jtotp.Limits, got {type(limits).__name__}")
    if limits.per_path:
        raise ValueError("motion_time: limits are one set for every path ((dof,) arrays); for limits per path, "
                         "jax.vmap motion_time over the paths and their limits")
    s = _grid(n_grid, grid)
    wp = jnp.asarray(waypoints, jnp.float64)
    if wp.ndim not in (2, 3):
        raise ValueError(f"waypoints: expected shape (W, dof) or (B, W, dof), got {wp.shape}")
    knots = _check_knots(knots, wp.shape[-2])
    if robot is not None and limits.torque is None:
        limits = limits.replace(torque=robot.limits.torque)
    leaves, treedef = jax.tree_util.tree_flatten(limits)
    leaves = [jnp.asarray(leaf, jnp.float64) for leaf in leaves]
    n1, dof, batch = len(s), wp.shape[-1], wp.shape[:-2]
    shapes = (jax.ShapeDtypeStruct(batch, jnp.float64), jax.ShapeDtypeStruct(batch, jnp.int32),
              jax.ShapeDtypeStruct(batch + (n1,), jnp.float64),
              {k: jax.ShapeDtypeStruct(batch + f(n1, dof), jnp.float64) for k, f in MULTIPLIER_SHAPES.items()})
    host = _Host(wp.ndim, [leaf.ndim for leaf in leaves], treedef, dict(
        knots=knots, n_grid=n_grid, grid=grid, boundary_jerk=boundary_jerk, bc_type=bc_type, robot=robot, tol=tol,
        max_iter=max_iter, workers=workers, backend=backend))
    T, status, x, mu = jax.pure_callback(host, shapes, jax.lax.stop_gradient(wp),
                                         *[jax.lax.stop_gradient(leaf) for leaf in leaves], vmap_method="expand_dims")
    ok = status == int(Status.OK)
    static = _Static(tuple(s.tolist()), None if knots is None else tuple(knots.tolist()), bc_type, boundary_jerk,
                     treedef, None if robot is None else robot.key, robot)


    @jax.custom_jvp
    def envelope(theta, t_star):
        return t_star

    @envelope.defjvp
    def envelope_jvp(primals, tangents):
        theta, t_star = primals
        return t_star, _lagrangian_tangent(theta, tangents[0], x, mu, ok, static)

    T = envelope((wp, leaves), T)
    return (T, status) if has_aux else T


class _Host:
    """The host side of `motion_time`: retimes the (possibly vmapped) inputs and returns arrays only."""

    def __init__(self, wp_ndim, leaf_ndims, treedef, kwargs):
        self.wp_ndim, self.leaf_ndims, self.treedef, self.kwargs = wp_ndim, leaf_ndims, treedef, kwargs

    def __call__(self, wp, *leaves):
        wp = np.asarray(wp)
        leaves = [np.asarray(leaf) for leaf in leaves]
        extra = wp.ndim - self.wp_ndim  # leading axes added by vmap (expand_dims)
        lead = np.broadcast_shapes(wp.shape[:extra], *(leaf.shape[:leaf.ndim - nd]
                                                        for leaf, nd in zip(leaves, self.leaf_ndims)))
        wp = np.broadcast_to(wp, lead + wp.shape[extra:]).reshape((-1,) + wp.shape[extra:])
        leaves = [np.broadcast_to(leaf, lead + leaf.shape[leaf.ndim - nd:]).reshape((-1,) + leaf.shape[leaf.ndim - nd:])
                  for leaf, nd in zip(leaves, self.leaf_ndims)]
        per_path = wp.shape[1:-2]  # () or (B,)
        groups = {}
        for e in range(wp.shape[0]):  # vmapped elements that share limits are solved as one batch
            groups.setdefault(tuple(leaf[e].tobytes() for leaf in leaves), []).append(e)
        n_paths = int(np.prod(per_path, dtype=int))
        out = None
        for members in groups.values():
            lim = jax.tree_util.tree_unflatten(self.treedef, [leaf[members[0]] for leaf in leaves])
            res, mu = solve_batch(wp[members].reshape((-1,) + wp.shape[-2:]), lim, **self.kwargs, duals=True)
            parts = [res.duration, res.status.astype(np.int32), res.x, mu]
            if out is None:
                out = jax.tree_util.tree_map(lambda a: np.zeros((wp.shape[0], n_paths) + a.shape[1:], a.dtype), parts)
            for dst, src in zip(jax.tree_util.tree_leaves(out), jax.tree_util.tree_leaves(parts)):
                dst[members] = src.reshape((len(members), n_paths) + src.shape[1:])
        return tuple(jax.tree_util.tree_map(lambda a: a.reshape(lead + per_path + a.shape[2:]), out))
