"""The torque-headroom test (`jtotp.headroom`) against an exact LP per node and joint (scipy), MuJoCo C's terms
against MJX's, and which gradients compile the pull-back through MJX early."""

import numpy as np
import pytest
from scipy.optimize import linprog

import jtotp
from jtotp import _cache, constraints, headroom, path, sensitivity
from jtotp.examples import example_paths
from jtotp.limits import normalise

S = np.linspace(0.0, 1.0, 101)


@pytest.fixture(scope="module")
def robot():
    return jtotp.Robot.default()


def states(i):
    p = path.sample_spline(np.asarray(example_paths()[i]), S)
    return p.q, p.dq, p.ddq


def test_host_coefficients_match_mjx(robot):
    q, dq, ddq = states(3)
    for host, mjx in zip(robot.host_coefficients(q, dq, ddq), robot.coefficients(q, dq, ddq)):
        np.testing.assert_allclose(host, mjx, rtol=0, atol=1e-10)


def lp_share(dyn, dq, ddq, bounds):
    """The largest share of its limit that a joint's torque reaches over P_k, by one LP per node, joint and side."""
    m, c, g = dyn
    a_lo, a_hi = bounds.lower["acceleration"], bounds.upper["acceleration"]
    share = 0.0
    for k in range(len(dq)):
        cap = np.min((bounds.upper["velocity"] / np.abs(dq[k])) ** 2)
        rows = np.stack([ddq[k], dq[k]], axis=1)  # (dof, 2) acting on (x, u)
        A, b = np.concatenate([rows, -rows]), np.concatenate([a_hi, -a_lo])
        for j in range(len(m[k])):
            for side, limit in ((1.0, bounds.upper["torque"][j]), (-1.0, bounds.lower["torque"][j])):
                res = linprog(-side * np.array([c[k, j], m[k, j]]), A_ub=A, b_ub=b,
                              bounds=[(0.0, cap), (None, None)], method="highs")
                assert res.status == 0
                extreme = side * -res.fun + g[k, j]
                share = max(share, extreme / limit)
    return share


@pytest.mark.parametrize("i,scale", [(0, 1.0), (5, 0.5), (9, 0.3)])
def test_torque_share_is_the_lp_extreme(robot, i, scale):
    q, dq, ddq = states(i)
    dyn = robot.coefficients(q, dq, ddq)
    lo, hi = robot.limits.torque if isinstance(robot.limits.torque, tuple) else (None, robot.limits.torque)
    limits = robot.limits.replace(torque=(-0.7 * scale * np.asarray(hi), scale * np.asarray(hi)))  # asymmetric
    bounds = normalise(limits, robot.dof)
    share = headroom.torque_share(dyn, dq, ddq, bounds)
    np.testing.assert_allclose(share, lp_share(dyn, dq, ddq, bounds), rtol=1e-9)


def test_torque_share_bounds_the_optimum(robot):
    """No torque at a solved optimum exceeds the share the test gives (its set holds every feasible point)."""
    limits = robot.limits.replace(jerk=1000.0, torque_rate=None, torque=0.5 * np.asarray(robot.limits.torque))
    res = jtotp.retime(example_paths()[:4], limits, robot=robot, backend="highs")
    bounds = normalise(limits, robot.dof)
    reached_all = []
    for i in range(4):
        q, dq, ddq = states(i)
        m, c, g = robot.coefficients(q, dq, ddq)
        x = res.x[i]
        assert x.shape == S.shape
        u = np.diff(x) / (2 * np.diff(S))
        tau = m[:-1] * u[:, None] + c[:-1] * x[:-1, None] + g[:-1]  # the forward rows' torque at nodes 0..N-1
        reached = np.max(np.abs(tau) / bounds.upper["torque"])
        assert reached <= headroom.torque_share((m, c, g), dq, ddq, bounds) + 1e-9
        reached_all.append(reached)
    assert max(reached_all) > 0.999  # half the limits: torque rows bind, as the case intends


def test_unbounded_polygon_is_inf(robot):
    q, dq, ddq = states(0)
    limits = jtotp.Limits(velocity=2.0, torque=robot.limits.torque)  # no acceleration limit: u is free
    assert headroom.torque_share(robot.coefficients(q, dq, ddq), dq, ddq, normalise(limits, robot.dof)) == np.inf


def started_by(robot, monkeypatch, scale, waypoints):
    """The background jobs that `_prepare_pull_back`'s first call starts for these waypoints, with the robot's
    torque limits times `scale` (jerk 1000, no torque rate), in a process that has prepared nothing yet."""
    started = []
    monkeypatch.setattr(_cache, "in_background", lambda jobs, name: started.append(name))
    monkeypatch.setattr(sensitivity, "_PULL_BACKS", set())
    monkeypatch.setattr(sensitivity, "_TESTED", set())
    limits = robot.limits.replace(jerk=1000.0, torque_rate=None, torque=scale * np.asarray(robot.limits.torque))
    names = constraints.family_names(limits, True, "forward", True)
    static = sensitivity._Static(tuple(S.tolist()), None, "not-a-knot", names, None, robot.key, None, robot)
    sensitivity._prepare_pull_back(static, limits, waypoints=waypoints)
    return started


@pytest.mark.parametrize("scale,expected", [(1.0, False), (0.5, True)])
def test_pull_back_prepared_where_torque_may_bind(robot, monkeypatch, scale, expected):
    started = started_by(robot, monkeypatch, scale, np.asarray(example_paths()[5]))
    assert started == (["jtotp-prepare-mjx"] if expected else [])
    assert (robot.key in sensitivity._PULL_BACKS) == expected


def test_pull_back_test_passes_over_paths_that_cannot_be_sampled(robot, monkeypatch):
    """A batch's NaN path and repeated waypoints (statuses of the solve, not errors) do not stop the test: it goes
    on to the path whose torque may bind."""
    w = np.array(example_paths()[[0, 1, 5]])
    w[0, 2] = np.nan
    w[1, 3] = w[1, 2]
    assert started_by(robot, monkeypatch, 0.5, w) == ["jtotp-prepare-mjx"]
