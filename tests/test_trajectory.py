"""Control-rate output: the time law, and the dense-check option checked on samples against independent references
(scipy's spline at s(t), finite differences, MuJoCo C inverse dynamics)."""

import importlib.resources

import mujoco
import numpy as np
import pytest
import scipy.interpolate as si

import jtotp
from jtotp.examples import example_paths
from jtotp.path import graded_grid
from jtotp.path_terms import path_terms
from reference import chord, mujoco_inverse

RATE = 1000.0
LIMITS = jtotp.Limits(velocity=1.5, acceleration=(np.array([-6.0, -8.0, -7.0]), np.array([9.0, 5.0, 7.0])),
                      jerk=150.0)


@pytest.fixture(scope="module")
def paths():
    return np.random.default_rng(3).uniform(-1.5, 1.5, (3, 5, 3))


def test_samples_stay_on_the_spline_and_start_and_end_at_rest(paths):
    res = jtotp.retime(paths, LIMITS, n_grid=60)
    for b in range(len(paths)):
        r = res[b]
        tr = r.sample(RATE)
        cs = si.CubicSpline(chord(paths[b]), paths[b], axis=0)
        np.testing.assert_allclose(tr.q, cs(tr.s), atol=1e-12)
        np.testing.assert_allclose(tr.qd, cs(tr.s, 1) * tr.sdot[:, None], atol=1e-12)
        assert tr.t[-1] == r.duration and tr.s[0] == 0 and tr.s[-1] == 1
        assert tr.sdot[0] == 0 and abs(tr.sdot[-1]) < 1e-12 and tr.sddot[0] == 0 and abs(tr.sddot[-1]) < 1e-9
        # s(t) follows the profile: close to the grid's s at the node times, and monotone
        assert np.all(np.diff(tr.s) >= 0)
        np.testing.assert_allclose(np.interp(r.t, tr.t, tr.s), r.s, atol=1e-2)  # lag ~0.45 / N
        # qd, qdd, jerk are the derivatives of the samples (central differences, 1 ms)
        h = 1 / RATE
        inner = slice(1, -2)
        fd_v = (tr.q[2:] - tr.q[:-2]) / (2 * h)
        fd_a = (tr.q[2:] - 2 * tr.q[1:-1] + tr.q[:-2]) / h**2
        np.testing.assert_allclose(fd_v[:-1], tr.qd[inner], atol=1e-4)
        np.testing.assert_allclose(fd_a[:-1], tr.qdd[inner], atol=0.05 * 9)
        fd_j, mean_j = np.diff(tr.qdd, axis=0)[:-1] / h, 0.5 * (tr.jerk[:-2] + tr.jerk[1:-1])
        smooth = np.abs(np.diff(tr.jerk, axis=0)[:-1]) < 1.0  # sdddot is piecewise constant: skip its jumps
        err = np.abs(fd_j - mean_j)[smooth]  # (a ramp window may also start and end between two samples)
        assert smooth.mean() > 0.9 and np.quantile(err, 0.99) <= 1e-4 * 150 and err.max() <= 0.05 * 150


def test_a_batch_samples_as_padded_arrays_with_lengths(paths):
    res = jtotp.retime(paths, LIMITS, n_grid=40)
    batch = res.sample(RATE)
    assert batch.q.shape[:2] == (3, batch.lengths.max()) and res[0].sample(RATE).lengths is None
    for b in range(len(paths)):
        one, n = res[b].sample(RATE), batch.lengths[b]
        assert n == len(one.t)
        for f in ("t", "q", "qd", "qdd", "jerk"):
            np.testing.assert_array_equal(getattr(batch, f)[b, :n], getattr(one, f))
        np.testing.assert_array_equal(batch.q[b, n:], np.broadcast_to(one.q[-1], batch.q[b, n:].shape))
        assert batch.t[b, -1] == res.duration[b]  # held at rest after its end


def test_dense_check_makes_every_sampled_limit_hold(paths):
    plain = jtotp.retime(paths, LIMITS, n_grid=60)
    res = jtotp.retime(paths, LIMITS, n_grid=60, dense_check=RATE)
    assert np.all(res.ok), res.message
    lo, hi = (np.asarray(v) for v in LIMITS.acceleration)
    worst_plain = 0.0
    for b in range(len(paths)):
        for r, dense in ((plain[b], False), (res[b], True)):
            tr = r.sample(RATE)
            acc = np.max(np.where(tr.qdd >= 0, tr.qdd / hi, tr.qdd / lo))
            ratio = max(np.max(np.abs(tr.qd)) / 1.5, acc, np.max(np.abs(tr.jerk)) / 150.0)
            if dense:
                assert ratio <= 1 + 1e-3 and abs(ratio - res.dense_ratio[b]) < 1e-12
            else:
                worst_plain = max(worst_plain, ratio)
    assert worst_plain > 1.01  # without the option the samples exceed the limits: the test can fail
    # the check solves with jerk_sides="both" first; grid_duration is that solve's motion time
    # (on the grid graded at the ends: `path.graded_grid`)
    both = jtotp.retime(paths, LIMITS, grid=graded_grid(60), jerk_sides="both")
    np.testing.assert_array_equal(res.s, both.s)
    np.testing.assert_array_equal(res.grid_duration, both.duration)
    forward = jtotp.retime(paths, LIMITS, grid=graded_grid(60))  # the paper's rows on that grid: fewer rows
    assert np.all(res.grid_duration >= forward.duration) and np.all(res.duration >= res.grid_duration)
    assert np.all(res.dense_rounds >= 1)
    assert "dense check" in res.message[0] and plain.dense_ratio is None


def test_interpolated_terms_give_the_sampled_ratios():
    """The repair's dynamics from the coefficients interpolated in s (`path_terms`) against MJX at each sample."""
    robot = jtotp.Robot.default()
    limits = robot.limits.replace(tool_speed=1.0, tool_acceleration=5.0)
    res = jtotp.retime(example_paths()[:2], limits, robot=robot, jerk_sides="both", backend="highs")
    terms = path_terms([res[0], res[1]], tool=True)
    for b in range(2):
        exact = jtotp.trajectory.node_ratios(res[b], RATE)
        interpolated = jtotp.trajectory.node_ratios(res[b], RATE, terms[b])
        assert exact.keys() == interpolated.keys() >= {"torque", "torque_rate", "tool_speed", "tool_acceleration"}
        for kind in exact:
            # a thousandth of dense_tol at most (seen: 2e-7 in the torque rate, a difference of samples)
            np.testing.assert_allclose(interpolated[kind], exact[kind], rtol=0, atol=1e-6, err_msg=kind)


def test_interpolated_terms_on_a_piece_a_few_ulps_long():
    """A spline piece too short for distinct interpolation points gets its two ends (a line), not an error."""
    from jtotp.path_terms import _points
    knots = np.array([0.0, 0.5, np.nextafter(0.5, 1.0), 1.0])
    points = _points(knots)
    assert [len(p) for p in points] == [257, 2, 257]
    assert all(np.all(np.diff(p) > 0) for p in points)


def test_dense_check_with_torque_and_torque_rate_against_mujoco():
    robot = jtotp.Robot.default()
    model = mujoco.MjModel.from_xml_path(str(importlib.resources.files("jtotp").joinpath("data/panda.xml")))
    res = jtotp.retime(example_paths()[0], robot.limits, n_grid=50, robot=robot, dense_check=RATE)
    assert res.ok, res.message
    tr = res.sample(RATE)
    tau = np.stack([mujoco_inverse(model, q, qd, qdd) for q, qd, qdd in zip(tr.q, tr.qd, tr.qdd)])
    np.testing.assert_allclose(tr.tau, tau, atol=1e-8)
    torque, rate = np.asarray(robot.limits.torque), np.asarray(robot.limits.torque_rate)
    assert np.max(np.abs(tau) / torque) <= 1 + 1e-3
    assert np.max(np.abs(np.diff(tau, axis=0)) / np.diff(tr.t)[:, None] / rate) <= 1 + 1e-3
    for kind in ("velocity", "acceleration", "jerk"):
        assert np.max(np.abs(getattr(tr, {"velocity": "qd", "acceleration": "qdd", "jerk": "jerk"}[kind]))
                      / np.asarray(getattr(robot.limits, kind))) <= 1 + 1e-3


def test_dense_check_arguments_are_checked(paths):
    with pytest.raises(ValueError, match="dense_check"):
        jtotp.retime(paths, LIMITS, dense_check=-1.0)


def test_both_rows_bound_the_end_segments_level(paths):
    """Under a jerk limit the time law holds (4 u - u_e) / 3 in the end segments: the "both" rows bound that level,
    so the samples of the first and last segments hold the acceleration limit (finite differences of the
    positions at s(t) on scipy's spline); the paper's rows bound u, and those samples reach 4/3 of it."""
    lo, hi = (np.asarray(v) for v in LIMITS.acceleration)
    worst = {}
    for sides in ("both", "forward"):
        res = jtotp.retime(paths, LIMITS, n_grid=60, jerk_sides=sides)
        assert np.all(res.ok), res.message
        worst[sides] = 0.0
        for b in range(len(paths)):
            tr = res[b].sample(RATE)
            q = si.CubicSpline(chord(paths[b]), paths[b], axis=0)(tr.s)
            qdd = np.diff(q[:-1], 2, axis=0) * RATE**2  # uniform steps (the last sample is at t = T)
            t = tr.t[1:-2]
            ends = (t <= res.t[b][1]) | (t >= res.t[b][-2])  # the first and last segments
            ratio = np.where(qdd >= 0, qdd / hi, qdd / lo)[ends]
            worst[sides] = max(worst[sides], float(ratio.max()))
    assert worst["both"] <= 1 + 1e-3, worst
    assert worst["forward"] > 1.2, worst  # the test can fail: the paper's rows leave the level free


def test_no_end_ramp_without_a_jerk_limit(paths):
    """Without third-order limits no ramp is needed: the samples' sddot is the end segments' u from t = 0 and up
    to t = T (a ramp to 4/3 u put the samples over the acceleration limit)."""
    res = jtotp.retime(paths[0], LIMITS.replace(jerk=None), n_grid=60)
    tr = res.sample(RATE)
    u = np.diff(res.x) / (2 * np.diff(res.s))
    # (within the time law's rescaling of s, about 0.45 / N: trajectory.py)
    np.testing.assert_allclose([tr.sddot[0], tr.sddot[-1]], [u[0], u[-1]], rtol=1e-2)
    assert abs(u[0]) > 0 and abs(u[-1]) > 0
