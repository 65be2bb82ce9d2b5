"""Independent references for the tests: limits recomputed from scipy's spline, an SLSQP solve in sdot.

Nothing here calls into jtotp's own rows or timing code: only the result's grid `s` and profile `x` are used.
"""

import jax
import jax.numpy as jnp
import numpy as np
import scipy.interpolate as si
from scipy.optimize import minimize


def chord(waypoints):
    d = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
    c = np.concatenate([[0.0], np.cumsum(d)])
    return c / c[-1]


def spline_derivatives(waypoints, s, knots=None, bc_type="not-a-knot"):
    knots = chord(waypoints) if knots is None else knots
    cs = si.CubicSpline(knots, waypoints, bc_type=bc_type, axis=0)
    return cs(s), cs(s, 1), cs(s, 2)


def sides(limit):
    """(lower, upper) of a limit given as a scalar or array (symmetric) or a (lower, upper) tuple."""
    return limit if isinstance(limit, tuple) else (-np.asarray(limit), np.asarray(limit))


def signed_ratio(value, limit):
    """value / upper where value >= 0, value / lower where value < 0: <= 1 inside the signed limits."""
    lo, hi = sides(limit)
    return np.where(value >= 0, value / hi, value / lo)


def steps(x, s):
    """Segment times dt (N,) and mean steps h (N-1, 1) of a profile x on the grid s."""
    delta = np.diff(s)
    dt = 2 * delta / (np.sqrt(x[:-1]) + np.sqrt(x[1:]))
    return dt, (0.5 * (dt[:-1] + dt[1:]))[:, None]


LEVEL = 4.0 / 3.0  # the end segments' sddot under third-order limits, relative to their u: the time law's ramp
# from the end's sddot u_e over dt/2 and the level (4 u - u_e) / 3 for the other half gain the segment's speed u dt


def node_u(x, s, levelled=False, ue0=0.0, ue1=0.0):
    """Each segment's sddot as the time law holds it (N,): u_k = (x_{k+1} - x_k) / (2 Delta_k), the end segments'
    at the level (4 u - u_e) / 3 where `levelled` (third-order limits); u_e the ends' path accelerations."""
    u = np.diff(x) / (2 * np.diff(s))
    if levelled:
        u = u.copy()
        u[0], u[-1] = LEVEL * u[0] - (LEVEL - 1) * ue0, LEVEL * u[-1] - (LEVEL - 1) * ue1
    return u


def kinematics(dq, ddq, s, x, a0=None, a1=None, levelled=False):
    """qd, qdd (and qdd_left at nodes 1..N, with the previous segment's u), jerk rows, boundary ramps (the issue's
    definitions), from x = sdot^2 on the grid s. The ramps are
    signed, (value after - value before) / duration: qdd_0 / (dt_0 / 2) from rest, -qdd_{N-1} / (dt_{N-1} / 2) and
    -qdd_N / (dt_{N-1} / 2) to rest; from and to a moving end (x_0 or x_N > 0) the end's acceleration at constant
    speed, q'' x_0 (q'' x_N at nodes N-1 and N), takes the place of zero; a given joint acceleration a0 (a1) at
    s = 0 (s = 1) replaces it (at node N-1: q''_{N-1} x_N + q'_{N-1} sddot_N, sddot_N = a1's along q'_N).
    `levelled` (third-order limits): the end segments' accelerations are at their level (`node_u`)."""
    along = lambda a, k: (np.asarray(a, float) - ddq[k] * x[k]) @ dq[k] / (dq[k] @ dq[k])
    u = node_u(x, s, levelled, 0.0 if a0 is None else along(a0, 0), 0.0 if a1 is None else along(a1, -1))
    u_node = np.concatenate([u, u[-1:]])
    qd = dq * np.sqrt(x)[:, None]
    qdd = ddq * x[:, None] + dq * u_node[:, None]
    dt, h = steps(x, s)
    jerk = np.diff(qdd[:-1], axis=0) / h
    # the accelerations at nodes 1..N from the left (the previous segment's u) and their jerk, rows k = 0..N-2
    qdd_left = ddq[1:] * x[1:, None] + dq[1:] * u[:, None]
    jerk_left = np.diff(qdd_left, axis=0) / h
    e0 = ddq[0] * x[0] if a0 is None else np.asarray(a0, float)
    u1 = 0.0 if a1 is None else along(a1, -1)
    e1 = ddq[-1] * x[-1] if a1 is None else np.asarray(a1, float)
    ramps = np.stack([(qdd[0] - e0) / (dt[0] / 2), (ddq[-2] * x[-1] + dq[-2] * u1 - qdd[-2]) / (dt[-1] / 2),
                      (e1 - qdd[-1]) / (dt[-1] / 2)])
    return dict(qd=qd, qdd=qdd, qdd_left=qdd_left, jerk=jerk, jerk_left=jerk_left, ramps=ramps, duration=dt.sum())


def worst_ratios(waypoints, s, x, v=None, a=None, j=None, boundary_jerk=True, knots=None, a0=None, a1=None,
                 levelled=False):
    """max value / limit, signed (see `signed_ratio`), for each kind (scalar, per-joint or (lower, upper)); a0, a1:
    the given joint accelerations at s = 0 and s = 1 (`kinematics`); `levelled`: the end segments at their level
    (the rows of jerk_sides="both" under third-order limits)."""
    _, dq, ddq = spline_derivatives(waypoints, s, knots)
    k = kinematics(dq, ddq, s, x, a0, a1, levelled)
    out = {}
    if v is not None:
        out["velocity"] = np.max(signed_ratio(k["qd"], v))
    if a is not None:
        out["acceleration"] = np.max(signed_ratio(k["qdd"], a))
    if j is not None:
        out["jerk"] = np.max(signed_ratio(k["jerk"], j))
        if boundary_jerk:
            out["ramps"] = np.max(signed_ratio(k["ramps"], j))
    return out, k


def slsqp_time(waypoints, s, v, a, j=None, z0=None, knots=None):
    """The discrete problem solved by SLSQP in the variables z = sdot (interior nodes), ftol 1e-15.

    Returns (T, z full). Constraints are written here from the issue's definitions, with jax Jacobians.
    """
    _, dq, ddq = spline_derivatives(waypoints, s, knots)
    dq, ddq, delta = jnp.asarray(dq), jnp.asarray(ddq), jnp.asarray(np.diff(s))
    n = len(s) - 1

    def full(zi):
        return jnp.concatenate([jnp.zeros(1), zi, jnp.zeros(1)])

    def time(zi):
        z = full(zi)
        return jnp.sum(2 * delta / (z[:-1] + z[1:]))

    def cons(zi):
        z = full(zi)
        x = z**2
        u = (x[1:] - x[:-1]) / (2 * delta)
        u_node = jnp.concatenate([u, u[-1:]])
        qdd = ddq * x[:, None] + dq * u_node[:, None]
        rows = [1 - jnp.abs(dq[1:-1]) * zi[:, None] / v, 1 - qdd / a, 1 + qdd / a]
        if j is not None:
            dt = 2 * delta / (z[:-1] + z[1:])
            h = 0.5 * (dt[:-1] + dt[1:])
            d = jnp.diff(qdd[:-1], axis=0)
            rows += [h[:, None] - d / j, h[:, None] + d / j]
            for acc, step in ((qdd[0], dt[0]), (qdd[-2], dt[-1]), (qdd[-1], dt[-1])):
                rows += [step / 2 - acc / j, step / 2 + acc / j]
        return jnp.concatenate([r.ravel() for r in rows])

    fun, grad = jax.jit(time), jax.jit(jax.grad(time))
    c, cj = jax.jit(cons), jax.jit(jax.jacfwd(cons))
    if z0 is None:
        z0 = np.full(n - 1, 1e-2)
    res = minimize(lambda z: float(fun(z)), z0, jac=lambda z: np.asarray(grad(z)), method="SLSQP",
                   bounds=[(1e-9, None)] * (n - 1),
                   constraints=[dict(type="ineq", fun=lambda z: np.asarray(c(z)), jac=lambda z: np.asarray(cj(z)))],
                   options=dict(ftol=1e-15, maxiter=3000))
    worst = float(np.min(c(res.x)))
    return float(fun(res.x)), np.asarray(full(res.x)), worst


def erd_urdf(name):
    """Path of a URDF shipped by example-robot-data (a test extra), e.g. 'panda.urdf'."""
    import importlib.metadata

    for f in importlib.metadata.files("example-robot-data"):
        if str(f).endswith(f"/urdf/{name}"):
            return str(f.locate())
    raise FileNotFoundError(name)


def mujoco_from_urdf(path):
    """MuJoCo C model of a URDF, loaded here independently (visuals and collisions stripped)."""
    import xml.etree.ElementTree as ET

    import mujoco

    root = ET.parse(path).getroot()
    for link in root.iter("link"):
        for tag in ("visual", "collision"):
            for e in link.findall(tag):
                link.remove(e)
    return mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))


def mujoco_inverse(model, qpos, qvel, qacc):
    """tau = M qacc + C qvel + g from MuJoCo C (mj_rne with acceleration), passive and constraint terms excluded."""
    import mujoco

    d = mujoco.MjData(model)
    d.qpos[:], d.qvel[:], d.qacc[:] = qpos, qvel, qacc
    mujoco.mj_fwdPosition(model, d)
    mujoco.mj_fwdVelocity(model, d)
    out = np.zeros(model.nv)
    mujoco.mj_rne(model, d, 1, out)
    return out


def mujoco_coefficients(model, qpos, dq, ddq, dof_index):
    """(m, c, g) at one state from MuJoCo C: m = M q', c = M q'' + C(q, q') q', g = gravity."""
    def pad(v):
        full = np.zeros(model.nv)
        full[dof_index] = v
        return full

    g = mujoco_inverse(model, qpos, np.zeros(model.nv), np.zeros(model.nv))
    m = mujoco_inverse(model, qpos, np.zeros(model.nv), pad(dq)) - g
    c = mujoco_inverse(model, qpos, pad(dq), pad(ddq)) - g
    return m[dof_index], c[dof_index], g[dof_index]


def joint_torques(model, waypoints, s, x, qpos_index, dof_index, qpos0=None, knots=None, left=False,
                  levelled=False):
    """Joint torques (N+1, dof) along a retimed path from MuJoCo C, with the issue's u_k at the nodes (u_{N-1} at
    node N); with `left`, u_{k-1} at node k (u_0 at node 0); `levelled`: the end segments' at their level
    (`node_u`, from and to rest)."""
    q, dq, ddq = spline_derivatives(waypoints, s, knots)
    u = node_u(x, s, levelled)
    u_node = np.concatenate([u[:1], u]) if left else np.concatenate([u, u[-1:]])
    out = []
    for k in range(len(s)):
        qpos = np.array(model.qpos0 if qpos0 is None else qpos0, dtype=float)
        qpos[qpos_index] = q[k]
        qvel, qacc = np.zeros(model.nv), np.zeros(model.nv)
        qvel[dof_index] = dq[k] * np.sqrt(x[k])
        qacc[dof_index] = ddq[k] * x[k] + dq[k] * u_node[k]
        out.append(mujoco_inverse(model, qpos, qvel, qacc)[dof_index])
    return np.array(out)


def torque_rows(model, waypoints, s, x, qpos_index, dof_index, levelled=False):
    """Torques (N+1, dof) (and tau_left at nodes 1..N, with the previous segment's u) and the torque-rate rows from
    MuJoCo C, signed: steps (tau_{k+1} - tau_k) / h_k and from
    the left, and the ramps (tau_0 - g_0) / (dt_0 / 2) from rest, (g_k - tau_k) / (dt_{N-1} / 2), k = N-1, N, to
    rest, where g is the holding (gravity) torque; `levelled`: the end segments' at their level (`node_u`: the
    rows of jerk_sides="both" under third-order limits)."""
    kw = dict(qpos_index=qpos_index, dof_index=dof_index, levelled=levelled)
    tau = joint_torques(model, waypoints, s, x, **kw)
    left = joint_torques(model, waypoints, s, x, left=True, **kw)
    g = joint_torques(model, waypoints, s, np.zeros_like(x), **kw)  # (u = 0 at x = 0)
    dt, h = steps(x, s)
    ramps = np.stack([(tau[0] - g[0]) / (dt[0] / 2), (g[-2] - tau[-2]) / (dt[-1] / 2), (g[-1] - tau[-1]) / (dt[-1] / 2)])
    return dict(tau=tau, tau_left=left[1:], rate=np.diff(tau[:-1], axis=0) / h, rate_left=np.diff(left[1:], axis=0) / h,
                ramps=ramps)
