"""Why a path is infeasible: every INFEASIBLE status names the node, its s, the joint and the limit, on both
backends; the gravity cases are confirmed with MuJoCo C's gravity torque at the pose named."""

import importlib.resources
import re

import mujoco
import numpy as np
import pytest

import jtotp
from jtotp.examples import example_paths
from reference import mujoco_inverse, spline_derivatives

BUNDLED = str(importlib.resources.files("jtotp").joinpath("data/panda.xml"))
WHERE = re.compile(r"at node (\d+) \(s = ([0-9.e-]+)\)")


def where(message):
    """(node, s) named in a message."""
    m = WHERE.search(message)
    assert m, message
    return int(m.group(1)), float(m.group(2))


def gravity(model, q):
    zero = np.zeros(model.nv)
    return mujoco_inverse(model, q, zero, zero)


@pytest.fixture(scope="module")
def panda():
    return jtotp.Robot.default(), mujoco.MjModel.from_xml_path(BUNDLED), example_paths()[:3]


@pytest.mark.parametrize("backend", ["highs", "ipm"])
def test_gravity_at_the_ends(panda, backend):
    robot, model, paths = panda
    weak = robot.limits.replace(torque=0.05 * np.asarray(robot.limits.torque))
    res = jtotp.retime(paths, weak, robot=robot, backend=backend)
    assert np.all(res.status == jtotp.Status.INFEASIBLE)
    for w, msg in zip(paths, res.message):
        node, s = where(msg)
        assert node in (0, 100) and s == node / 100 and "cannot hold still" in msg and "torque limit" in msg, msg
        joint = re.search(r"at joint '(joint\d)'", msg).group(1)
        j = robot.joint_names.index(joint)
        g = gravity(model, w[0 if node == 0 else -1])[j]
        assert abs(g) > weak.torque[j]
        assert f"{g:.4g}" in msg


@pytest.mark.parametrize("backend", ["highs", "ipm"])
def test_gravity_at_a_pose_between(panda, backend):
    robot, model, paths = panda
    q = spline_derivatives(paths[2], np.linspace(0, 1, 101))[0]
    g = np.abs([gravity(model, qk) for qk in q])  # (N+1, dof)
    j = int(np.argmax(g[1:-1].max(axis=0) - g[[0, -1]].max(axis=0)))
    torque = np.array(robot.limits.torque, float)
    torque[j] = 0.5 * (g[[0, -1], j].max() + g[1:-1, j].max())  # holds at the ends, not between
    res = jtotp.retime(paths[2], robot.limits.replace(torque=torque), robot=robot, backend=backend)
    assert res.status == jtotp.Status.INFEASIBLE
    node, s = where(res.message)
    assert f"joint '{robot.joint_names[j]}'" in res.message and "torque limit" in res.message, res.message
    assert 0 < node < 100 and s == pytest.approx(node / 100)
    assert g[node, j] > torque[j]  # MuJoCo C: gravity beyond the limit at the node named
    assert node == np.flatnonzero(g[:, j] > torque[j])[0]  # the first such node


@pytest.mark.parametrize("backend", ["highs", "ipm"])
def test_torque_rate_that_no_speed_meets(panda, backend):
    robot, _, paths = panda
    res = jtotp.retime(paths[:2], robot.limits.replace(torque_rate=1e-4), robot=robot, backend=backend)
    assert np.all(res.status == jtotp.Status.INFEASIBLE)
    for msg in res.message:
        node, s = where(msg)
        assert 0 < node < 100 and s == pytest.approx(node / 100)
        assert re.search(r"the torque rate limit of joint 'joint\d'", msg) and "slowest motion" in msg, msg
