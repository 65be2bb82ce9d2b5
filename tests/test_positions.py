"""The spline's exact joint extrema (trajectory.spline_extrema) against scipy's CubicSpline evaluated densely."""

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.interpolate

import jtotp
from jtotp import path, trajectory


@pytest.mark.parametrize("bc_type", path.BC_TYPES)
def test_extrema_bound_and_match_dense_samples(bc_type):
    rng = np.random.default_rng(7)
    ss = np.linspace(0.0, 1.0, 50_001)
    for _ in range(30):
        scale = 10.0 ** rng.uniform(-3, 2)
        w = rng.uniform(-1, 1, (int(rng.integers(2, 9)), 3)) * scale
        knots = np.sort(np.concatenate([[0.0, 1.0], rng.uniform(0.05, 0.95, len(w) - 2)]))
        coeffs = np.asarray(path.spline_coefficients(jnp.asarray(knots), jnp.asarray(w), bc_type))
        lo, s_lo, hi, s_hi = trajectory.spline_extrema(knots, coeffs)
        cs = scipy.interpolate.CubicSpline(knots, w, bc_type=bc_type, axis=0)
        v = cs(ss)
        tol = 1e-12 * scale
        assert np.all(lo <= v.min(axis=0) + tol) and np.all(hi >= v.max(axis=0) - tol)  # never inside the samples
        step = (ss[1] - ss[0]) * np.max(np.abs(cs(ss, 1)))  # samples are at most half a step from the extremum
        assert np.all(v.min(axis=0) - lo <= step) and np.all(hi - v.max(axis=0) <= step)
        cols = np.arange(w.shape[1])
        np.testing.assert_allclose(cs(s_lo)[cols, cols], lo, rtol=0, atol=tol)  # attained where it says
        np.testing.assert_allclose(cs(s_hi)[cols, cols], hi, rtol=0, atol=tol)


def test_extrema_of_a_batch_are_each_paths_own():
    """spline_extrema over a batch (B, W) / (B, W-1, 4, dof) gives each path what it gives that path alone (the
    batch's rows are independent), and the scipy-checked single-path extrema above stand for each of them."""
    rng = np.random.default_rng(3)
    w = rng.uniform(-2, 2, (5, 6, 4))
    knots = np.asarray(path.chord_knots(w))
    coeffs = np.asarray(path.spline_coefficients(knots, w))
    together = trajectory.spline_extrema(knots, coeffs)
    for i in range(len(w)):
        for a, b in zip(together, trajectory.spline_extrema(knots[i], coeffs[i])):
            np.testing.assert_array_equal(a[i], b)


def test_joint_ranges_of_a_batch_are_each_paths_own():
    """position_ok, position_violation and the message's note of a batch with paths of different waypoint counts
    (a repeated waypoint merged), an invalid path and paths outside the range, against each path retimed alone."""
    robot = jtotp.Robot.default()
    rng = np.random.default_rng(11)
    w = rng.uniform(-1, 1, (4, 6, 7))  # random paths leave the Panda's joint 4 range [-3.07, -0.07] (some do)
    w[1, 3] = w[1, 2]  # merged: 5 knots
    w[2, 1, 0] = np.nan  # INVALID_INPUT: no spline, counts as inside
    kw = dict(robot=robot, n_grid=20, backend="highs")
    batch = jtotp.retime(w, robot.limits, **kw)
    assert not batch.position_ok.all() and len(batch.knots[1]) == 5
    assert batch.position_ok[2] and batch.position_violation[2] is None
    for i in (0, 1, 3):
        alone = jtotp.retime(w[i], robot.limits, **kw)
        assert batch.position_ok[i] == alone.position_ok
        assert batch.position_violation[i] == alone.position_violation
        if not alone.position_ok:
            note = trajectory.describe_position(alone.position_violation)
            assert batch.message[i].endswith(note) and alone.message.endswith(note)
