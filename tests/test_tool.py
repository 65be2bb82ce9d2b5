"""Tool-point (Cartesian) speed and acceleration limits on the bundled Panda's flange: the tool speed recomputed
with MuJoCo C's site Jacobian (mj_jacSite) at the nodes and over 1 kHz samples, the limit binding, both backends,
and the gradient of the motion time against central finite differences."""

import importlib.resources

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import jtotp
from jtotp.examples import example_paths
from reference import spline_derivatives

BUNDLED = str(importlib.resources.files("jtotp").joinpath("data/panda.xml"))


@pytest.fixture(scope="module")
def panda():
    model = mujoco.MjModel.from_xml_path(BUNDLED)
    return jtotp.Robot.default(), model, example_paths()[:3]


def flange_velocity(model, q, qd):
    """The flange's linear velocity J(q) qd (M, 3) from MuJoCo C, at joint states (M, 7)."""
    d = mujoco.MjData(model)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "flange")
    jac = np.zeros((3, model.nv))
    out = []
    for qk, vk in zip(q, qd):
        d.qpos[:] = qk
        mujoco.mj_kinematics(model, d)
        mujoco.mj_comPos(model, d)
        mujoco.mj_jacSite(model, d, jac, None, site)
        out.append(jac @ vk)
    return np.array(out)


def test_bundled_robot_has_a_flange_site(panda):
    robot, model, _ = panda
    assert robot.tool_site == "flange"
    d = mujoco.MjData(model)
    mujoco.mj_kinematics(model, d)
    site, body = (mujoco.mj_name2id(model, t, n) for t, n in ((mujoco.mjtObj.mjOBJ_SITE, "flange"),
                                                                   (mujoco.mjtObj.mjOBJ_BODY, "link7")))
    # link 8's origin: 0.107 m along joint 7's axis (the data sheet's flange)
    np.testing.assert_allclose(d.site_xpos[site] - d.xpos[body], d.xmat[body].reshape(3, 3)[:, 2] * 0.107,
                               atol=1e-12)
    with pytest.raises(jtotp.RobotModelError, match="'nope' is not a site"):
        jtotp.Robot.from_file(BUNDLED, tool_site="nope")


@pytest.mark.parametrize("speed", [0.25, 1.0])
def test_tool_speed_within_the_limit_at_nodes_and_samples(panda, speed):
    robot, model, paths = panda
    free = jtotp.retime(paths, robot.limits, robot=robot, backend="highs", dense_check=1000.0)
    res = jtotp.retime(paths, robot.limits.replace(tool_speed=speed), robot=robot, backend="highs",
                       dense_check=1000.0)
    assert np.all(res.status == jtotp.Status.OK), res.message
    assert np.all(res.duration > free.duration * 1.01)  # the limit binds on every path
    for i, w in enumerate(paths):
        q, dq, _ = spline_derivatives(w, res.s)  # scipy's spline, not jtotp's
        nodes = np.linalg.norm(flange_velocity(model, q, dq * np.sqrt(res.x[i])[:, None]), axis=1)
        assert nodes.max() <= speed * (1 + 1e-6)
        assert nodes.max() >= speed * 0.99  # and nearly reached (the dense repair shrinks the bound locally)
        traj = res[i].sample(1000.0)
        sampled = np.linalg.norm(flange_velocity(model, traj.q, traj.qd), axis=1)
        assert sampled.max() <= speed * 1.001, sampled.max() / speed
        np.testing.assert_allclose(traj.tool_speed, sampled, rtol=1e-9, atol=1e-12)


def test_backends_agree_and_per_path_speeds(panda):
    robot, _, paths = panda
    speeds, accelerations = np.array([0.25, 0.5, 1.0]), np.array([5.0, 3.0, 2.0])
    for jerk in (None, robot.limits.jerk):
        lim = robot.limits.replace(jerk=jerk, torque_rate=None, tool_speed=speeds, tool_acceleration=accelerations)
        highs = jtotp.retime(paths, lim, robot=robot, backend="highs")
        ipm = jtotp.retime(paths, lim, robot=robot, backend="ipm")
        assert np.all(highs.status == jtotp.Status.OK) and np.all(ipm.status == jtotp.Status.OK)
        np.testing.assert_allclose(ipm.duration, highs.duration, rtol=1e-6)
        for i in range(3):
            one = jtotp.retime(paths[i], lim.replace(tool_speed=speeds[i], tool_acceleration=accelerations[i]),
                               robot=robot, backend="highs")
            np.testing.assert_allclose(one.duration, highs.duration[i], rtol=1e-12)


def test_tool_acceleration_within_the_limit(panda):
    robot, model, paths = panda
    lim = robot.limits.replace(jerk=None, torque_rate=None)
    free = jtotp.retime(paths[:2], lim, robot=robot, backend="highs")
    res = jtotp.retime(paths[:2], lim.replace(tool_acceleration=2.0), robot=robot, backend="highs")
    assert np.all(res.status == jtotp.Status.OK) and np.all(res.duration > free.duration * 1.01)
    for i, w in enumerate(paths[:2]):
        # the flange's acceleration at the nodes by central differences of MuJoCo C's velocity along the path
        s, x = res.s, res.x[i]
        u = np.concatenate([np.diff(x) / (2 * np.diff(s)), [(x[-1] - x[-2]) / (2 * (s[-1] - s[-2]))]])
        h = 1e-6
        q, dq, ddq = spline_derivatives(w, s)
        vel = lambda e: flange_velocity(model, q + e * dq, dq + e * ddq)  # d/ds of J q' = (J q')'
        second = (vel(h) - vel(-h)) / (2 * h)
        acc = second * x[:, None] + flange_velocity(model, q, dq) * u[:, None]
        norm = np.linalg.norm(acc, axis=1)
        assert norm.max() <= 2.0 * (1 + 1e-6)
        assert norm.max() >= 2.0 * 0.88  # the inner polytope is at most 11% conservative


def test_tool_limits_need_a_tool_site():
    lim = jtotp.Limits(velocity=1.0, tool_speed=0.5)
    with pytest.raises(ValueError, match="tool site"):
        jtotp.retime(np.zeros((2, 7)) + [[0] * 7, [1] * 7], lim)
    with pytest.raises(ValueError, match="positive scalar"):
        jtotp.retime(np.zeros((2, 7)), jtotp.Limits(velocity=1.0, tool_speed=(-1.0, 1.0)), robot=jtotp.Robot.default())


FD_TOL = 1e-11
EPS = 1e-5


def test_gradient_matches_central_differences(panda):
    """Tool speed and tool acceleration at once, both binding (one gradient program for both: CI time): the
    waypoints' gradient and dT/d(tool_speed) against central differences. The tool-acceleration families' 13
    direction rows and their far-end rows (jerk_sides="both": both families) reach the gradient: their
    multipliers have one column per direction."""
    robot, _, paths = panda
    wps = jnp.asarray(paths[:2])
    lim = robot.limits.replace(jerk=None, torque_rate=None, tool_speed=jnp.asarray(0.5),
                               tool_acceleration=jnp.asarray(2.0))
    kw = dict(robot=robot, jerk_sides="both")
    T, status = jtotp.motion_time(wps, lim, has_aux=True, **kw)
    assert np.all(status == jtotp.Status.OK)
    for kind in ("tool_speed", "tool_acceleration"):  # each limit binds
        assert np.all(T > jtotp.motion_time(wps, lim.replace(**{kind: None}), **kw) * (1 + 1e-3)), kind
    grad = jax.grad(lambda w: jtotp.motion_time(w, lim, **kw).sum())(wps)
    d = jnp.asarray(np.random.default_rng(0).normal(size=wps.shape)) * 0.1
    f = lambda w: jtotp.motion_time(w, lim, tol=FD_TOL, **kw)
    fd = (f(wps + EPS * d) - f(wps - EPS * d)) / (2 * EPS)
    np.testing.assert_allclose(jnp.sum(grad * d, axis=(1, 2)), fd, rtol=1e-4)
    g = jax.grad(lambda v: jtotp.motion_time(wps, lim.replace(tool_speed=v), **kw).sum())(lim.tool_speed)
    t = lambda v: float(jtotp.motion_time(wps, lim.replace(tool_speed=v), tol=FD_TOL, **kw).sum())
    fd_v = (t(0.5 * (1 + EPS)) - t(0.5 * (1 - EPS))) / (2 * 0.5 * EPS)
    assert g < 0
    np.testing.assert_allclose(g, fd_v, rtol=1e-4)


def test_command_line_tool_speed(panda, tmp_path, capsys):
    from jtotp.cli import main

    robot, _, paths = panda
    np.savez(tmp_path / "p.npz", waypoints=paths[:2])
    out = tmp_path / "r.npz"
    assert main(["retime", str(tmp_path / "p.npz"), "--robot", "default", "--tool-speed", "0.5", "--out", str(out),
                 "--no-dense-check"]) == 0
    ref = jtotp.retime(paths[:2], robot.limits.replace(tool_speed=0.5), robot=robot)
    np.testing.assert_allclose(np.load(out)["duration"], ref.duration, rtol=1e-12)
    assert main(["retime", str(tmp_path / "p.npz"), "--velocity", "1", "--tool-speed", "0.5", "--out", str(out)]) == 2
    assert "tool site" in capsys.readouterr().err
    assert main(["retime", str(tmp_path / "p.npz"), "--robot", "default", "--tool-site", "nope", "--tool-speed",
                 "0.5", "--out", str(out)]) == 2
    assert "'nope' is not a site" in capsys.readouterr().err
