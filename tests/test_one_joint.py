"""One joint on a straight line: the discrete optimum against Ruckig's time-optimal rest-to-rest motion."""

import numpy as np
import pytest
import ruckig

import jtotp
from reference import worst_ratios

V, A, J, L = 2.0, 10.0, 100.0, 2.0


def ruckig_duration(length, v, a, j):
    inp = ruckig.InputParameter(1)
    inp.current_position, inp.target_position = [0.0], [length]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [v], [a], [j]
    traj = ruckig.Trajectory(1)
    assert ruckig.Ruckig(1).calculate(inp, traj) == ruckig.Result.Working
    return traj.duration


def test_straight_line_approaches_ruckig_from_below():
    t_ref = ruckig_duration(L, V, A, J)
    wp = np.array([[0.0], [L]])
    durations = {}
    for n in (100, 200, 400):
        res = jtotp.retime(wp, jtotp.Limits(velocity=V, acceleration=A, jerk=J), n_grid=n)
        assert res.ok, res.message
        ratios, _ = worst_ratios(wp, res.s, res.x, v=V, a=A, j=J)
        assert max(ratios.values()) <= 1 + 1e-9
        durations[n] = float(res.duration)
    assert durations[400] <= t_ref
    assert durations[400] >= t_ref * (1 - 0.005)
    assert durations[100] <= durations[200] * (1 + 1e-9) or durations[200] <= durations[400]  # converging
    print(f"ruckig {t_ref:.5f} s; jtotp N=100 {durations[100]:.5f}, 200 {durations[200]:.5f}, 400 {durations[400]:.5f}")


def test_without_boundary_rows_the_discrete_problem_is_too_fast():
    t_ref = ruckig_duration(L, V, A, J)
    wp = np.array([[0.0], [L]])
    res = jtotp.retime(wp, jtotp.Limits(velocity=V, acceleration=A, jerk=J), n_grid=400, boundary_jerk=False)
    assert res.ok
    assert res.duration < t_ref * 0.95  # the acceleration jumps at the ends: about 7% too fast


@pytest.mark.parametrize("backend", ["highs", "ipm"])
def test_a_jerk_limit_alone(backend):
    """Neither velocity nor acceleration limited: without the third-order rows x is unbounded (HiGHS's first LP
    failed: SOLVER_ERROR). The line approaches the jerk-limited optimum from below, Ruckig's with its velocity and
    acceleration unbounded (1e9): T = (32 L / J)^(1/3)."""
    t_ref = ruckig_duration(L, 1e9, 1e9, J)
    assert t_ref == pytest.approx((32 * L / J) ** (1 / 3), rel=1e-12)
    wp = np.array([[0.0], [L]])
    res = jtotp.retime(wp, jtotp.Limits(jerk=J), n_grid=200, backend=backend)
    assert res.ok, res.message
    ratios, _ = worst_ratios(wp, res.s, res.x, j=J)
    assert max(ratios.values()) <= 1 + 1e-9
    assert t_ref * (1 - 0.002) <= res.duration <= t_ref  # 1.2e-3 below it at N = 200 (6e-4 at 400)


@pytest.mark.parametrize("k", [0.1, 3.0, 1e3])
def test_time_scaling_invariance(k):
    rng = np.random.default_rng(17)
    wps = rng.uniform(-1, 1, (3, 5, 4))
    base = jtotp.retime(wps, jtotp.Limits(velocity=V, acceleration=A, jerk=J))
    scaled = jtotp.retime(wps, jtotp.Limits(velocity=k * V, acceleration=k**2 * A, jerk=k**3 * J))
    assert np.all(base.ok) and np.all(scaled.ok)
    np.testing.assert_allclose(scaled.duration, base.duration / k, rtol=1e-9)
    np.testing.assert_allclose(scaled.x, base.x * k**2, rtol=1e-7, atol=1e-9 * k**2 * base.x.max())


@pytest.mark.parametrize("length", [1e-4, 1e3])
def test_very_short_and_very_long_lines(length):
    wp = np.array([[0.0], [length]])
    res = jtotp.retime(wp, jtotp.Limits(velocity=V, acceleration=A, jerk=J), n_grid=200)
    assert res.ok, res.message
    ratios, _ = worst_ratios(wp, res.s, res.x, v=V, a=A, j=J)
    assert max(ratios.values()) <= 1 + 1e-9
    t_ref = ruckig_duration(length, V, A, J)
    # at 1e3 rad a grid step is 5 rad, coarse next to the ramps, so the discrete optimum may also be slower
    assert abs(res.duration / t_ref - 1) <= 0.02


def test_dense_checked_line_near_ruckig():
    """The dense-checked straight line against Ruckig's optimum: its 1 kHz samples hold the limits, so it cannot
    beat Ruckig by more than the check's tolerance allows, and its graded grid keeps it close (on equal steps
    the first segment's blend put the samples' jerk 1.39x over, and the repair cost +13.8%)."""
    t_ref = ruckig_duration(L, V, A, J)
    wp = np.array([[0.0], [L]])
    res = jtotp.retime(wp, jtotp.Limits(velocity=V, acceleration=A, jerk=J), dense_check=1000.0)
    assert res.ok, res.message
    assert res.dense_ratio <= 1 + 1e-3
    steps = np.diff(res.s)
    np.testing.assert_allclose(steps[:4] / steps[50], [1 / 27, 7 / 27, 19 / 27, 1], rtol=1e-12)  # graded ends
    assert t_ref * (1 - 1e-3) <= float(res.duration) <= t_ref * 1.01  # measured +0.47%
