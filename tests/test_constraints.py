"""One constraint model: signed (lower, upper) limits hold at every node and ramp, checked against independent
references (scipy's spline, MuJoCo C's inverse dynamics, dense samples); each side's gradient against central
differences; every consumer (HiGHS, the IPM, the gradient) reads the same family definitions."""

import importlib.resources

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import jtotp
from jtotp import constraints, slp
from jtotp.examples import example_paths
from jtotp.retime import solve_batch
from reference import kinematics, mujoco_inverse, signed_ratio, spline_derivatives, torque_rows

jax.config.update("jax_enable_x64", True)
TOL = 1e-6  # relative: each value within its signed limit to this


def assert_within(value, limit, what):
    worst = float(np.max(signed_ratio(value, limit)))
    assert worst <= 1 + TOL, f"{what}: worst value / limit {worst}"
    return worst


def node_checks(wps, res, limits, jerk_sides="forward"):
    """Every kinematic node row and ramp of every path within its signed limit; the worst ratios."""
    worst = {}
    levelled = jerk_sides == "both" and limits.jerk is not None  # the end segments at their level
    for b in range(len(wps)):
        _, dq, ddq = spline_derivatives(wps[b], res.s)
        k = kinematics(dq, ddq, res.s, res.x[b], levelled=levelled)
        checks = [("velocity", k["qd"]), ("acceleration", k["qdd"]), ("jerk", k["jerk"]), ("ramps", k["ramps"])]
        if jerk_sides == "both":  # and each segment's acceleration at its far end
            checks += [("jerk_left", k["jerk_left"]), ("acceleration_left", k["qdd_left"])]
        for name, value in checks:
            limit = getattr(limits, {"ramps": "jerk", "jerk_left": "jerk", "acceleration_left": "acceleration"}.get(name, name))
            worst[name] = max(worst.get(name, -np.inf), assert_within(value, limit, name))
        # the result reports the same signed values (jerk_end is (0 - qdd) / (dt / 2))
        np.testing.assert_allclose(np.concatenate([res.jerk_start[b][None], res.jerk_end[b]]), k["ramps"],
                                   rtol=1e-9, atol=1e-9 * np.abs(k["ramps"]).max())
    return worst


LINE = np.array([[0.0], [2.0]])


@pytest.mark.parametrize("jerk", [(-100.0, 40.0), (-40.0, 100.0)], ids=["weak-upper", "weak-lower"])
def test_one_joint_line_with_asymmetric_jerk_limits(jerk):
    """The issue's case: ramping down to rest after braking is positive jerk, so (-100, 40) caps it at 40 (the
    rows bounded the wrong sign and let it reach 100); in the mirror case the ramp from rest binds at 100."""
    limits = jtotp.Limits(velocity=2.0, acceleration=10.0, jerk=jerk)
    res = jtotp.retime(LINE[None], limits, n_grid=200)
    assert np.all(res.ok), res.message
    worst = node_checks(LINE[None], res, limits)
    assert worst["ramps"] >= 1 - 1e-6  # a ramp binds, on its physical side
    start, end = res.jerk_start[0, 0], res.jerk_end[0, :, 0]
    assert start > 0 and np.all(end > 0)  # speeding up from rest and braking into rest both raise qdd
    # mirrored limits and a reversed line are the same problem mirrored in q: the same time
    mirror = jtotp.retime(-LINE[None], jtotp.Limits(velocity=2.0, acceleration=10.0, jerk=(-jerk[1], -jerk[0])),
                          n_grid=200)
    np.testing.assert_allclose(mirror.duration, res.duration, rtol=1e-9)


@pytest.mark.parametrize("backend", ["highs", "ipm"])
def test_per_joint_asymmetric_jerk_limits_hold_at_every_node(backend):
    rng = np.random.default_rng(21)
    wps = rng.uniform(-2, 2, (6, 5, 7))
    lo, hi = -rng.uniform(50, 150, 7), rng.uniform(30, 120, 7)
    limits = jtotp.Limits(velocity=(np.full(7, -1.5), np.full(7, 2.0)), acceleration=(np.full(7, -8.0), np.full(7, 10.0)),
                          jerk=(lo, hi))
    res = jtotp.retime(wps, limits, n_grid=60, backend=backend)
    assert np.all(res.ok), res.message
    worst = node_checks(wps, res, limits)
    assert worst["jerk"] >= 1 - 1e-6 or worst["ramps"] >= 1 - 1e-6


def test_scalar_asymmetric_jerk_limits_from_both_sides():
    wps = np.random.default_rng(22).uniform(-0.5, 0.5, (4, 8, 3))
    limits = jtotp.Limits(velocity=1.0, acceleration=5.0, jerk=(-30.0, 60.0))
    res = jtotp.retime(wps, limits, n_grid=120, jerk_sides="both")
    assert np.all(res.ok), res.message
    worst = node_checks(wps, res, limits, "both")
    assert max(worst["jerk"], worst["jerk_left"], worst["ramps"]) >= 1 - 1e-6


@pytest.fixture(scope="module")
def panda():
    robot = jtotp.Robot.default()
    model = mujoco.MjModel.from_xml_path(str(importlib.resources.files("jtotp").joinpath("data/panda.xml")))
    return robot, model


def torque_checks(panda, wps, res, limits, jerk_sides):
    robot, model = panda
    worst = {}
    for b in range(len(wps)):
        r = torque_rows(model, wps[b], res.s, res.x[b], robot.qpos_index, robot.dof_index,
                        levelled=jerk_sides == "both")
        np.testing.assert_allclose(res.tau[b], r["tau"], atol=1e-9 * np.abs(r["tau"]).max())
        checks = [("torque", r["tau"], limits.torque), ("torque_rate", r["rate"], limits.torque_rate),
                  ("ramps", r["ramps"], limits.torque_rate)]
        if jerk_sides == "both":
            checks += [("torque_rate_left", r["rate_left"], limits.torque_rate), ("torque_left", r["tau_left"], limits.torque)]
        for name, value, limit in checks:
            worst[name] = max(worst.get(name, -np.inf), assert_within(value, limit, name))
    return worst


@pytest.mark.parametrize("jerk_sides", ["forward", "both"])
def test_asymmetric_torque_rate_limits_hold_against_mujoco_c(panda, jerk_sides):
    """The torque leaves and returns to the holding torque g: (tau_0 - g_0) / (dt_0 / 2) from rest and
    (g - tau) / (dt / 2) at the last two nodes, each within (-600, 220), as MuJoCo C computes them."""
    robot, _ = panda
    wps = example_paths()[:4]
    limits = robot.limits.replace(torque_rate=(np.full(7, -600.0), np.full(7, 220.0)))
    res = jtotp.retime(wps, limits, robot=robot, jerk_sides=jerk_sides)
    assert np.all(res.ok), res.message
    worst = torque_checks(panda, wps, res, limits, jerk_sides)
    assert max(worst["torque_rate"], worst["ramps"]) >= 1 - 1e-6
    node_checks(wps, res, limits, jerk_sides)


def test_dense_samples_hold_the_signed_limits():
    """With the dense check the 1 kHz samples stay within 1.001 of each signed limit: the samples' own
    derivatives and finite differences of their positions (independent of the time law's formulas)."""
    limits = jtotp.Limits(velocity=2.0, acceleration=10.0, jerk=(-100.0, 40.0))
    res = jtotp.retime(LINE[None], limits, n_grid=200, dense_check=1000.0)
    assert np.all(res.ok), res.message
    tr = res[0].sample(1000.0)
    for value, limit in ((tr.qd, limits.velocity), (tr.qdd, limits.acceleration), (tr.jerk, limits.jerk)):
        assert np.max(signed_ratio(value, limit)) <= 1.001
    dt = np.diff(tr.t)[0]
    fd_jerk = np.diff(tr.q[:-1], 3, axis=0) / dt**3  # uniform samples (the last one is at t = T)
    assert np.max(signed_ratio(fd_jerk, limits.jerk)) <= 1.001
    assert np.max(signed_ratio(fd_jerk, limits.jerk)) >= 0.98  # the limit binds in the samples too


def test_dense_samples_hold_asymmetric_torque_rate_limits_on_the_bundled_robot(panda):
    """The dense check with (-600, 220) torque-rate limits on bundled paths: at every 1 kHz sample the torques
    recomputed by MuJoCo C (inverse dynamics of the sampled q, qd, qdd), and their rate, within 1.001 of the
    signed limits; the kinematic samples too."""
    robot, model = panda
    wps = example_paths()[:2]
    limits = robot.limits.replace(torque_rate=(np.full(7, -600.0), np.full(7, 220.0)))
    res = jtotp.retime(wps, limits, robot=robot, dense_check=1000.0)
    assert np.all(res.ok), res.message
    for b in range(len(wps)):
        tr = res[b].sample(1000.0)
        qpos, qvel, qacc = (np.tile(model.qpos0 if k == 0 else np.zeros(model.nv), (len(tr.t), 1)) for k in range(3))
        qpos[:, robot.qpos_index], qvel[:, robot.dof_index], qacc[:, robot.dof_index] = tr.q, tr.qd, tr.qdd
        tau = np.stack([mujoco_inverse(model, *state)[robot.dof_index] for state in zip(qpos, qvel, qacc)])
        rate = np.diff(tau, axis=0) / np.diff(tr.t)[:, None]
        for value, limit in ((tr.qd, limits.velocity), (tr.qdd, limits.acceleration), (tr.jerk, limits.jerk),
                             (tau, limits.torque), (rate, limits.torque_rate)):
            assert np.max(signed_ratio(value, limit)) <= 1.001
        assert np.max(signed_ratio(rate, limits.torque_rate)) >= 0.99  # the limit binds in the samples


# ---- gradients of each side of (lower, upper) limits ------------------------------------------------------------

SIDES = ("velocity", "acceleration", "jerk", "torque", "torque_rate")


def tuple_limits(robot):
    sheet = robot.limits
    pair = lambda v, lo, hi: (-lo * np.asarray(v, float), hi * np.asarray(v, float))
    return sheet.replace(velocity=pair(sheet.velocity, 0.7, 1.0), acceleration=pair(sheet.acceleration, 1.0, 0.6),
                         jerk=pair(np.full(7, 300.0), 0.5, 1.0), torque=pair(sheet.torque, 0.3, 0.4),
                         torque_rate=(np.full(7, -400.0), np.full(7, 600.0)))


def side_ratios(panda, wps, res):
    """Per path, kind and side (0 lower, 1 upper): the worst ratio (dof,) of that side's rows, from the
    references (scipy's spline, MuJoCo C): below 1, no row of that side is at its limit."""
    robot, model = panda
    limits = res.limits
    out = []
    for b in range(len(wps)):
        _, dq, ddq = spline_derivatives(wps[b], res.s)
        k = kinematics(dq, ddq, res.s, res.x[b])
        r = torque_rows(model, wps[b], res.s, res.x[b], robot.qpos_index, robot.dof_index)
        values = {"velocity": [k["qd"]], "acceleration": [k["qdd"]], "jerk": [k["jerk"], k["ramps"]],
                  "torque": [r["tau"]], "torque_rate": [r["rate"], r["ramps"]]}
        out.append({kind: [np.max([np.max(v / getattr(limits, kind)[side], axis=0) for v in vs], axis=0)
                           for side in (0, 1)] for kind, vs in values.items()})
    return out


def test_gradients_of_each_side_match_central_differences(panda):
    """dT/d(lower) and dT/d(upper) of every kind, per joint and path, against central differences (step 1e-4 of
    the limit, solver tolerance 1e-10) where the active set is stable under the step (both one-sided quotients
    agree); a side with no row within 0.1% of its limit (checked independently) has a gradient of exactly 0."""
    robot, _ = panda
    wps = example_paths()[:3]
    limits = tuple_limits(robot)
    leaves, treedef = jax.tree_util.tree_flatten(limits)
    leaves = [np.asarray(leaf, np.float64) for leaf in leaves]
    jac = jax.jacfwd(lambda lv: jtotp.motion_time(jnp.asarray(wps), jax.tree_util.tree_unflatten(treedef, lv),
                                                  robot=robot, n_grid=60))([jnp.asarray(v) for v in leaves])
    # every perturbed limit set as per-path limits of one batch: base, then (leaf, joint, +-) for each
    steps = [(i, j, sign) for i in range(len(leaves)) for j in range(7) for sign in (1.0, -1.0)]
    variants = [leaves] + [[lv + (n == i) * sign * 1e-4 * np.abs(lv) * (np.arange(7) == j)
                            for n, lv in enumerate(leaves)] for i, j, sign in steps]
    per_path = [np.repeat(np.stack([v[n] for v in variants]), len(wps), axis=0) for n in range(len(leaves))]
    many = jtotp.retime(np.tile(wps, (len(variants), 1, 1)), jax.tree_util.tree_unflatten(treedef, per_path),
                        robot=robot, n_grid=60, tol=1e-10, backend="highs")
    assert np.all(many.ok), many.message
    T = many.duration.reshape(len(variants), len(wps))
    ratios = side_ratios(panda, wps, jtotp.retime(wps, limits, robot=robot, n_grid=60, tol=1e-10))
    rel, zero, active = [], 0, set()
    for i in range(len(leaves)):
        kind, side = SIDES[i // 2], i % 2
        for j in range(7):
            step = 1e-4 * abs(leaves[i][j])
            up, down = T[1 + steps.index((i, j, 1.0))], T[1 + steps.index((i, j, -1.0))]
            central, fwd, bwd = (up - down) / (2 * step), (up - T[0]) / step, (T[0] - down) / step
            g = np.asarray(jac[i][:, j])
            for b in range(len(wps)):
                if ratios[b][kind][side][j] < 1 - 1e-3:  # no row of this side is near its limit: inactive
                    assert g[b] == 0.0, (kind, side, j, b, g[b])
                    zero += 1
                elif abs(central[b]) > 1e-6 * T[0, b] and abs(fwd[b] - bwd[b]) <= 1e-3 * abs(central[b]):
                    rel.append(abs(g[b] - central[b]) / abs(central[b]))
                    active.add(kind)
    rel = np.asarray(rel)
    assert active == set(SIDES), active
    assert zero > 0 and len(rel) >= 10
    assert np.median(rel) <= 1e-4 and rel.max() <= 1e-2, (np.median(rel), rel.max())


def test_motion_time_with_both_sides_matches_finite_differences(monkeypatch):
    rng = np.random.default_rng(23)
    wps = jnp.asarray(rng.uniform(-1, 1, (4, 5, 3)))
    limits = jtotp.Limits(velocity=2.0, acceleration=10.0, jerk=(-60.0, 100.0))
    f = lambda w, **kw: jtotp.motion_time(w, limits, n_grid=80, jerk_sides="both", **kw)
    T, status = jtotp.motion_time(wps, limits, n_grid=80, jerk_sides="both", has_aux=True)
    assert np.all(status == jtotp.Status.OK)
    with monkeypatch.context() as m:  # retime's jerk-free phase as motion_time's (which asks for duals): to tol
        m.setattr(slp, "JERK_FREE_GAP", 0.0)
        ref = jtotp.retime(np.asarray(wps), limits, n_grid=80, jerk_sides="both")
    np.testing.assert_allclose(T, ref.duration, rtol=1e-12)
    assert np.all(ref.duration > jtotp.retime(np.asarray(wps), limits, n_grid=80).duration)  # other rows
    g = jax.grad(lambda w: f(w).sum())(wps)
    d = jnp.asarray(rng.normal(size=wps.shape))
    eps = 1e-5
    fd = (f(wps + eps * d, tol=1e-11) - f(wps - eps * d, tol=1e-11)) / (2 * eps)
    rel = np.abs(np.sum(g * d, axis=(1, 2)) - fd) / np.abs(fd)
    assert np.median(rel) <= 1e-4 and rel.max() <= 1e-2, rel


# ---- one definition, every consumer -----------------------------------------------------------------------------

def test_every_consumer_reads_the_same_definitions(monkeypatch):
    """Halving the jerk family's bounds inside `constraints.problem` moves HiGHS, the IPM and the gradient alike:
    each then equals the problem with half the jerk limit."""
    wps = np.random.default_rng(24).uniform(-2, 2, (4, 6, 7))
    limits = jtotp.Limits(velocity=2.0, acceleration=10.0, jerk=100.0)
    half = limits.replace(jerk=50.0)
    grad = lambda lim: jax.grad(lambda w: jtotp.motion_time(w, lim, n_grid=60).sum())(jnp.asarray(wps))
    want = {b: jtotp.retime(wps, half, n_grid=60, backend=b).duration for b in ("highs", "ipm")}
    g_half = grad(half)
    build = constraints.problem

    def halved(quantities, delta, lower, upper, names, select=True, slope=None, ends=None, accel=None,
               levelled=False):
        scale = lambda d: {k: (0.5 * v if k == "jerk" else v) for k, v in d.items()}
        return build(quantities, delta, scale(lower), scale(upper), names, select, slope, ends, accel, levelled)

    monkeypatch.setattr(constraints, "problem", halved)
    jtotp.sensitivity._term_gradients.clear_cache()  # its compilation traced the unpatched definitions
    for backend in ("highs", "ipm"):
        got = jtotp.retime(wps, limits, n_grid=60, backend=backend).duration
        np.testing.assert_allclose(got, want[backend], rtol=1e-9)
    np.testing.assert_allclose(grad(limits), g_half, rtol=1e-6, atol=1e-9 * float(jnp.abs(g_half).max()))
    monkeypatch.undo()
    jtotp.sensitivity._term_gradients.clear_cache()


def test_a_failed_multiplier_solve_is_a_status_not_a_zero_gradient(monkeypatch):
    wps = np.random.default_rng(25).uniform(-1, 1, (3, 5, 3))
    limits = jtotp.Limits(velocity=2.0, acceleration=10.0, jerk=100.0)
    monkeypatch.setattr(slp, "_duals", lambda *args: None)  # as when the dual LP ends in numerical trouble
    T, status = jtotp.motion_time(jnp.asarray(wps), limits, has_aux=True)
    assert np.all(status == jtotp.Status.SOLVER_ERROR)
    res, _ = solve_batch(wps, limits, duals=True)
    assert all("KKT multipliers failed" in m for m in res.message), res.message
    # the time itself is valid: retime's, its jerk-free phase to tol as in a solve with duals (not JERK_FREE_GAP)
    monkeypatch.setattr(slp, "JERK_FREE_GAP", 0.0)
    np.testing.assert_allclose(T, jtotp.retime(wps, limits).duration, rtol=1e-12)


def test_ramp_interval_with_an_end_acceleration_against_a_dense_scan():
    """`ramp_interval` with the end's acceleration term (offset): its (floor, cap) lies inside the x >= 0 where
    lower <= (coef (x - e) + offset)(sqrt x + sqrt e) <= upper, reaches that set's edge at the cap, is empty
    (floor inf) only where no x holds, and with offset 0 equals the form without one."""
    rng = np.random.default_rng(7)
    xs = np.linspace(0.0, 30.0, 60001)
    for _ in range(300):
        coef, off = rng.normal(size=1), 2 * rng.normal(size=1)
        e = np.array(rng.random() * 2 if rng.random() < 0.8 else 0.0)
        lower, upper = -5 * rng.random(1), 5 * rng.random(1)
        lo, hi = constraints.ramp_interval(coef, lower, upper, e, off)
        g = (coef * (xs - e) + off) * (np.sqrt(xs) + np.sqrt(e))
        holds = (g >= lower) & (g <= upper)
        if np.isinf(lo):
            assert not holds.any(), (coef, off, e)
            continue
        inside = (xs >= lo) & (xs <= hi)
        assert np.all(np.maximum(g - upper, lower - g)[inside] <= 1e-9), (coef, off, e)
        if hi < 29:
            assert not holds[np.searchsorted(xs, hi + 1e-3)], (coef, off, e)
        c3, lo3, hi3 = rng.normal(size=3), -4 * rng.random(3), 4 * rng.random(3)
        np.testing.assert_allclose(constraints.ramp_interval(c3, lo3, hi3, e, np.zeros(3)),
                                   constraints.ramp_interval(c3, lo3, hi3, e), rtol=1e-12)
