"""Torque limits that fall with speed (Limits.torque_speed_slope) and joint friction (MJCF damping, frictionloss):
the torques recomputed by MuJoCo C (mj_inverse, plus f_c sign(qd)) within torque - k |qd| at the nodes and over
1 kHz samples, never faster than without them, an exact one-joint check against SLSQP on the same discrete
problem, the Coulomb term as an exact shift of the limits, the gradient against central differences, and the
boundary's errors."""

import importlib.resources
import re

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy.optimize import minimize

import jtotp
from jtotp.examples import example_paths
from reference import kinematics, spline_derivatives

BUNDLED = str(importlib.resources.files("jtotp").joinpath("data/panda.xml"))
DAMPING = np.array([3.0, 3.0, 3.0, 3.0, 0.5, 0.5, 0.5])  # N m s / rad
FRICTIONLOSS = np.array([2.0, 2.0, 1.5, 1.5, 0.4, 0.4, 0.4])  # N m
SLOPE = np.array([1.0, 1.0, 1.0, 1.0, 2.0, 2.0, 2.0])  # the lower rows of joints 1-4 get chords (b > k), 5-7 tangents


def fast(robot) -> jtotp.Limits:
    """The data sheet's torque limits with 2x its velocity and 4x its acceleration limits, so that the torque binds
    (with the data sheet's own, the bundled paths stay below half of it)."""
    sheet = robot.limits
    return jtotp.Limits(velocity=2 * sheet.velocity, acceleration=4 * sheet.acceleration, torque=sheet.torque)


@pytest.fixture(scope="module")
def frictional(tmp_path_factory):
    """The bundled Panda with damping and frictionloss on every joint (a copy of panda.xml)."""
    xml = open(BUNDLED).read()
    for j in range(7):
        xml = re.sub(f'(<joint name="joint{j + 1}")', rf'\1 damping="{DAMPING[j]}" frictionloss="{FRICTIONLOSS[j]}"',
                     xml)
    path = tmp_path_factory.mktemp("friction") / "panda_friction.xml"
    path.write_text(xml)
    robot = jtotp.Robot.from_file(str(path))
    model = mujoco.MjModel.from_xml_path(str(path))
    model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT | mujoco.mjtDisableBit.mjDSBL_CONTACT)
    return robot, model, str(path)


def motor_torque(model, q, qd, qdd):
    """MuJoCo C's inverse dynamics with the joints' friction, (M, 7): mj_inverse with constraints off gives
    M qdd + bias - qfrc_passive, where the passive force of damping is -b qd; frictionloss is a constraint force
    in MuJoCo (off here), so f_c sign(qd) is added from mjModel.dof_frictionloss."""
    d = mujoco.MjData(model)
    out = []
    for qk, vk, ak in zip(q, qd, qdd):
        d.qpos[:], d.qvel[:], d.qacc[:] = qk, vk, ak
        mujoco.mj_inverse(model, d)
        out.append(d.qfrc_inverse.copy())
    return np.array(out) + model.dof_frictionloss * np.sign(qd)


def test_friction_is_read_from_the_model_and_can_be_switched_off(frictional):
    robot, model, path = frictional
    np.testing.assert_array_equal(robot.damping, DAMPING)
    np.testing.assert_array_equal(robot.frictionloss, FRICTIONLOSS)
    assert jtotp.Robot.default().friction is None  # panda.xml has none: its results do not change
    assert jtotp.Robot.from_file(path, friction=False).friction is None
    other = robot.with_friction(damping=0.0)
    assert other.friction is not None and not np.any(other.damping) and np.all(other.frictionloss == FRICTIONLOSS)
    # the model's own treatment: mj_inverse's damping is +b qd (the passive force's negative)
    rigid = model.__copy__()
    rigid.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_DAMPER)
    taus = []
    for mdl in (model, rigid):
        d = mujoco.MjData(mdl)
        d.qpos[:], d.qvel[:], d.qacc[:] = 0.1, 0.7, 0.3
        mujoco.mj_inverse(mdl, d)
        taus.append(d.qfrc_inverse.copy())
    np.testing.assert_allclose(taus[0] - taus[1], DAMPING * 0.7, rtol=1e-12, atol=1e-12)


@pytest.fixture(scope="module")
def solved(frictional):
    robot, _, _ = frictional
    paths = example_paths()[:3]
    lim = fast(robot)
    plain = jtotp.Robot.from_file(frictional[2], friction=False)
    free = jtotp.retime(paths, lim, robot=plain, backend="highs")
    res = jtotp.retime(paths, lim.replace(torque_speed_slope=SLOPE), robot=robot, backend="highs")
    return paths, lim, free, res


def test_mujoco_torques_within_the_falling_limit_at_the_nodes(frictional, solved):
    robot, model, _ = frictional
    paths, lim, _, res = solved
    assert np.all(res.status == jtotp.Status.OK), res.message
    hi = np.asarray(lim.torque)
    worst = 0.0
    for i, w in enumerate(paths):
        x = res.x[i]
        q, dq, ddq = spline_derivatives(w, res.s)  # scipy's spline, not jtotp's
        k = kinematics(dq, ddq, res.s, x)
        tau = motor_torque(model, q, k["qd"], k["qdd"])
        falls = SLOPE * np.abs(k["qd"])
        assert np.all(tau + falls <= hi * (1 + 1e-6)), np.max((tau + falls) / hi)
        assert np.all(tau - falls >= -hi * (1 + 1e-6)), np.max((falls - tau) / hi)
        worst = max(worst, np.max((np.abs(tau) + falls) / hi))
        # jtotp's torques are MuJoCo's inside the path (at the ends qd = 0: jtotp keeps f_c sign(q'), MuJoCo 0)
        np.testing.assert_allclose(res.tau[i][1:-1], tau[1:-1], rtol=1e-7, atol=1e-7 * hi.max())
    assert worst > 1 - 1e-6  # the falling limit binds


def test_never_faster_and_slower_where_it_binds(frictional, solved):
    robot, _, path = frictional
    paths, lim, free, res = solved
    assert np.all(free.status == jtotp.Status.OK)
    bundled = jtotp.retime(paths, lim, robot=jtotp.Robot.default(), backend="highs")
    zero = jtotp.retime(paths, lim.replace(torque_speed_slope=0.0), robot=jtotp.Robot.from_file(path, friction=False),
                        backend="highs")
    np.testing.assert_array_equal(zero.duration, free.duration)  # slope 0, no friction: the plain rows
    np.testing.assert_allclose(bundled.duration, free.duration, rtol=1e-12)  # the same dynamics (model key aside)
    assert np.all(res.duration > free.duration * 1.002)  # strictly slower: 0.3-0.8% on these paths
    for variant in (dict(robot=robot), dict(robot=jtotp.Robot.from_file(path, friction=False),
                                            limits=lim.replace(torque_speed_slope=SLOPE))):
        one = jtotp.retime(paths, variant.get("limits", lim), robot=variant["robot"], backend="highs")
        assert np.all(one.status == jtotp.Status.OK)
        assert np.all(one.duration >= free.duration * (1 - 1e-12)) and np.all(one.duration <= res.duration * (1 + 1e-9))


def test_dense_samples_with_friction_within_the_falling_limit(frictional):
    robot, model, _ = frictional
    paths = example_paths()[:2]
    lim = fast(robot).replace(torque_speed_slope=SLOPE)
    res = jtotp.retime(paths, lim, robot=robot, backend="highs", dense_check=1000.0)
    assert np.all(res.status == jtotp.Status.OK), res.message
    hi = np.asarray(lim.torque)
    for i in range(2):
        traj = res[i].sample(1000.0)
        tau = motor_torque(model, traj.q, traj.qd, traj.qdd)
        moving = np.all(traj.qd != 0, axis=1)
        np.testing.assert_allclose(traj.tau[moving], tau[moving], rtol=1e-7, atol=1e-7 * hi.max())
        ratio = np.maximum((tau + SLOPE * np.abs(traj.qd)) / hi, (SLOPE * np.abs(traj.qd) - tau) / hi)
        assert ratio.max() <= 1 + 1.1e-3, ratio.max()
        assert res[i].check()["torque"]["ratio"] <= 1 + 1e-3


def test_static_friction_holds_against_gravity_at_the_ends():
    """Joint 2 lowered 0.7 -> 1.0 rad along gravity (|g| 46.6-47.8 N m) under a torque limit of 46: without friction
    the robot cannot hold still at the start; with 4 N m of frictionloss the torque rows' slowest value there,
    g + f_c sign(q'), is within it (static friction holds the pose), and the path is retimed, MuJoCo C's torques
    within the limit inside the path and [g - f_c, g + f_c] meeting it at the ends."""
    robot = jtotp.Robot.default()
    w = np.tile([0.0, 0.7, 0.0, -1.5, 0.0, 1.5, 0.0], (2, 1))
    w[1, 1] = 1.0
    hi = np.array(robot.limits.torque, np.float64)
    hi[1] = 46.0
    lim = robot.limits.replace(torque=hi, jerk=None, torque_rate=None)
    rigid = jtotp.retime(w, lim, robot=robot)
    assert rigid.status == jtotp.Status.INFEASIBLE and "cannot hold still at node 0" in rigid.message, rigid.message
    fc = np.zeros(7)
    fc[1] = 4.0
    res = jtotp.retime(w, lim, robot=robot.with_friction(frictionloss=fc))
    assert res.ok, res.message
    model = mujoco.MjModel.from_xml_path(BUNDLED)
    model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT | mujoco.mjtDisableBit.mjDSBL_CONTACT)
    model.dof_frictionloss[:] = fc
    q, dq, ddq = spline_derivatives(w, res.s)
    k = kinematics(dq, ddq, res.s, res.x)
    tau = motor_torque(model, q, k["qd"], k["qdd"])
    tau[[0, -1]] += fc * np.sign(dq[[0, -1]])  # at the ends qd = 0: the rows keep f_c sign(q'), MuJoCo 0
    assert np.all(np.abs(tau) <= hi * (1 + 1e-6)), np.max(np.abs(tau) / hi)
    g = motor_torque(model, q[[0, -1]], np.zeros((2, 7)), np.zeros((2, 7)))  # holding still: gravity alone
    assert np.all((g - fc <= hi) & (g + fc >= -hi)) and abs(g[0, 1]) > hi[1], g


def test_coulomb_friction_is_a_shift_of_the_limits():
    """f_c sign(q') on a path whose joints each move one way: the motor's limits (-F, F) on tau_rb + f_c s are
    the rigid-body limits (-F - f_c s, F - f_c s), on both backends."""
    robot = jtotp.Robot.default()
    w = np.linspace([0.0, 0.0, 0.0, -2.0, 0.0, 1.0, 0.0], [1.0, -0.5, 0.4, -1.2, 0.6, 1.8, -0.8], 4)
    fc = np.array([8.0, 8.0, 6.0, 6.0, 2.0, 2.0, 2.0])
    s = np.sign(w[-1] - w[0])
    sheet = robot.limits
    lim = jtotp.Limits(velocity=3 * sheet.velocity, acceleration=5 * sheet.acceleration, torque=sheet.torque)
    F = np.asarray(lim.torque)
    shifted = jtotp.retime(w, lim.replace(torque=(-F - fc * s, F - fc * s)), robot=robot, backend="highs")
    for backend in ("highs", "ipm"):
        res = jtotp.retime(w, lim, robot=robot.with_friction(frictionloss=fc), backend=backend)
        assert res.status == jtotp.Status.OK, res.message
        np.testing.assert_allclose(res.duration, shifted.duration, rtol=1e-12 if backend == "highs" else 1e-6)
    assert shifted.duration > jtotp.retime(w, lim, robot=robot, backend="highs").duration * 1.001


def test_one_slide_joint_against_slsqp(tmp_path):
    """A block of mass m on a slide joint, damping b, torque limit F, slope k >= b (so both rows' sqrt terms are
    concave where bounded: the rows jtotp solves are the true ones): the discrete problem written from the physics
    (tau = m L u + b L sdot, L the path's length) and solved by SLSQP in sdot, from a slow start."""
    m, b, k, F, L, n = 2.0, 3.0, 4.0, 10.0, 1.5, 20
    (tmp_path / "block.xml").write_text(f"""<mujoco><option gravity="0 0 0"/><worldbody><body>
        <joint name="x" type="slide" axis="1 0 0" damping="{b}"/><geom type="box" size=".1 .1 .1" mass="{m}"/>
        </body></worldbody></mujoco>""")
    robot = jtotp.Robot.from_file(str(tmp_path / "block.xml"))
    lim = jtotp.Limits(acceleration=20.0, torque=F, torque_speed_slope=k)
    res = jtotp.retime(np.array([[0.0], [L]]), lim, robot=robot, n_grid=n, backend="highs", tol=1e-12)
    assert res.status == jtotp.Status.OK, res.message
    s = res.s
    delta = np.diff(s)

    def profile(z):
        """sdot at the nodes, the forward u_k (node N: u_{N-1}) and the segment times."""
        sd = np.concatenate([[0.0], z, [0.0]])
        u = np.diff(sd ** 2) / (2 * delta)
        return sd, np.concatenate([u, u[-1:]]), 2 * delta / (sd[:-1] + sd[1:])

    def rows(z):  # >= 0: tau + k |qd| <= F, tau - k |qd| >= -F, |qdd| <= 20
        sd, u, _ = profile(z)
        tau = m * L * u + b * L * sd
        return np.concatenate([F - tau - k * L * sd, tau - k * L * sd + F, 20.0 - np.abs(L * u)])

    ref = minimize(lambda z: profile(z)[2].sum(), np.full(n - 1, 0.05), method="SLSQP",
                   constraints=[{"type": "ineq", "fun": rows}], bounds=[(1e-9, None)] * (n - 1),
                   options=dict(ftol=1e-15, maxiter=1000))
    assert rows(ref.x).min() > -1e-9
    np.testing.assert_allclose(res.duration, ref.fun, rtol=1e-7)
    np.testing.assert_allclose(res.sdot[1:-1], ref.x, rtol=1e-4, atol=1e-6)
    assert res.duration > jtotp.retime(np.array([[0.0], [L]]), lim.replace(torque_speed_slope=None),
                                       robot=robot.with_friction(damping=0.0), n_grid=n, backend="highs").duration


FD_TOL = 1e-11
EPS = 1e-5


@pytest.mark.parametrize("jerk_sides", ["forward", "both"])
def test_gradient_with_friction_and_slope_matches_central_differences(frictional, jerk_sides):
    robot, _, _ = frictional
    wps = jnp.asarray(example_paths()[:1])
    lim = fast(robot).replace(torque_speed_slope=jnp.asarray(SLOPE))
    kw = dict(robot=robot, jerk_sides=jerk_sides, backend="highs")
    T, status = jtotp.motion_time(wps, lim, has_aux=True, **kw)
    assert np.all(status == jtotp.Status.OK)
    grad = jax.grad(lambda w: jtotp.motion_time(w, lim, **kw).sum())(wps)
    d = jnp.asarray(np.random.default_rng(2).normal(size=wps.shape)) * 0.1
    f = lambda w: jtotp.motion_time(w, lim, tol=FD_TOL, **kw)
    fd = (f(wps + EPS * d) - f(wps - EPS * d)) / (2 * EPS)
    np.testing.assert_allclose(jnp.sum(grad * d, axis=(1, 2)), fd, rtol=1e-4)
    g = jax.grad(lambda k: jtotp.motion_time(wps, lim.replace(torque_speed_slope=k), **kw).sum())(lim.torque_speed_slope)
    e = jnp.asarray(np.random.default_rng(3).normal(size=7))
    t = lambda k: float(jtotp.motion_time(wps, lim.replace(torque_speed_slope=k), tol=FD_TOL, **kw).sum())
    fd_k = (t(lim.torque_speed_slope * (1 + EPS * e)) - t(lim.torque_speed_slope * (1 - EPS * e))) / (2 * EPS)
    assert np.sum(g) > 0
    np.testing.assert_allclose(jnp.sum(g * lim.torque_speed_slope * e), fd_k, rtol=1e-4)


def test_bad_values_at_the_boundary(frictional):
    robot, _, _ = frictional
    w = example_paths()[0]
    lim = fast(robot)
    for bad, match in ((-1.0, ">= 0"), (np.ones(3), r"shape \(7,\)"), ((0.0, 1.0), "not a \\(lower, upper\\) pair"),
                       (np.nan, "NaN")):
        with pytest.raises(ValueError, match=match):
            jtotp.retime(w, lim.replace(torque_speed_slope=bad), robot=robot)
    with pytest.raises(ValueError, match=r"\(2, 7\) for one row per path"):
        jtotp.retime(np.stack([w, w]), lim.replace(torque_speed_slope=np.ones((3, 7))), robot=robot)
    with pytest.raises(ValueError, match="needs a torque limit"):
        jtotp.retime(w[:, :2], jtotp.Limits(velocity=1.0, torque_speed_slope=1.0))
    with pytest.raises(ValueError, match=">= 0"):
        jtotp.motion_time(jnp.asarray(w), lim.replace(torque_speed_slope=-1.0), robot=robot)
    with pytest.raises(ValueError, match=r"scalar or \(7,\)"):
        jtotp.motion_time(jnp.asarray(w), lim.replace(torque_speed_slope=np.ones(3)), robot=robot)
    for bad in (-1.0, np.ones(3), np.inf):
        with pytest.raises(ValueError, match="robot damping"):
            robot.with_friction(damping=bad)
    res = jtotp.retime(np.stack([w, w]), lim.replace(torque_speed_slope=np.stack([SLOPE, 0 * SLOPE])), robot=robot,
                       backend="highs")  # per path slopes
    one = jtotp.retime(w, lim.replace(torque_speed_slope=SLOPE), robot=robot, backend="highs")
    np.testing.assert_allclose(res.duration[0], one.duration, rtol=1e-12)
    assert res.duration[1] < res.duration[0]


def test_the_ipm_agrees_with_highs(frictional):
    """Consistency, not a reference: the batched IPM linearises the same rows (`Second.linear`) at its iterates,
    in its jerk-free stage and its third-order ones (a jerk limit)."""
    robot, _, _ = frictional
    paths = example_paths()[:3]
    lim = fast(robot).replace(torque_speed_slope=SLOPE, jerk=4 * np.asarray(robot.limits.jerk))
    highs = jtotp.retime(paths, lim, robot=robot, backend="highs")
    ipm = jtotp.retime(paths, lim, robot=robot, backend="ipm")
    assert np.all(ipm.status == jtotp.Status.OK), ipm.message
    np.testing.assert_allclose(ipm.duration, highs.duration, rtol=1e-8)


def test_command_line_slope_and_friction(frictional, tmp_path):
    from jtotp.cli import main

    robot, _, path = frictional
    paths = example_paths()[:2]
    np.savez(tmp_path / "p.npz", waypoints=paths)
    out = tmp_path / "r.npz"
    args = ["retime", str(tmp_path / "p.npz"), "--robot", path, "--torque-speed-slope", ",".join(map(str, SLOPE)),
            "--out", str(out), "--no-dense-check"]
    lim = robot.limits.replace(torque_speed_slope=SLOPE)
    assert main(args) == 0
    np.testing.assert_allclose(np.load(out)["duration"], jtotp.retime(paths, lim, robot=robot).duration, rtol=1e-12)
    assert main(args + ["--no-friction"]) == 0
    plain = jtotp.Robot.from_file(path, friction=False)
    np.testing.assert_allclose(np.load(out)["duration"], jtotp.retime(paths, lim, robot=plain).duration, rtol=1e-12)
