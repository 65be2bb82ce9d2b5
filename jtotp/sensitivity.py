"""d(motion time)/d(waypoints, limits): the envelope theorem on the converged SLP, through `jax.custom_jvp`.

The forward pass runs the retimer on the host, directly where the inputs' values are known (a plain call, or
jax.grad / jvp outside a user's jit and vmap), else in a `jax.pure_callback`, and returns arrays only: T, the
status, the optimal profile x* and the KKT multipliers mu (taken from an LP whose objective is grad T(x*), so
they refer to T). At a KKT point, dT*/dtheta = d/dtheta sum_i mu_i G_i(x*, theta), where G_i <= 0 are the
constraints written here in JAX (spline -> q', q'' -> MJX coefficients -> rows), with x* and mu held constant.
The tangent is linear in dtheta, so jvp, grad, jacfwd, jit and vmap all work.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

import jax
import jax.numpy as jnp

from . import _cache, constraints, headroom, timing
from . import ends as ends_mod
from . import path as path_mod
from .limits import KINDS, TOOL_KINDS, Limits, normalise, width
from .result import Status
from .retime import solve_batch
from . import samples as samples_mod
from .samples import check_knots, grid_points, spline_batch, spline_of


def _bounds(limits: Limits, dof: int):
    """(lower, upper): {kind: (1, dof or 1)} jax arrays, +-inf where there is no limit, and the torque limit's
    slope (1, dof) or None; differentiable in the limits."""
    lower, upper = {}, {}
    for kind in KINDS:
        v, cols = getattr(limits, kind), width(kind, dof)
        if v is None:
            lo, hi = jnp.full(cols, -jnp.inf), jnp.full(cols, jnp.inf)
        elif isinstance(v, tuple):
            lo, hi = (jnp.broadcast_to(jnp.asarray(a, jnp.float64), (cols,)) for a in v)
        else:
            hi = jnp.broadcast_to(jnp.asarray(v, jnp.float64), (cols,))
            lo = -hi
        lower[kind], upper[kind] = lo[None], hi[None]
    k = limits.torque_speed_slope
    return lower, upper, None if k is None else jnp.broadcast_to(jnp.asarray(k, jnp.float64), (dof,))[None]


@dataclasses.dataclass(frozen=True)
class _Static:
    """What the Lagrangian needs besides arrays; hashable, so that its compilation is cached."""

    s: tuple
    knots: tuple | None
    bc_type: str
    names: tuple  # the constraint families (`constraints.families`)
    treedef: object
    robot_key: str | None  # `Robot.key`: robots of one model share the compilation
    friction: tuple | None  # the robot's (damping, frictionloss) as tuples (`Robot.friction`), part of the key
    robot: object = dataclasses.field(compare=False, repr=False)  # its key and friction stand for it
    given: tuple = (False,) * 4  # which of `ends.GIVEN` (end speeds, then accelerations) are given, differentiated


def _lagrangian_tangent(theta, dtheta, x, mu, ok, static: _Static, states=None):
    """d/dtheta of each path's Lagrangian along dtheta, as gradient . dtheta with the per-path gradients of
    `_lagrangian_gradients` (compiled programs, cached; the dot product is linear in dtheta, so grad, jvp and
    jacfwd all use it). `states`: the forward solve's samples at these waypoints, or None. Tangents that are
    symbolic zeros (the limits', under a gradient in the waypoints alone) add no operation to the caller's
    differentiation (their gradients are computed all the same, in the one compiled program).
    Paths are the leading axis of waypoints, x, mu and ok (added here for a single path)."""
    (waypoints, leaves, given), (dw, dleaves, dgiven) = theta, dtheta
    batch = waypoints.shape[:-2]
    traced = any(isinstance(v, jax.core.Tracer) for v in jax.tree_util.tree_leaves((waypoints, leaves, given, x, mu)))
    xp = jnp if traced else np  # known primals: numpy, no dispatch into the caller's differentiation
    if not batch:
        waypoints, x, mu, ok, given = (jax.tree_util.tree_map(lambda a: xp.asarray(a)[None], v)
                                       for v in (waypoints, x, mu, ok, given))
    g_w, g_leaves, g_given = _lagrangian_gradients(waypoints, leaves, given, x, mu, ok, static, states)
    out = jnp.zeros(batch)
    for g, d in zip([g_w] + g_leaves + g_given, [dw] + list(dleaves) + list(dgiven)):
        if isinstance(d, jax.custom_derivatives.SymbolicZero):
            continue
        g = g if batch else g[0]
        out = out + jnp.sum(g * d, axis=tuple(range(len(batch), g.ndim)))
    return out


def _lagrangian_gradients(waypoints, leaves, given, x, mu, ok, static: _Static, states=None):
    """Per-path gradients of the Lagrangian: wrt each path's waypoints (B, W, dof), with the limits broadcast to
    one copy per path wrt each path's limits (B, *leaf), and wrt the given end speeds (B,) and accelerations
    (B, dof) (`given`, as `_Static.given` says which).

    In stages, each a program of its own (cached, compiled once): the spline's states q, q', q''; the robot's
    terms (MJX's m, c, g and the tool's v, a, as the solver's rows have them); the Lagrangian's gradient in the
    states and terms (`_term_gradients`, no MJX: what differs between limit sets, families and grids); the terms'
    cotangents pulled back through MJX to the states (`Robot.coefficient_cotangents`: one reverse pass per robot
    model, shared by every gradient of it); and the states' cotangents through the spline to the waypoints.
    `states` (`samples.Samples` of the forward solve, every path OK): its states and robot terms, which are these
    stages' first two, are taken as they are."""
    # jnp here would stage into the caller's differentiation trace: with concrete inputs (no user jit or vmap)
    # the stages run as compiled programs on numpy arrays, and jnp is used only where everything is traced
    traced = any(isinstance(v, jax.core.Tracer) for v in jax.tree_util.tree_leaves((waypoints, leaves, given, x, mu)))
    xp = jnp if traced else np
    # a failed path (NaN waypoints, ...) is replaced by a harmless one: zero gradient, never NaN
    ok = xp.asarray(ok)
    safe = xp.where(ok[..., None, None], waypoints, xp.linspace(0.0, 1.0, waypoints.shape[-2])[:, None])
    s = xp.asarray(static.s)
    knots = None if static.knots is None else xp.asarray(static.knots)
    tool = any(constraints.FAMILIES[name][0] in TOOL_KINDS for name in static.names)
    # concrete infinite tool limits give no rows (`retime`'s rule, `Bounds.has`; the forward solve's samples then
    # hold no tool terms): the gradient needs none, whose program compiled inside the gradient's rule (a process
    # whose MJX coefficients came from the disk cache) was called with too few inputs (a TypeError)
    live = tool and (traced or any(normalise(jax.tree_util.tree_unflatten(static.treedef, list(leaves)),
                                             waypoints.shape[-1]).has(kind) for kind in TOOL_KINDS))
    terms, robot = {}, static.robot
    if states is not None and not traced:
        q, dq, ddq = states.q, states.dq, states.ddq
        if robot is not None:
            terms["dynamics"] = states.dyn
        if live:
            terms["tool"] = states.tool
    else:
        if traced:
            q, dq, ddq = _states_of(safe, s, knots, static.bc_type)
        else:
            p = spline_batch(safe, s, knots, static.bc_type)[2]  # as the forward solve's samples
            q, dq, ddq = p.q, p.dq, p.ddq
        if robot is not None:
            terms["dynamics"] = (robot.inverse_coefficients if traced else robot.coefficients)(q, dq, ddq)
        if live:
            terms["tool"] = (robot.tool_terms if traced else robot.tool_coefficients)(q, dq, ddq)
    if tool and not live:  # zero terms, whose rows' multipliers are zero: they contribute nothing
        terms["tool"] = (np.zeros(q.shape[:-1] + (3,)),) * 2
    g_terms, (g_dq, g_ddq), g_leaves, g_given = _term_gradients(terms, (dq, ddq), leaves, given, x, mu, ok,
                                                                static=static)
    cot = [xp.zeros_like(q), xp.asarray(g_dq), xp.asarray(g_ddq)]
    for name, pull in (("dynamics", "coefficient_cotangents"), ("tool", "tool_cotangents")):
        if name in terms and (name != "tool" or live):
            pulled = getattr(robot, pull)(q, dq, ddq, [xp.asarray(g) for g in g_terms[name]])
            cot = [a + b for a, b in zip(cot, pulled)]
    if traced:
        g_w = _spline_pull_back(safe, *cot, s, knots, static.bc_type)
    else:
        g_w = _cache.in_chunks(_spline_cotangents, _spline_chunk(), [safe, *cot], s, knots, bc_type=static.bc_type)
    return xp.where(ok[..., None, None], g_w, 0.0), list(g_leaves), list(g_given)


def _term_gradient_program(terms, path, leaves, given, x, mu, ok, static):
    """Gradients of the paths' Lagrangians (summed) wrt the robot's terms {name: tuple of (B, N+1, width)}, the
    path's (q', q'') (B, N+1, dof) each, the limits (one copy per path, (B, *leaf)) and the given end states."""
    per_path = [jnp.broadcast_to(leaf, (x.shape[0],) + leaf.shape) for leaf in leaves]
    total = lambda t, p, lv, gv: jnp.sum(_batch_lagrangian(t, p, lv, gv, x, mu, ok, static))
    return jax.grad(total, argnums=(0, 1, 2, 3))(terms, path, per_path, given)


_term_gradients = _cache.Program(_term_gradient_program, "gradient", static_argnames=("static",))


def _states_of(waypoints, s, knots, bc_type):
    """q, q', q'' (B, N+1, dof) each of the paths' splines on s."""
    return jax.vmap(lambda w: _samples(w, s, knots, bc_type))(waypoints)


def _spline_pull_back(waypoints, cq, cdq, cddq, s, knots, bc_type):
    """The states' cotangents (B, N+1, dof) each pulled back through the spline to the waypoints (B, W, dof)."""
    return jax.vjp(lambda w: _states_of(w, s, knots, bc_type), waypoints)[1]((cq, cdq, cddq))[0]


_spline_cotangents = _cache.Program(_spline_pull_back, "spline-vjp", static_argnames=("bc_type",))


def _spline_chunk() -> int:
    """Paths per compiled spline pull-back call, one size for every batch (`_cache.in_chunks`: one compilation,
    and a path's numbers whatever batch it came in)."""
    return 32 if jax.default_backend() == "cpu" else 1024


def _batch_lagrangian(terms, path, leaves, given, x, mu, ok, static: _Static):
    """Each path's Lagrangian sum_i mu_i G_i(x, theta) (B,): `constraints.lagrangian` of the rows that
    `constraints.problem` builds from the path's q', q'' (B, N+1, dof) each and, with a robot, MJX's m, c, g and
    the tool's v, a (`terms`, as the solver's rows have them). `leaves` carry a leading path axis (one copy of the
    limits per path). With moving ends (`given`: the given end speeds (B,) and accelerations (B, dof), as
    `static.given` says which) the ends' x = (speed / |q'|)^2 depend on theta: they replace x*'s ends, the rows
    run from them, and T(x) itself joins the Lagrangian; the ends' path accelerations u = (a - q'' x) . q' /
    |q'|^2 (`ends.acceleration_u`'s) set where the ramps start."""
    dq, ddq = path
    s = np.asarray(static.s)
    dof = dq.shape[-1]
    speeds, accelerating = any(static.given[:2]), any(static.given[2:])
    moving = speeds or accelerating  # the rows of moving ends (at rest, with x = 0 and u = 0, rest's rows)
    ends, accel = jnp.zeros(x.shape[:-1] + (2,)), jnp.zeros(x.shape[:-1] + (2,))
    values = iter(given)
    for e, k in ((0, 0), (1, -1)):
        if static.given[e]:
            ends = ends.at[:, e].set(ends_mod.x_of_speed(next(values), jnp.linalg.norm(dq[:, k], axis=-1), jnp))
    for e, k in ((0, 0), (1, -1)):
        if static.given[2 + e]:
            accel = accel.at[:, e].set(ends_mod.u_of_acceleration(next(values), dq[:, k], ddq[:, k], ends[:, e], jnp))
    if speeds:
        x = x.at[:, 0].set(ends[:, 0]).at[:, -1].set(ends[:, 1])

    def one(terms, dq, ddq, lv, xb, mb, eb, ub):
        lower, upper, slope = _bounds(jax.tree_util.tree_unflatten(static.treedef, lv), dof)
        quantities = {"path": constraints.Affine(dq, ddq, jnp.zeros_like(dq))}
        if "dynamics" in terms:
            quantities.update(constraints.dynamic_quantities(*terms["dynamics"], dq, static.friction))
        if "tool" in terms:
            quantities.update(constraints.tool_quantities(*terms["tool"]))
        delta = jnp.asarray(np.diff(s))
        p = constraints.problem(quantities, delta, lower, upper, static.names, select=False, slope=slope,
                                ends=eb if moving else None, accel=ub if accelerating else None,
                                levelled=constraints.levelled_names(static.names))
        value = constraints.lagrangian(p, xb, mb)
        return value + timing.total_time(xb, delta) if speeds else value

    return jax.vmap(one)(terms, dq, ddq, leaves, x, mu, ends, accel) * ok


def _values(arrays) -> list | None:
    """The arrays' values (numpy) where every one is known: plain arrays, or differentiated outside a user's jit
    and vmap (`jax.grad`, `jvp`, `vjp` tracers); else None."""
    out = []
    for a in arrays:
        if isinstance(a, jax.core.Tracer):
            try:
                a = a.to_concrete_value()
            except Exception:  # a jax without the method (it is JAX's own, on every tracer)
                return None
            if a is None:
                return None
        out.append(np.asarray(a))
    return out


_PREPARED = set()  # the gradients whose spline pull-back this process has prepared (`_prepare_gradient`)


def _prepare_gradient(static: _Static, shape) -> None:
    """Compiles (or loads) the gradient's pull-back through the spline (about 2 s to compile) in the background
    while the forward solve runs: it depends on the shapes alone, every gradient needs it, and XLA compiles
    without holding the GIL. Once per process for a grid and path shape (W, dof). The pull-back through MJX has
    its own (`_prepare_pull_back`): a step needs it only where torque rows bind."""
    key = (shape, static.s, static.knots, static.bc_type)
    if key in _PREPARED:
        return
    _PREPARED.add(key)
    (n_waypoints, dof), chunk, n1 = shape, _spline_chunk(), len(static.s)
    knots = None if static.knots is None else np.asarray(static.knots)
    _cache.in_background([lambda: _spline_cotangents.prepare(
        np.zeros((chunk, n_waypoints, dof)), *(np.zeros((chunk, n1, dof)) for _ in range(3)), np.asarray(static.s),
        knots, bc_type=static.bc_type)], "jtotp-prepare")


_PULL_BACKS = set()  # the robot models whose gradient pull-back through MJX this process has prepared
_TESTED = set()  # and those whose torque headroom it has tested from MuJoCo C (a first call: `_prepare_pull_back`)
# a torque that can come within this share of its limit starts that compilation: the margin is for the later steps
# of a descent, whose waypoints move (compiled inside one, it takes 11-17 s)
NEAR = 0.9
TESTED_PATHS = 8  # of a batch, at most (`_prepare_pull_back`)


def _prepare_pull_back(static: _Static, limits: Limits, waypoints=None, samples=None) -> None:
    """Compiles (or loads) the gradient's pull-back through MJX (`Robot.pull_back_program`) on a thread of its own
    where torque rows may bind (`headroom.torque_share` at least NEAR; torque-rate rows: always), once per process
    and robot model. A step needs it only where they bind, and its compilation (11-17 s) then ran after the
    forward solve's: here it runs beside that of MJX's coefficients (9-11 s), on the other core. The first call
    for a robot tests the waypoints' splines (W, dof) or (B, W, dof) with MuJoCo C's terms (`host_coefficients`:
    no compilation, before the solve); later ones the forward solve's own `samples` (after it). Each tests at most
    TESTED_PATHS paths of a batch, spread over it (a path's test and its MuJoCo C terms take milliseconds: a
    cost of every later step until one is near): a batch's other paths may start the compilation late, at the
    step that needs it, as before. The tool site's pull-back still compiles where a step first needs it."""
    robot = static.robot
    if robot is None or robot.key in _PULL_BACKS:
        return
    if not {constraints.FAMILIES[name][0] for name in static.names} & {"torque", "torque_rate"}:
        return
    bounds = normalise(limits, robot.dof)
    if bounds.has("torque_rate"):
        near = True
    elif not bounds.has("torque"):
        return
    elif samples is not None:
        idx = _spread(len(samples.dq))
        near = headroom.torque_share([a[idx] for a in samples.dyn], samples.dq[idx], samples.ddq[idx], bounds,
                                     robot.friction) >= NEAR
    elif waypoints is not None and robot.key not in _TESTED:
        _TESTED.add(robot.key)
        s, knots = np.asarray(static.s), None if static.knots is None else np.asarray(static.knots)
        near = False
        batch = np.reshape(waypoints, (-1,) + np.shape(waypoints)[-2:])
        for w in batch[_spread(len(batch))]:  # until one path may reach its limit
            # a path that cannot be sampled (NaN, repeated waypoints, too few) gets its status or error from the
            # solve: this test only decides when to compile
            try:
                with np.errstate(all="ignore"):
                    q, dq, ddq = _samples(w, s, knots, static.bc_type)
                    if not all(np.all(np.isfinite(a)) for a in (q, dq, ddq)):
                        continue
                    dyn = robot.host_coefficients(q, dq, ddq)
            except Exception:
                continue
            if headroom.torque_share(dyn, dq, ddq, bounds, robot.friction) >= NEAR:
                near = True
                break
    else:
        return
    if near:
        _PULL_BACKS.add(robot.key)
        zeros = np.zeros((robot.vjp_chunk, robot.dof))
        _cache.in_background([lambda: robot.pull_back_program("coefficients").prepare(*[zeros] * 6)],
                             "jtotp-prepare-mjx")


def _spread(n: int) -> np.ndarray:
    """At most TESTED_PATHS indices spread evenly over a batch of n paths."""
    return np.unique(np.linspace(0, n - 1, min(n, TESTED_PATHS)).round().astype(int))


def _samples(waypoints, s, knots, bc_type):
    """q, q', q'' of one path's spline on the grid (`samples.spline_of`, as the solver's rows)."""
    p = spline_of(waypoints, s, knots, bc_type)[2]
    return p.q, p.dq, p.ddq


def motion_time(waypoints, limits: Limits, robot=None, knots=None, n_grid: int = 100, boundary_jerk: bool = True,
                *, grid=None, bc_type: str = "not-a-knot", has_aux: bool = False, tol: float = 1e-9,
                max_iter: int = 100, workers: int | None = None, backend=None, jerk_sides: str = "forward",
                start_speed=None, end_speed=None, start_acceleration=None, end_acceleration=None):
    """The optimal motion time T, () for one path (W, dof) or (B,) for a batch, differentiable in the waypoints
    (all of them, endpoints included) and in the limits (array fields of `limits`).

    The gradient is the envelope theorem's at the optimum found: exact where the active set is locally constant;
    where it changes, one element of the subdifferential. With jerk or torque-rate limits the problem is not
    convex and x* is a local KKT point: the gradient is that of the local optimum found. Default knots are the
    chord length of the waypoints and are differentiated with them. A path that is not OK has gradient 0;
    with `has_aux=True` the per-path `Status` codes come too: `(T, status)`. Needs `jax_enable_x64`.
    `backend` ("highs", "ipm" or a backend object) solves the forward problems and gives the multipliers; None
    picks as `retime` does (on a CPU the IPM where its program is ready: compiled, for 256 paths or more; its
    tuned form in jtotp's disk cache, for fewer; else HiGHS while it compiles in the background), except under a
    user's jit or vmap on a CPU, where the solve runs in a host callback and HiGHS solves (the IPM there could
    hang XLA's CPU runtime). The two solvers' optima agree to about 1e-9 (so may a plain call and one under jit);
    `tol` and `max_iter` are HiGHS's: for finite-difference references at a tighter `tol`, pass backend="highs".
    `jerk_sides` as in `retime` ("both": the problem whose profiles `dense_check` starts from).
    `start_speed`, `end_speed`: moving ends as in `retime` (joint speeds |qd| [rad/s] along the tangent, a number
    or (B,); HiGHS), differentiable too: dT/d(speed), and the waypoints' gradient through the ends' x =
    (speed / |q'|)^2 and the rows that start from them. `start_acceleration`, `end_acceleration`: the ends'
    joint accelerations as in `retime` ((dof,) or (B, dof), checked along the path there; HiGHS),
    differentiable: dT/d(acceleration) and the waypoints' gradient through the ends' u = (a - q'' x) . q' /
    |q'|^2, the component along the tangent (where the solver checks that the rest is q'' x).
    """
    if not jax.config.jax_enable_x64:
        raise ValueError("motion_time needs float64: call jax.config.update('jax_enable_x64', True) first")
    if bc_type not in path_mod.BC_TYPES:
        raise ValueError(f"bc_type: expected one of {path_mod.BC_TYPES}, got {bc_type!r}")
    if jerk_sides not in constraints.JERK_SIDES:
        raise ValueError(f"jerk_sides: expected one of {constraints.JERK_SIDES}, got {jerk_sides!r}")
    if not isinstance(limits, Limits):
        raise ValueError(f"limits: expected a jtotp.Limits, got {type(limits).__name__}")
    if limits.per_path:
        raise ValueError("motion_time: limits are one set for every path ((dof,) arrays); for limits per path, "
                         "jax.vmap motion_time over the paths and their limits")
    s = grid_points(n_grid, grid, False)
    wp = jnp.asarray(waypoints, jnp.float64)
    if wp.ndim not in (2, 3):
        raise ValueError(f"waypoints: expected shape (W, dof) or (B, W, dof), got {wp.shape}")
    knots = check_knots(knots, wp.shape[-2])
    if any(getattr(limits, k) is not None for k in TOOL_KINDS) and getattr(robot, "tool_site", None) is None:
        raise ValueError("limits: tool_speed and tool_acceleration need a robot with a tool site (Robot.default(), "
                         "or Robot.from_file(..., tool_site=name))")
    if robot is not None and limits.torque is None:
        limits = limits.replace(torque=robot.limits.torque)
    _check_slope(limits, wp.shape[-1])
    leaves, treedef = jax.tree_util.tree_flatten(limits)
    leaves = [jnp.asarray(leaf, jnp.float64) for leaf in leaves]
    n1, dof, batch = len(s), wp.shape[-1], wp.shape[:-2]
    values = (start_speed, end_speed, start_acceleration, end_acceleration)
    flags = tuple(v is not None for v in values)
    given = tuple(ends_mod.check_state(v, name, batch + (dof,) * (k >= 2), k >= 2)
                  for k, (v, name) in enumerate(zip(values, ends_mod.GIVEN)) if v is not None)
    ipm = backend == "ipm" or getattr(backend, "batched", False)
    # known values (a plain call, or jax.grad / jvp outside a user's jit and vmap): solved here, directly; else in
    # a host callback, where on a CPU the IPM's compiled program can wait forever on XLA's CPU runtime (the
    # process hung on 2 cores), so that there HiGHS solves
    values = _values([wp] + leaves + list(given))
    callback_on_cpu = values is None and jax.default_backend() == "cpu"
    if ipm and callback_on_cpu:
        raise ValueError("motion_time under jit or vmap on a CPU solves with HiGHS (backend='highs' or None): it "
                         "runs the solver inside a host callback, where the IPM's compiled program can wait forever "
                         "on XLA's CPU runtime; called directly (or under jax.grad alone) it takes backend='ipm'")
    if any(flags) and ipm:
        raise ValueError("start_speed / end_speed / start_acceleration / end_acceleration are solved by HiGHS: "
                         "pass backend='highs' (or None)")
    if backend is None and (any(flags) or callback_on_cpu):
        backend = "highs"
    names = constraints.family_names(limits, robot is not None, jerk_sides, boundary_jerk)
    host = _Host(wp.ndim, [leaf.ndim for leaf in leaves], treedef, dict(
        knots=knots, n_grid=n_grid, grid=grid, boundary_jerk=boundary_jerk, bc_type=bc_type, robot=robot, tol=tol,
        max_iter=max_iter, workers=workers, backend=backend, jerk_sides=jerk_sides), flags)
    friction = None if robot is None or robot.friction is None else tuple(tuple(v.tolist()) for v in robot.friction)
    static = _Static(tuple(s.tolist()), None if knots is None else tuple(knots.tolist()), bc_type, names, treedef,
                     None if robot is None else robot.key, friction, robot, flags)
    differentiated = values is not None and isinstance(wp, jax.core.Tracer)  # with known values
    if differentiated:
        known = jax.tree_util.tree_unflatten(treedef, values[1:1 + len(leaves)])
        _prepare_gradient(static, wp.shape[-2:])
        _prepare_pull_back(static, known, waypoints=values[0])
    states = None  # the forward solve's, for the Lagrangian (`_lagrangian_gradients`)
    if values is not None:
        (T, status, x, mu), solved = host.solve(*values)  # x, mu stay numpy: the tangent's stages take them so
        ok = status == int(Status.OK)
        states = solved if solved is not None and np.all(ok) else None
        if differentiated and states is not None:
            _prepare_pull_back(static, known, samples=states)
        T, status = jnp.asarray(T), jnp.asarray(status)
    else:
        shapes = (jax.ShapeDtypeStruct(batch, jnp.float64), jax.ShapeDtypeStruct(batch, jnp.int32),
                  jax.ShapeDtypeStruct(batch + (n1,), jnp.float64),
                  {k: jax.ShapeDtypeStruct(batch + f, jnp.float64)
                   for k, f in constraints.multiplier_shapes(names, n1, dof, any(flags)).items()})
        T, status, x, mu = jax.pure_callback(host, shapes, jax.lax.stop_gradient(wp),
                                             *[jax.lax.stop_gradient(leaf) for leaf in leaves + list(given)],
                                             vmap_method="expand_dims")
        ok = status == int(Status.OK)

    # x, mu and ok are arguments, not closed over: under jax.checkpoint (or any trace that calls the rule later)
    # they are the traced callback's outputs, which a closure would leak
    @jax.custom_jvp
    def envelope(theta, t_star, x, mu, ok):
        return t_star

    @functools.partial(envelope.defjvp, symbolic_zeros=True)
    def envelope_jvp(primals, tangents):
        theta, t_star, x, mu, ok = primals
        return t_star, _lagrangian_tangent(theta, tangents[0], x, mu, ok, static, states)

    T = envelope((wp, leaves, given), T, x, mu, ok)
    return (T, status) if has_aux else T


class _Host:
    """The host side of `motion_time`: retimes the (possibly vmapped) inputs and returns arrays only. Hosts of equal
    settings are equal, so that JAX's dispatch of the callback (cached by it) compiles nothing on a later call."""

    def __init__(self, wp_ndim, leaf_ndims, treedef, kwargs, given=(False,) * 4):
        self.wp_ndim, self.leaf_ndims, self.treedef, self.kwargs = wp_ndim, leaf_ndims, treedef, kwargs
        self.given = given  # which of `ends.GIVEN` follow the limits' leaves among the arguments (per path)
        self._key = (wp_ndim, tuple(leaf_ndims), treedef, tuple(sorted((k, _hashable(v)) for k, v in kwargs.items())),
                     given)

    def __eq__(self, other):
        return isinstance(other, _Host) and self._key == other._key

    def __hash__(self):
        return hash(self._key)

    def __call__(self, wp, *args):
        return self.solve(wp, *args)[0]

    def solve(self, wp, *args):
        """((T, status, x, mu) shaped as `motion_time`'s callback returns them, the forward solve's samples
        (`samples.Samples`) where one batch was solved, else None)."""
        wp = np.asarray(wp)
        leaves = [np.asarray(leaf) for leaf in args[:len(self.leaf_ndims)]]
        names = [name for name, on in zip(ends_mod.GIVEN, self.given) if on]
        trailing = [0 if name.endswith("speed") else 1 for name in names]  # a speed (), an acceleration (dof,)
        given = [np.asarray(v) for v in args[len(self.leaf_ndims):]]  # shaped like the paths (and (dof,))
        extra = wp.ndim - self.wp_ndim  # leading axes added by vmap (expand_dims)
        lead = np.broadcast_shapes(wp.shape[:extra], *(leaf.shape[:leaf.ndim - nd]
                                                        for leaf, nd in zip(leaves, self.leaf_ndims)),
                                   *(v.shape[:extra] for v in given))
        per_path = wp.shape[extra:-2]  # () or (B,)
        wp = np.broadcast_to(wp, lead + wp.shape[extra:]).reshape((-1,) + wp.shape[extra:])
        leaves = [np.broadcast_to(leaf, lead + leaf.shape[leaf.ndim - nd:]).reshape((-1,) + leaf.shape[leaf.ndim - nd:])
                  for leaf, nd in zip(leaves, self.leaf_ndims)]
        given = [np.broadcast_to(v, lead + v.shape[extra:]).reshape((-1,) + v.shape[extra:]) for v in given]
        groups = {}
        for e in range(wp.shape[0]):  # vmapped elements that share limits are solved as one batch
            groups.setdefault(tuple(leaf[e].tobytes() for leaf in leaves), []).append(e)
        n_paths = int(np.prod(per_path, dtype=int))
        out = None
        for members in groups.values():
            lim = jax.tree_util.tree_unflatten(self.treedef, [leaf[members[0]] for leaf in leaves])
            ends = {name: v[members].reshape((-1,) + v.shape[v.ndim - t:])
                    for name, v, t in zip(names, given, trailing)}
            res, duals = solve_batch(wp[members].reshape((-1,) + wp.shape[-2:]), lim, **self.kwargs, **ends,
                                     duals=True)
            parts = [res.duration, res.status.astype(np.int32), res.x, duals.multipliers]
            if out is None:
                out = jax.tree_util.tree_map(lambda a: np.zeros((wp.shape[0], n_paths) + a.shape[1:], a.dtype), parts)
            for dst, src in zip(jax.tree_util.tree_leaves(out), jax.tree_util.tree_leaves(parts)):
                dst[members] = src.reshape((len(members), n_paths) + src.shape[1:])
        out = tuple(jax.tree_util.tree_map(lambda a: a.reshape(lead + per_path + a.shape[2:]), out))
        return out, (duals.samples if len(groups) == 1 else None)


def _check_slope(limits: Limits, dof: int):
    """The torque limit's slope, checked where it is concrete (a traced one: its shape only), before any
    compilation: a scalar or (dof,), >= 0, with a torque limit."""
    k = limits.torque_speed_slope
    if k is None:
        return
    if isinstance(k, tuple) or np.shape(k) not in ((), (dof,)):
        raise ValueError(f"limits.torque_speed_slope: expected a scalar or ({dof},) (motion_time takes one set of "
                         f"limits for every path), got {k if isinstance(k, tuple) else np.shape(k)}")
    if limits.torque is None:
        raise ValueError("limits.torque_speed_slope needs a torque limit (limits.torque, or the robot's own)")
    if not isinstance(k, jax.core.Tracer) and not np.all(np.asarray(k) >= 0):
        raise ValueError(f"limits.torque_speed_slope must be finite and >= 0, got {np.asarray(k).tolist()}")


def _hashable(v):
    """A hashable stand-in for a setting: a robot's model key and friction, an array's values, an unhashable
    object itself."""
    if hasattr(v, "mj_model"):
        return "robot", v.key, tuple(v.damping.tolist()), tuple(v.frictionloss.tolist())
    if isinstance(v, (list, np.ndarray)):
        return np.shape(v), tuple(np.ravel(v).tolist())
    try:
        hash(v)
        return v
    except TypeError:
        return "object", id(v)
